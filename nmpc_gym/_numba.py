"""Numba helpers: deterministic cache keys for compiled functions passed as arguments.

The solver, the estimator and the env step are compiled once per plant: they take the
plant's compiled kernels (and the friction model's kernel) as first-class function
arguments, so numba specialises them to the plant in use. Numba keys its on-disk cache of
such a specialisation by the argument types, and the type of a compiled function holds
the function's identity, a random UUID per process unless one is set. :func:`stable_keys`
sets a deterministic one (module and qualified name) on a compiled function and on every
compiled function it calls, so the specialisations are found in the cache by the next
process instead of being compiled again.
"""

from __future__ import annotations

import hashlib
import os
import sys
import time

from numba.core import types
from numba.core.errors import NumbaError
from numba.core.registry import CPUDispatcher

__all__ = ["bind", "cache_dir", "compile_notices", "ignore_literals", "is_cached", "stable_keys"]

#: Set to ``0`` to silence the notices printed when kernels are compiled (not loaded).
NOTICE_ENV_VAR = "NMPC_GYM_COMPILE_NOTICES"
_noticed: set[str] = set()


def _code_digest(code, h) -> None:
    """Feed a code object (and its nested code objects) into the hash ``h``."""
    h.update(code.co_code)
    h.update(repr(code.co_names).encode())
    h.update(repr(code.co_varnames).encode())
    for const in code.co_consts:
        if hasattr(const, "co_code"):
            _code_digest(const, h)
        elif isinstance(const, frozenset):  # (a set's order varies per process)
            h.update(repr(sorted(map(repr, const))).encode())
        else:
            h.update(repr(const).encode())


def _referenced(fn) -> list:
    names = set(fn.__code__.co_names)
    for const in fn.__code__.co_consts:  # names used by nested code objects
        if hasattr(const, "co_names"):
            names.update(const.co_names)
    glob = fn.__globals__
    out = [glob.get(n) for n in sorted(names)]
    if fn.__closure__:
        out += [c.cell_contents for c in fn.__closure__]
    return [d for d in out if isinstance(d, CPUDispatcher)]


def _key(d: CPUDispatcher, memo: dict, stack: set) -> str:
    """``module:qualname:digest``; the digest covers the function's code and, bottom-up,
    the keys of the compiled functions it calls, so editing a kernel changes the key of
    every function that reaches it (and numba compiles the specialisations anew)."""
    if id(d) in memo:
        return memo[id(d)]
    fn = d.py_func
    h = hashlib.sha256()
    _code_digest(fn.__code__, h)
    for name in sorted(fn.__code__.co_names):  # global constants numba freezes in
        value = fn.__globals__.get(name)
        if isinstance(value, (int, float, bool, str, tuple)):
            h.update(f"{name}={value!r}".encode())
    stack.add(id(d))
    for callee in _referenced(fn):
        if id(callee) not in stack:  # recursion: the callee is already being hashed
            h.update(_key(callee, memo, stack).encode())
    stack.discard(id(d))
    key = f"nmpc_gym-kernel:{fn.__module__}:{fn.__qualname__}:{h.hexdigest()[:20]}"
    memo[id(d)] = key
    return key


def stable_keys(*functions) -> None:
    """Give ``functions`` (compiled with ``numba.njit``) and every compiled function they
    reference through their globals deterministic cache identities (idempotent): the
    module, the qualified name and a digest of the code of the function and its callees,
    so an edited kernel gets a new identity and its callers are compiled anew."""
    memo: dict[int, str] = {}
    seen: set[int] = set()
    todo = [f for f in functions if isinstance(f, CPUDispatcher)]
    while todo:
        d = todo.pop()
        if id(d) in seen:
            continue
        seen.add(id(d))
        key = _key(d, memo, set())
        try:
            d._set_uuid(key)
        except AssertionError:  # already set (by an earlier call, or pickled before): keep it
            pass
        todo.extend(_referenced(d.py_func))


def ignore_literals(dispatcher):
    """Let calls of ``dispatcher`` from compiled code with constant arguments (``fk(v, fp,
    0)``) use the specialisation for the arguments' plain types (``int64``) instead of
    one per constant (``Literal[int](0)``, ``Literal[int](1)``): numba types a call of a
    compiled function with the literal types of its constant arguments and compiles a
    specialisation for each, the same machine code under several signatures. Use it for
    functions whose code does not depend on the values of their arguments at compile
    time (no ``literally``, no ``literal_unroll`` over them). Returns ``dispatcher``
    (usable as a decorator above ``@njit``)."""
    if not isinstance(dispatcher, CPUDispatcher):
        raise TypeError(f"ignore_literals takes a numba.njit function, got {dispatcher!r}")
    if getattr(dispatcher, "_nmpc_gym_ignores_literals", False):
        return dispatcher
    typed = dispatcher.get_call_template  # the bound method of numba's Dispatcher

    def get_call_template(args, kws):
        return typed(tuple(types.unliteral(a) for a in args),
                     {k: types.unliteral(v) for k, v in kws.items()})

    dispatcher.get_call_template = get_call_template
    dispatcher._nmpc_gym_ignores_literals = True
    return dispatcher


def bind(dispatcher, *args, label: str | None = None):
    """The compiled specialisation of ``dispatcher`` for the types of ``args``, as a
    callable that skips numba's per-call type dispatch.

    Dispatching on an argument that holds compiled functions (a plant's kernels) costs
    tens of microseconds per call, more than a solve; the returned entry point costs a
    fraction of a microsecond. It does **not** check its arguments: call it only with
    arguments of exactly the types (dtype, dimensions, C-contiguous layout) of ``args``,
    as the internal hot paths that use it do.

    ``label`` (e.g. the plant's name) goes into the one-line notice printed when the
    specialisation is not in numba's on-disk cache and must be compiled (see
    :func:`compile_notices`). A cache entry that cannot be loaded (a damaged file:
    ``UnpicklingError``, ``EOFError``) is reported with its cache folder and compiled
    anew; when that fails too, a ``RuntimeError`` says how to clear the cache.
    """
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    if sig not in dispatcher.overloads:  # not yet compiled (or loaded) in this process
        _compile_with_notice(dispatcher, sig, label)
    try:
        return dispatcher.overloads[sig].entry_point
    except KeyError:  # not expected; the dispatcher itself is always correct
        return dispatcher


def cache_dir(dispatcher) -> str | None:
    """The folder of numba's on-disk cache of ``dispatcher`` (``None`` without one)."""
    try:
        return str(dispatcher._cache._cache_path)
    except AttributeError:
        return None


def _recompile_without_cache_entry(dispatcher, sig, exc: Exception) -> None:
    """Loading ``dispatcher``'s specialisation for ``sig`` from numba's cache raised
    ``exc`` (a damaged or foreign cache file): say so, naming the cache folder, empty the
    function's cache index and compile anew (which writes a fresh entry); if that fails
    too, a ``RuntimeError`` tells how to clear the cache."""
    folder = cache_dir(dispatcher)
    name = dispatcher.py_func.__qualname__
    print(f"nmpc_gym: numba's cache of {name} in {folder} could not be loaded "
          f"({type(exc).__name__}: {str(exc)[:100]}); it is damaged: recompiling it "
          "(about a minute per plant)", file=sys.stderr, flush=True)
    try:
        dispatcher._cache.flush()  # an empty index: the damaged entry is not read again
        dispatcher.compile(sig)
    except Exception as again:
        raise RuntimeError(
            f"numba's cache of {name} in {folder} is damaged ({type(exc).__name__}: "
            f"{str(exc)[:100]}) and compiling anew failed ({type(again).__name__}: "
            f"{str(again)[:100]}); clear the cache (remove the folder {folder}, or set "
            "NUMBA_CACHE_DIR to an empty folder) and run again") from exc


def compile_notices() -> bool:
    """Whether compilations are announced on stderr (on unless the environment variable
    :data:`NOTICE_ENV_VAR` is ``0``)."""
    return os.environ.get(NOTICE_ENV_VAR, "1").strip() not in ("0", "false", "no", "off")


def is_cached(dispatcher, sig) -> bool | None:
    """Whether numba's on-disk cache holds the specialisation of ``dispatcher`` for the
    argument types ``sig`` (``None`` when that cannot be told: caching off, or a numba
    whose cache internals differ). Reads the cache's index only, loads no code."""
    try:
        cache = dispatcher._cache
        if not getattr(cache, "_enabled", False):
            return None
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # internals of another numba version: unknown
        return None


def _compile_with_notice(dispatcher, sig, label: str | None) -> None:
    """``dispatcher.compile(sig)``; when it compiles (a cache miss), one notice before it
    (the first per label and process) and a line with the time it took after."""
    cached = is_cached(dispatcher, sig)
    name = dispatcher.py_func.__qualname__
    what = f"{label} {name}" if label else name
    loud = cached is False and compile_notices()
    if loud and (label or name) not in _noticed:
        _noticed.add(label or name)
        print(f"nmpc_gym: compiling kernels for {label or name}, once: later processes load "
              "them from numba's cache (a plant's first use compiles for about a minute on "
              "two cores)", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
        dispatcher.compile(sig)  # compile, or load from the cache
    except NumbaError:  # a genuine compile error, not the cache's
        raise
    except Exception as exc:  # e.g. UnpicklingError, EOFError: a damaged cache entry
        _recompile_without_cache_entry(dispatcher, sig, exc)
    if loud:
        print(f"nmpc_gym: compiled {what} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)

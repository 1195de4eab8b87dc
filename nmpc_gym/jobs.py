"""Process plumbing shared by the evaluation and the training: where jobs run, the one
lock, atomic writes and the versions a record names.

**Backends** run a function over tasks and yield the results as they finish, in any
order: :class:`SerialBackend` (in this process), :class:`LocalBackend` (a pool of spawned
processes, optionally a fresh process per task) and :class:`RayBackend` (Ray tasks);
:func:`make_backend` picks one from a command line's ``--backend`` and ``--workers``.
:meth:`LocalBackend.run_indexed` (every backend has it) yields ``(task index, result)``
and turns a task that died (a killed worker, a lost Ray node) into a result of its own.
:func:`run_batched` (the batched executor) runs a function on groups of tasks
(:func:`group_tasks`) on any backend and yields the results per task.

Orphans: pool workers end when the process that started them ends, even by ``SIGKILL``
(:func:`die_with_parent`: the Linux parent-death signal and, for other POSIX systems, a
watchdog thread on ``os.getppid()``), so a killed run leaves neither workers nor the
multiprocessing resource tracker running.

**The lock** (:class:`RunLock`) is an exclusive, non-blocking ``flock`` on a lock file
next to what it guards, named after its *resolved* path (a symlink to the same file or
folder is the same lock). The lock file holds the holder's pid, host and start time;
the operating system releases the lock when its process ends, however it ends, so a
lock file left behind is stale and simply taken over.

**Atomic writes** (:func:`atomic_write_text`, :func:`atomic_write_bytes`,
:func:`atomic_path`) write a temporary file beside the target, flush it to disk and
rename it into place: a reader sees the old file or the new one, never a partial one.

:func:`versions`: the versions of Python, the package and the libraries a result
depends on, read from the installed distributions (importing nothing heavy).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing
import os
import platform
import signal
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from datetime import UTC, datetime
from functools import partial
from pathlib import Path
from typing import Any, Protocol, TypeVar

__all__ = ["Backend", "LocalBackend", "LockedError", "RayBackend", "RunLock", "SerialBackend",
           "TaskTimeoutError", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "call_with_timeout", "check_writable_dir", "die_with_parent", "group_tasks",
           "init_worker", "make_backend", "run_batched", "single_thread", "versions"]

T = TypeVar("T")
R = TypeVar("R")

#: ``prctl`` option: the signal the kernel sends a process when its parent dies (Linux).
_PR_SET_PDEATHSIG = 1
#: Seconds between two checks of the parent by a worker's watchdog thread.
WATCHDOG_INTERVAL = 0.5
#: Environment variables that keep a worker's numerical libraries to one thread.
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "NUMBA_NUM_THREADS")
#: The distributions :func:`versions` reports (the optional ones where installed).
VERSION_PACKAGES = ("numpy", "scipy", "gymnasium", "numba", "stable_baselines3", "sb3_contrib",
                    "torch", "rl_zoo3", "rliable")


# ---------------------------------------------------------------------------- workers
def _set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, interval: float) -> None:
    """Exit this process once its parent is gone (it is then re-parented, so
    ``os.getppid()`` changes)."""
    while True:
        time.sleep(interval)
        if os.getppid() != parent_pid:
            os._exit(1)


def die_with_parent(parent_pid: int, interval: float = WATCHDOG_INTERVAL) -> None:
    """Make this (worker) process end when the process ``parent_pid`` ends, however it
    ends (``SIGKILL`` included), so that no worker outlives the run as an orphan.

    Two mechanisms: on Linux the kernel's parent-death signal
    (``prctl(PR_SET_PDEATHSIG, SIGTERM)``, immediate); everywhere a daemon watchdog
    thread that calls ``os._exit(1)`` within ``interval`` seconds of ``os.getppid()``
    changing (POSIX re-parents an orphan; on Windows the parent id does not change, so
    there neither applies). A parent that died before this call is caught by the check
    that follows the ``prctl``.
    """
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the signal was set up
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid, interval), daemon=True,
                     name="worker-parent-watchdog").start()


def single_thread() -> None:
    """One thread for this process's numerical libraries (:data:`THREAD_VARS`; torch too
    where it is imported already)."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def init_worker(parent_pid: int | None = None) -> None:
    """Worker set-up: end with the parent (:func:`die_with_parent`, when ``parent_pid``
    is given), one thread per process for torch and BLAS (:func:`single_thread`)."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    single_thread()
    try:
        import torch
    except ImportError:  # torch is optional (the rl extra)
        return
    torch.set_num_threads(1)


# ---------------------------------------------------------------------------- timeouts
#: Seconds past a task's timeout after which :class:`LocalBackend` kills a worker whose
#: task did not stop by itself (hung in compiled code, where the alarm cannot reach it).
KILL_GRACE = 30.0


class TaskTimeoutError(RuntimeError):
    """A task ran past its timeout (``timeout``: the limit in seconds)."""

    def __init__(self, message: str, timeout: float | None = None) -> None:
        super().__init__(message)
        self.timeout = timeout

    def __reduce__(self) -> tuple[Any, ...]:  # pickled back from a worker
        return type(self), (str(self), self.timeout)


class _Alarm(BaseException):
    """Raised by the timer inside the task: a ``BaseException``, so that a task's own
    ``except Exception`` cannot swallow it."""


def _check_timeout(timeout: float | None) -> float | None:
    if timeout is None:
        return None
    if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not (
            math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"timeout must be a finite number of seconds > 0 or None, got "
                         f"{timeout!r}")
    return float(timeout)


def call_with_timeout(fn: Callable[[T], R], task: T, timeout: float | None = None) -> R:
    """``fn(task)``, stopped with :class:`TaskTimeoutError` when it runs longer than
    ``timeout`` seconds (``None``: no limit).

    The limit is a ``SIGALRM`` timer (POSIX), so it works in the main thread of a process
    only (a pool worker, or this process for the serial backend; ``ValueError``
    elsewhere) and stops Python code anywhere (a policy's loop, a sleep); a call that
    never returns to Python (a hung compiled kernel) is left to the process's owner
    (:class:`LocalBackend` kills its worker).
    """
    timeout = _check_timeout(timeout)
    if timeout is None:
        return fn(task)
    if not hasattr(signal, "setitimer"):  # pragma: no cover - not part of the tested set-up
        raise ValueError("a task timeout needs SIGALRM (a POSIX system)")
    if threading.current_thread() is not threading.main_thread():
        raise ValueError("a task timeout works in the main thread of a process only; run the "
                         "tasks in worker processes (more than one worker) or without one")

    def alarm(signum: int, frame: Any) -> None:
        signal.setitimer(signal.ITIMER_REAL, 1.0)  # again, if the first was swallowed
        raise _Alarm

    previous = signal.signal(signal.SIGALRM, alarm)
    try:
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            return fn(task)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
    except _Alarm:
        raise TaskTimeoutError(f"timed out after {timeout:g} s", timeout) from None
    finally:
        signal.signal(signal.SIGALRM, previous)


# ---------------------------------------------------------------------------- backends
class Backend(Protocol):
    """Runs tasks and yields their results as they finish (any order)."""

    def run(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        """Yield ``fn(task)`` for every task."""
        ...

    def run_indexed(self, fn: Callable[[T], R], tasks: Sequence[T],
                    on_error: Callable[[BaseException, int], R] | None = None,
                    timeout: float | None = None) -> Iterator[tuple[int, R]]:
        """Yield ``(i, fn(tasks[i]))`` for every task; with ``on_error`` a task that
        fails yields ``(i, on_error(exception, i))`` instead of raising; a task that runs
        longer than ``timeout`` seconds fails with :class:`TaskTimeoutError`."""
        ...


class _Indexed:
    """:meth:`run` on top of :meth:`run_indexed`."""

    def run(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        for _, result in self.run_indexed(fn, tasks):
            yield result

    def run_indexed(self, fn: Callable[[T], R], tasks: Sequence[T],
                    on_error: Callable[[BaseException, int], R] | None = None,
                    timeout: float | None = None
                    ) -> Iterator[tuple[int, R]]:  # pragma: no cover - abstract
        raise NotImplementedError


def _outcome(get: Callable[[], R], i: int,
             on_error: Callable[[BaseException, int], R] | None) -> R:
    if on_error is None:
        return get()
    try:
        return get()
    except Exception as exc:  # noqa: BLE001 - handed to on_error
        return on_error(exc, i)


class SerialBackend(_Indexed):
    """Runs the tasks one after the other in this process (a ``timeout`` only from the
    main thread: :func:`call_with_timeout`)."""

    def run_indexed(self, fn: Callable[[T], R], tasks: Sequence[T],
                    on_error: Callable[[BaseException, int], R] | None = None,
                    timeout: float | None = None) -> Iterator[tuple[int, R]]:
        timeout = _check_timeout(timeout)
        for i, task in enumerate(tasks):
            yield i, _outcome(lambda t=task: call_with_timeout(fn, t, timeout), i, on_error)


class LocalBackend(_Indexed):
    """A pool of ``workers`` spawned processes (one torch thread each; with
    ``fresh_process`` a new process for every task).

    The workers die with this process, even when it is killed with ``SIGKILL``
    (:func:`die_with_parent`); the multiprocessing resource tracker then sees its last
    client go and exits too, so a killed run leaves no process behind.
    """

    def __init__(self, workers: int, fresh_process: bool = False,
                 kill_grace: float = KILL_GRACE) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        self.workers = workers
        self.fresh_process = bool(fresh_process)
        self.kill_grace = float(kill_grace)

    def _pool(self, starts: Any = None) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_pool_worker, initargs=(os.getpid(), starts),
                                   max_tasks_per_child=1 if self.fresh_process else None)

    def run_indexed(self, fn: Callable[[T], R], tasks: Sequence[T],
                    on_error: Callable[[BaseException, int], R] | None = None,
                    timeout: float | None = None) -> Iterator[tuple[int, R]]:
        """See :meth:`Backend.run_indexed`. With a ``timeout`` each worker stops its task
        with :class:`TaskTimeoutError` when it runs past it (:func:`call_with_timeout`);
        a worker whose task has not ended :attr:`kill_grace` seconds later (hung outside
        Python) is killed with the others, its task fails with :class:`TaskTimeoutError`
        and the other unfinished tasks run again in a new pool. With a timeout at most
        ``workers`` tasks are submitted at a time, so each one's clock starts when it
        starts (a new worker's start-up included)."""
        timeout = _check_timeout(timeout)
        if timeout is None:
            with self._pool() as pool:
                pending = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
                yield from self._collect(pending, on_error)
            return
        call = partial(_started_call, fn, timeout)
        queue = deque(range(len(tasks)))
        ctx = multiprocessing.get_context("spawn")
        while queue:
            starts = ctx.SimpleQueue()  # the workers put each task's index as it starts
            pool = self._pool(starts)
            submitted: dict[Future[R], int] = {}
            began: dict[int, float] = {}
            killed = False
            try:
                while queue or submitted:
                    while queue and len(submitted) < self.workers:
                        i = queue.popleft()
                        submitted[pool.submit(call, i, tasks[i])] = i
                    done, _ = wait(submitted, timeout=0.2, return_when=FIRST_COMPLETED)
                    for future in done:
                        i = submitted.pop(future)
                        yield i, _outcome(future.result, i, on_error)
                    while not starts.empty():
                        began[starts.get()] = time.monotonic()
                    now = time.monotonic()
                    hung = [f for f, i in submitted.items()
                            if i in began and now - began[i] > timeout + self.kill_grace]
                    if hung:
                        for process in list(getattr(pool, "_processes", {}).values()):
                            with contextlib.suppress(OSError):
                                process.kill()
                        killed = True
                        for future in hung:
                            i = submitted.pop(future)
                            exc = TaskTimeoutError(
                                f"timed out after {timeout:g} s and did not stop (hung "
                                f"outside Python): its worker was killed", timeout)
                            yield i, _outcome(partial(_raise, exc), i, on_error)
                        queue.extendleft(sorted(submitted.values(), reverse=True))
                        submitted.clear()
                        break
            finally:
                for future in submitted:
                    future.cancel()
                pool.shutdown(wait=not killed, cancel_futures=True)
                starts.close()

    @staticmethod
    def _collect(pending: dict[Future[R], int],
                 on_error: Callable[[BaseException, int], R] | None
                 ) -> Iterator[tuple[int, R]]:
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    i = pending.pop(future)
                    yield i, _outcome(future.result, i, on_error)
        finally:
            for future in pending:
                future.cancel()


def _raise(exc: BaseException) -> Any:
    raise exc


#: In a pool worker: where it reports the index of each task it starts (or ``None``).
_START_QUEUE: Any = None


def _init_pool_worker(parent_pid: int, starts: Any) -> None:
    """:func:`init_worker`, and keep the queue the worker reports its tasks' starts to."""
    global _START_QUEUE
    _START_QUEUE = starts
    init_worker(parent_pid)


def _started_call(fn: Callable[[T], R], timeout: float, index: int, task: T) -> R:
    """In a pool worker: report that task ``index`` starts, then run it with the timeout."""
    if _START_QUEUE is not None:
        _START_QUEUE.put(index)
    return call_with_timeout(fn, task, timeout)


class RayBackend(_Indexed):
    """Ray tasks, one CPU each (with ``fresh_process`` a new worker process per task).
    Connects to the cluster at ``address`` (or the ``RAY_ADDRESS`` environment variable)
    with ``runtime_env``; otherwise starts a local Ray bound to 127.0.0.1 with
    ``num_cpus``. Needs the ``ray`` package (``pip install 'nmpc_gym[ray]'``)."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None,
                 fresh_process: bool = False, runtime_env: dict[str, Any] | None = None,
                 shutdown: bool = False) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError("--backend ray needs the ray package: pip install "
                               "'nmpc_gym[ray]'") from None
        self.ray = ray
        self.fresh_process = bool(fresh_process)
        self.shutdown = shutdown
        env = dict(runtime_env or {})
        env.setdefault("env_vars", {}).update({v: "1" for v in THREAD_VARS})
        if not ray.is_initialized():
            if address is None:
                address = os.environ.get("RAY_ADDRESS")
            if not address:  # a private local instance on the loopback interface
                ray.init(num_cpus=num_cpus, include_dashboard=False, ignore_reinit_error=True,
                         _node_ip_address="127.0.0.1", runtime_env=env)
            else:
                ray.init(address=address, include_dashboard=False, ignore_reinit_error=True,
                         runtime_env=env)

    def run_indexed(self, fn: Callable[[T], R], tasks: Sequence[T],
                    on_error: Callable[[BaseException, int], R] | None = None,
                    timeout: float | None = None) -> Iterator[tuple[int, R]]:
        """See :meth:`Backend.run_indexed` (a ``timeout`` is enforced inside each Ray
        task by :func:`call_with_timeout`)."""
        ray = self.ray
        timeout = _check_timeout(timeout)

        def remote_task(task: T) -> R:
            init_worker()
            return call_with_timeout(fn, task, timeout)

        options: dict[str, Any] = {"num_cpus": 1}
        if self.fresh_process:
            options.update(max_calls=1, max_retries=0)
        remote = ray.remote(**options)(remote_task)
        refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield refs[ref], _outcome(lambda r=ref: ray.get(r), refs[ref], on_error)
        finally:
            if self.shutdown:
                ray.shutdown()


# ---------------------------------------------------------------------------- batches
def group_tasks(keys: Sequence[Any], max_size: int, min_groups: int = 1) -> list[list[int]]:
    """Task indices grouped for a batched executor: tasks with the same key (not
    ``None``) together, in groups of at most ``max_size``, each key's tasks split evenly
    into at least ``min(min_groups, its tasks // 2)`` groups (so a pool of workers gets
    work for each; no group of one is made for that); a task whose key is ``None`` is a
    group of its own. Groups are in the order of their first task, and so are the tasks
    of a group.

    :raises ValueError: for ``max_size`` or ``min_groups`` below 1.
    """
    for name, v in (("max_size", max_size), ("min_groups", min_groups)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")
    by_key: dict[Any, list[int]] = {}
    order: list[tuple[int, Any]] = []
    for i, key in enumerate(keys):
        if key is None:
            order.append((i, None))
            continue
        if key not in by_key:
            by_key[key] = []
            order.append((i, key))
        by_key[key].append(i)
    groups: list[list[int]] = []
    for i, key in order:
        if key is None:
            groups.append([i])
            continue
        members = by_key[key]
        parts = max(math.ceil(len(members) / max_size), min(min_groups, len(members) // 2), 1)
        size, extra = divmod(len(members), parts)
        at = 0
        for p in range(parts):
            take = size + (p < extra)
            groups.append(members[at:at + take])
            at += take
    return groups


def run_batched(backend: Backend, fn: Callable[[list[T]], list[R]], tasks: Sequence[T],
                groups: Sequence[Sequence[int]],
                on_error: Callable[[BaseException, int], R] | None = None,
                timeout: float | None = None) -> Iterator[tuple[int, R]]:
    """The batched executor: ``fn`` run on each group of ``tasks`` (``groups``: lists of
    task indices covering every task once, e.g. from :func:`group_tasks`) on
    ``backend``, one group per backend task; yields ``(task index, result)`` for every
    task as its group finishes (``fn`` returns one result per task of its group, in its
    order). A group that fails (or a result list of the wrong length) fails each of its
    tasks: with ``on_error`` each yields ``on_error(exception, task index)``, else the
    exception is raised. ``timeout`` is per task: a group of ``k`` tasks may run ``k``
    times as long (the backend's limit is that of the largest group).

    :raises ValueError: if ``groups`` does not cover each task exactly once, or the
        backend has no ``run_indexed``.
    """
    seen = sorted(i for g in groups for i in g)
    if seen != list(range(len(tasks))):
        raise ValueError(f"groups must cover the {len(tasks)} tasks exactly once, got "
                         f"{len(seen)} indices ({len(set(seen))} distinct)")
    if not hasattr(backend, "run_indexed"):
        raise ValueError(f"the batched executor needs a backend with run_indexed; "
                         f"{type(backend).__name__} has only run")
    timeout = _check_timeout(timeout)
    largest = max((len(g) for g in groups), default=1)
    batches = [[tasks[i] for i in g] for g in groups]

    class _GroupFailed:
        def __init__(self, exc: BaseException) -> None:
            self.exc = exc

    for k, out in backend.run_indexed(
            fn, batches, on_error=lambda exc, k: _GroupFailed(exc),
            timeout=None if timeout is None else timeout * largest):
        members = groups[k]
        if not isinstance(out, _GroupFailed) and (
                not isinstance(out, list) or len(out) != len(members)):
            got = len(out) if isinstance(out, list) else type(out).__name__
            out = _GroupFailed(RuntimeError(
                f"the batched function returned {got} results for a group of "
                f"{len(members)} tasks"))
        for j, i in enumerate(members):
            if isinstance(out, _GroupFailed):
                if on_error is None:
                    raise out.exc
                yield i, on_error(out.exc, i)
            else:
                yield i, out[j]


def make_backend(name: str, workers: int, fresh_process: bool = False, **ray_kwargs: Any
                 ) -> Backend:
    """``local`` (``workers`` processes; 0 or 1: serial in this process unless
    ``fresh_process``) or ``ray`` (``workers`` CPUs of a local Ray; ``ray_kwargs`` go to
    :class:`RayBackend`)."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an int >= 0, got {workers!r}")
    if name == "local":
        if workers <= 1 and not fresh_process:
            return SerialBackend()
        return LocalBackend(max(workers, 1), fresh_process)
    if name == "ray":
        return RayBackend(num_cpus=workers if workers > 0 else None,
                          fresh_process=fresh_process, **ray_kwargs)
    raise ValueError(f"unknown backend {name!r}; known: local, ray")


# ---------------------------------------------------------------------------- the lock
class LockedError(RuntimeError):
    """Another process (or another :class:`RunLock` of this one) holds the lock.

    :attr:`holder`: what the lock file says of its holder (``pid``, ``host``, ``since``;
    empty where it is not yet written)."""

    def __init__(self, message: str, lock_file: Path, holder: dict[str, str]) -> None:
        super().__init__(message)
        self.lock_file = lock_file
        self.holder = holder


if sys.platform == "win32":  # pragma: no cover - not part of the tested set-up
    import msvcrt

    def _try_lock(fd: int) -> None:
        msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)

else:
    import fcntl

    def _try_lock(fd: int) -> None:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _read_holder(lock_file: Path) -> dict[str, str]:
    """``{"pid", "host", "since"}`` from a lock file's ``pid host since`` line."""
    try:
        words = lock_file.read_text(encoding="utf-8", errors="replace").split()
    except OSError:
        return {}
    if not words or not words[0].isdigit():
        return {}
    return dict(zip(("pid", "host", "since"), words))


class RunLock:
    """An exclusive lock on ``target`` (a file or folder, existing or not) for as long as
    a process works on it; reentrant for this object.

    The lock file is ``<resolved target>.lock`` (``hidden``: ``.<name>.lock``, hidden
    from listings) beside the target's resolved path, so every path to the same target
    (symlinks included) takes the same lock. It holds one line, ``<pid> <host> <UTC start
    time>``. A second holder fails at once with :class:`LockedError` (or ``error``, a
    subclass of it) naming the holder. The operating system releases the lock when its
    process ends, however it ends; the lock file is removed on release.
    """

    def __init__(self, target: Path | str, hidden: bool = False,
                 error: type[LockedError] = LockedError) -> None:
        self.target = Path(target)
        resolved = Path(os.path.realpath(self.target))
        name = f".{resolved.name}.lock" if hidden else f"{resolved.name}.lock"
        self.path = resolved.with_name(name)
        self.error = error
        self._fd: int | None = None
        self._depth = 0  # nested acquisitions by this object

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def holder(self) -> dict[str, str]:
        """What the lock file says of its holder (``{}`` when there is none)."""
        return _read_holder(self.path)

    def acquire(self) -> RunLock:
        """Take the lock (:class:`LockedError` when another holds it; nested calls of
        this object count, each :meth:`release` undoes one)."""
        if self._fd is not None:
            self._depth += 1
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                _try_lock(fd)
            except OSError:
                os.close(fd)
                holder = self.holder()
                who = (f"pid {holder['pid']} on {holder.get('host', '?')} since "
                       f"{holder.get('since', '?')}" if holder else "a process (pid not "
                       "yet written)")
                raise self.error(f"{self.target} is locked by {who} (lock file {self.path})",
                                 self.path, holder) from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except OSError:
                same = False
            if same:  # a stale file left by a dead holder is simply taken over
                stamp = datetime.now(UTC).isoformat(timespec="seconds")
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()} {platform.node()} {stamp}\n".encode())
                self._fd = fd
                self._depth = 1
                return self
            os.close(fd)  # released and removed by its holder meanwhile: try again
        raise self.error(f"could not lock {self.path}", self.path, {})  # pragma: no cover

    def release(self) -> None:
        """Undo one :meth:`acquire`; the last gives the lock up and removes its file
        (no-op when not held)."""
        if self._fd is None:
            return
        self._depth -= 1
        if self._depth > 0:
            return
        fd, self._fd = self._fd, None
        # removed while still held: a process that opened the file meanwhile finds it gone
        # after locking it and locks a new one (see acquire)
        with contextlib.suppress(OSError):
            self.path.unlink()
        os.close(fd)

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# ---------------------------------------------------------------------------- atomic writes
@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) to write to; renamed to ``path``
    when the block ends without an exception, removed when it raises. For writers that
    take a file name (``model.save(tmp)``)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (a temporary file, flushed to disk, renamed
    into place); on a failure ``path`` is unchanged and no temporary file is left."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_text(path: Path | str, text: str, encoding: str = "utf-8") -> None:
    """:func:`atomic_write_bytes` of ``text`` encoded with ``encoding``."""
    atomic_write_bytes(path, text.encode(encoding))


def check_writable_dir(path: Path | str, what: str = "the output folder") -> None:
    """Check that ``path`` is (or can be made as) a folder this process can write to:
    made if missing, then a temporary file created and removed in it (and in its
    ``figures`` subfolder where there is one), so a program finds out before its work,
    not after it.

    :raises ValueError: naming ``what``, the path and the cause.
    """
    path = Path(path)
    try:
        if path.exists() and not path.is_dir():
            raise ValueError(f"{what} {path} is not a folder")
        path.mkdir(parents=True, exist_ok=True)
        for folder in (path, path / "figures"):
            if folder.is_dir():
                fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-check-")
                os.close(fd)
                os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {path} is not writable ({exc.strerror or exc}): give "
                         "another one, or make it writable, before anything is run") from None


# ---------------------------------------------------------------------------- versions
def versions() -> dict[str, str]:
    """``{"nmpc_gym", "python", "numpy", "scipy", "gymnasium", ...}``: the versions of
    Python, this package and the installed ones of :data:`VERSION_PACKAGES` (from their
    distributions' metadata, so nothing is imported)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    import nmpc_gym

    out = {"nmpc_gym": nmpc_gym.__version__, "python": platform.python_version()}
    for name in VERSION_PACKAGES:
        module = sys.modules.get(name)
        found = getattr(module, "__version__", None) if module is not None else None
        if found is None:
            try:
                found = dist_version(name)
            except PackageNotFoundError:
                continue
        out[name] = str(found)
    return out

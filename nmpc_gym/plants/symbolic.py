"""Plants from equations: sympy dynamics turned into the compiled kernels of a
:class:`~nmpc_gym.plants.spec.PlantSpec`, with exact Jacobians.

A user writes a plant's continuous dynamics, measured and tracked outputs, optional
penalty residuals, termination conditions and friction **symbolically**, with named
states, inputs and parameters (the parameter names are the fields of the plant's frozen
params dataclass, in ``as_array()`` order), as a function of a :class:`PlantSymbols`::

    def equations(s):                      # s.theta, s.omega, s.tau, s.m, ... (sympy)
        h = s.friction(0, s.omega)         # h_f of input 0 at the velocity omega
        J = s.m * s.l**2 + s.J0
        return PlantEquations(
            rhs=[s.omega, (s.tau - h - s.m * s.g * s.l * sympy.sin(s.theta)) / J],
            measured={"theta": s.theta}, tracked={"theta": s.theta},
            penalty=[Bound(s.omega, lower=-s.limit, upper=s.limit)],
            status=[("overspeed", sympy.Abs(s.omega))])

    plant = generate_plant(equations, name="pendulum", states=("theta", "omega"),
                           inputs=("tau",), params_cls=PendulumParams)
    spec = PlantSpec(**plant.spec_fields({"theta": "rad", "omega": "rad/s",
                                          "tau": "N*m"}), u_low=..., ...)

:func:`generate_plant` differentiates the equations with sympy, shares common
subexpressions (``sympy.cse``) and prints the numba source of the kernels ``rhs``,
``rhs_jac`` (exact ``df/dx`` and ``df/dud``), an RK4 ``step``, ``track``, ``measure``,
``penalty``, ``friction_acting`` and ``status`` (signatures in :mod:`nmpc_gym.plants.spec`);
the CasADi form for the reference solver (:mod:`nmpc_gym.plants.casadi_forms`) is
converted from the same expressions (:meth:`GeneratedPlant.casadi`, named in the spec's
``symbolic`` field).

**Friction** enters as ``s.friction(j, v)``: the friction torque/force ``h_f(v)`` of input
``j`` (row ``fp[j]`` of the friction model) at the velocity expression ``v``. The kernels
evaluate it with the spec's friction kernel, ``h, dh = fk(v, fp, j)``, at run time, and the
Jacobians use ``dh`` by the chain rule (``d h_f(v) / dx = dh * dv/dx``), as the
hand-written plants do; the friction model stays a run-time choice.

**Mechanical form.** Second-order dynamics ``M(x) a = F(x, ud, h_f)`` may be given as
``mass_matrix`` and ``forces`` (``a`` the last ``k`` state derivatives, ``rhs`` then the
first ``nx - k``): the kernels compute ``M^-1`` by its adjugate (``k <= 4``) and the
Jacobian as ``M^-1 (dF/dx - dM/dx a)``, which keeps the code as short as a hand-written
solve (a symbolic inverse differentiated by sympy is not).

**Penalty** residuals are dead zones: :class:`Bound` ``(c, lower, upper)`` is the residual
``sqrt(weight) * (c - upper)`` above ``upper``, ``sqrt(weight) * (c - lower)`` below
``lower`` and 0 between; ``s.limit`` is the penalty's ``limit`` (``pen[1]``); a weight
``<= 0`` switches all residuals off. **Status**: ``(reason, e)`` pairs; the state is
non-physical with code ``1 + i`` when ``e_i > limits[i]`` (the env's status limits).

**Cache.** The generated source is written once to a cache folder,
``$NMPC_GYM_CACHE_DIR/generated`` or ``$XDG_CACHE_HOME/nmpc_gym/generated`` (default
``~/.cache/nmpc_gym/generated``), as a file named by a hash of the equations (the source
file that defines the equations function, the names and the generator's version) and
imported from there as a module, so numba's ``cache=True`` finds its compiled kernels in
the next process: a second process neither imports sympy nor recompiles. The equations
function's whole source file is hashed; an equations function that calls code of other
modules should change ``version=`` when that code changes. A file is written to a
temporary name and linked into place only if absent (atomic; two processes generating
at once write equal files and the first one wins).

**Why sympy, not CasADi.** sympy gives expressions that we can differentiate, simplify
and print as plain Python/numba code: the compiled kernels need no C compiler and have no
run-time dependency (sympy is needed only to generate, ``pip install
'nmpc_gym[symbolic]'``). CasADi's code generation emits C, and its functions cannot be
called from numba-compiled code; the CasADi form the reference solver needs comes from the
same sympy expressions (:func:`~nmpc_gym.plants.casadi_forms.sympy_to_casadi`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import json
import keyword
import os
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

__all__ = ["GENERATOR_VERSION", "Bound", "GeneratedPlant", "PlantEquations", "PlantSymbols",
           "cache_dir", "generate_plant", "numba_code", "require_sympy"]

#: Version of the generated code's form; part of the cache key (bump on any change of
#: what :func:`generate_plant` writes).
GENERATOR_VERSION = "1"

_RESERVED = frozenset({"states", "inputs", "params", "limit", "friction", "names"})
#: The most generalised coordinates a mass matrix may have (its adjugate is expanded).
MAX_MASS_MATRIX = 4


def require_sympy():
    """The ``sympy`` module, or an ``ImportError`` that says how to install it."""
    try:
        import sympy
    except ImportError as exc:  # pragma: no cover - sympy is installed in the test env
        raise ImportError("generating a plant from equations needs sympy: pip install "
                          "'nmpc_gym[symbolic]'") from exc
    return sympy


_PRINTER = None


def numba_code(expr) -> str:
    """``expr`` printed as Python code that numba compiles (``math.*`` functions)."""
    global _PRINTER
    if _PRINTER is None:
        from sympy.printing.pycode import PythonCodePrinter

        _PRINTER = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    return _PRINTER.doprint(expr)


# --------------------------------------------------------------------------------------
# What the user writes
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bound:
    """A dead-zone penalty residual on the expression ``expr`` (of states and parameters):
    ``expr - upper`` above ``upper``, ``expr - lower`` below ``lower``, 0 between (times
    ``sqrt(weight)``); ``None`` for a side without a bound. ``lower``/``upper`` may use
    ``PlantSymbols.limit`` (the penalty's ``limit``)."""

    expr: Any
    lower: Any = None
    upper: Any = None

    def __post_init__(self):
        if self.lower is None and self.upper is None:
            raise ValueError("a Bound needs a lower or an upper bound (or both)")


@dataclass(frozen=True)
class PlantEquations:
    """A plant's equations in sympy (see the module docstring).

    :param rhs: ``dx/dt`` (``nx`` expressions of states, inputs ``ud = u + d``, parameters
        and friction terms), or, with ``mass_matrix``, its first ``nx - k`` rows.
    :param measured: measured outputs ``{name: h_i(x, p)}``, in order.
    :param tracked: tracked outputs ``{name: g_i(x, p)}``, in order.
    :param mass_matrix: optional ``k x k`` matrix ``M(x, p)`` (nested sequences or a sympy
        Matrix): the last ``k`` state derivatives ``a`` solve ``M a = forces``.
    :param forces: the ``k`` right-hand sides ``F(x, ud, p, h_f)`` of the mass-matrix form.
    :param penalty: penalty residuals (:class:`Bound`), cost ``|r|^2 / 2``.
    :param status: ``(reason, e)`` pairs: ``e(x, ud, p) > limits[i]`` ends the episode.
    """

    rhs: Sequence[Any]
    measured: Mapping[str, Any]
    tracked: Mapping[str, Any]
    mass_matrix: Any = None
    forces: Sequence[Any] | None = None
    penalty: Sequence[Bound] = ()
    status: Sequence[tuple[str, Any]] = ()


class PlantSymbols:
    """The sympy symbols a plant's equations are written in: one attribute per state,
    input and parameter name (real symbols), ``states``/``inputs``/``params`` (tuples in
    order), ``limit`` (the penalty's limit) and :meth:`friction`."""

    def __init__(self, states: Sequence[str], inputs: Sequence[str], params: Sequence[str]):
        sp = require_sympy()
        self.names = (tuple(states), tuple(inputs), tuple(params))
        mk = lambda names: tuple(sp.Symbol(n, real=True) for n in names)  # noqa: E731
        self.states, self.inputs, self.params = (mk(n) for n in self.names)
        for sym in self.states + self.inputs + self.params:
            setattr(self, sym.name, sym)
        self.limit = sp.Symbol("limit", real=True)
        self._friction: dict[int, tuple[Any, Any]] = {}

    def friction(self, j: int, velocity):
        """The friction torque/force ``h_f(velocity)`` of input ``j`` (friction row
        ``fp[j]``), a symbol the kernels evaluate with the friction model at run time.
        ``velocity`` is an expression of states, inputs and parameters; each input has at
        most one friction term (calling again with the same velocity returns it)."""
        sp = require_sympy()
        nu = len(self.inputs)
        if isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < nu:
            raise ValueError(f"friction(j, v): j must be an input index in 0..{nu - 1}, "
                             f"got {j!r}")
        v = sp.sympify(velocity)
        old = self._friction.get(j)
        if old is not None:
            if sp.simplify(old[1] - v) != 0:
                raise ValueError(f"friction of input {j} is already used at velocity "
                                 f"{old[1]}, now at {v}: one friction term per input")
            return old[0]
        h = sp.Symbol(f"h_f{j}", real=True)
        self._friction[j] = (h, v)
        return h


def _check_names(what: str, names) -> tuple[str, ...]:
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise TypeError(f"{what} must be a sequence of names (strings), got {names!r}")
    names = tuple(names)
    for n in names:
        if not n.isidentifier() or keyword.iskeyword(n) or n in _RESERVED:
            raise ValueError(f"{what}: {n!r} is not allowed (an identifier, not a keyword, "
                             f"not one of {sorted(_RESERVED)})")
    return names


# --------------------------------------------------------------------------------------
# Code emission
# --------------------------------------------------------------------------------------
def _emit_nodes(defs, calls, exprs, prefix="t"):
    """Common subexpressions of ``exprs`` (a list) and the definitions and friction calls
    they need, as code lines in dependency order, and the reduced ``exprs``.

    ``defs``: ``[(symbol, expr)]`` (intermediate quantities, may use earlier ones);
    ``calls``: ``[(h_symbol, dh_symbol, velocity, j)]`` (``h, dh = fk(velocity, fp, j)``).
    """
    sp = require_sympy()
    all_exprs = [e for _, e in defs] + [c[2] for c in calls] + list(exprs)
    repl, reduced = sp.cse(all_exprs, symbols=sp.numbered_symbols(prefix), order="canonical")
    nd, nc = len(defs), len(calls)
    red_defs, red_calls, red_out = reduced[:nd], reduced[nd:nd + nc], reduced[nd + nc:]
    nodes = []  # (provides, expr, line-maker)
    for sym, e in repl:
        nodes.append(((sym,), e, lambda s=sym, e=e: [f"    {s.name} = {numba_code(e)}"]))
    for (sym, _), e in zip(defs, red_defs, strict=True):
        nodes.append(((sym,), e, lambda s=sym, e=e: [f"    {s.name} = {numba_code(e)}"]))
    for (h, dh, _, j), v in zip(calls, red_calls, strict=True):
        nodes.append(((h, dh), v, (h, dh, v, j)))
    defined = {s for n in nodes for s in n[0]}
    deps = [e.free_symbols & defined if hasattr(e, "free_symbols") else set()
            for _, e, _ in nodes]
    owner = {s: i for i, n in enumerate(nodes) for s in n[0]}
    # only what the outputs need
    needed_syms: set = set()
    stack = [s for e in red_out for s in _used([e]) if s in defined]
    while stack:
        s = stack.pop()
        if s in needed_syms:
            continue
        needed_syms.add(s)
        stack.extend(d for d in deps[owner[s]] if d not in needed_syms)
    needed = sorted({owner[s] for s in needed_syms})
    lines: list[str] = []
    done: set = set()
    used = _used(red_out)
    pending = list(needed)
    while pending:
        k = next((k for k, i in enumerate(pending) if deps[i] <= done), None)
        if k is None:  # pragma: no cover - cse output is acyclic
            raise RuntimeError("cyclic definitions in the generated code")
        i = pending.pop(k)
        provides, expr, make = nodes[i]
        used |= _used([expr])
        if isinstance(make, tuple):
            h, dh, v, j = make
            call = f"fk({numba_code(v)}, fp, {j})"
            if dh in needed_syms and h in needed_syms:
                lines.append(f"    {h.name}, {dh.name} = {call}")
            elif dh in needed_syms:
                lines.append(f"    {dh.name} = {call}[1]")
            else:
                lines.append(f"    {h.name} = {call}[0]")
        else:
            lines.extend(make())
        done.update(provides)
    return lines, list(red_out), used


def _value(e) -> str:
    if e == 0:
        return "0.0"
    if getattr(e, "is_Number", False):
        return repr(float(e))
    return numba_code(e)


def _unpack(syms, source: str, used) -> list[str]:
    return [f"    {s.name} = {source}[{i}]" for i, s in enumerate(syms) if s in used]


def _used(lines_exprs) -> set:
    out = set()
    for e in lines_exprs:
        if hasattr(e, "free_symbols"):
            out |= e.free_symbols
    return out


class _Generator:
    """The numba source of a plant's kernels from its equations (internal symbols)."""

    def __init__(self, name, states, inputs, params, eqs: PlantEquations, syms: PlantSymbols,
                 key: str):
        sp = require_sympy()
        self.sp = sp
        self.name, self.key = name, key
        self.state_names, self.input_names, self.param_names = states, inputs, params
        nx, nu = len(states), len(inputs)
        self.nx, self.nu = nx, nu
        # internal symbols: safe names in the generated code
        self.X = [sp.Symbol(f"x_{i}", real=True) for i in range(nx)]
        self.U = [sp.Symbol(f"u_{i}", real=True) for i in range(nu)]
        self.P = [sp.Symbol(f"p_{i}", real=True) for i in range(len(params))]
        self.lim = sp.Symbol("lim", real=True)
        fr = sorted(syms._friction.items())
        self.HF = {j: sp.Symbol(f"hf_{j}", real=True) for j, _ in fr}
        self.DHF = {j: sp.Symbol(f"dhf_{j}", real=True) for j, _ in fr}
        sub = dict(zip(syms.states, self.X))
        sub.update(zip(syms.inputs, self.U))
        sub.update(zip(syms.params, self.P))
        sub[syms.limit] = self.lim
        sub.update({h: self.HF[j] for j, (h, _) in fr})
        self.user_to_internal = sub
        base = set(self.X) | set(self.U) | set(self.P)

        def conv(what, e, allowed):
            try:
                e = sp.sympify(e)
            except (sp.SympifyError, TypeError) as exc:
                raise TypeError(f"{name}: {what} must be a sympy expression, got {e!r}") from exc
            if not isinstance(e, sp.Expr):
                raise TypeError(f"{name}: {what} must be a sympy expression, got {e!r}")
            out = e.xreplace(sub)
            bad = out.free_symbols - allowed
            if bad:
                inv = {v: k for k, v in sub.items()}
                shown = sorted(str(inv.get(b, b)) for b in bad)
                raise ValueError(f"{name}: {what} uses {shown}, which it may not (allowed: "
                                 f"{sorted(str(inv.get(a, a)) for a in allowed)})")
            return out

        xp = set(self.X) | set(self.P)
        self.fric = {j: conv(f"the velocity of friction {j}", v, base) for j, (_, v) in fr}
        dyn_allowed = base | set(self.HF.values())
        rhs = list(eqs.rhs) if not isinstance(eqs.rhs, str) else None
        if rhs is None:
            raise TypeError(f"{name}: rhs must be a sequence of expressions")
        self.mass = eqs.mass_matrix is not None
        if self.mass:
            M = sp.Matrix(eqs.mass_matrix)
            k = M.rows
            if M.cols != k or not 1 <= k <= min(MAX_MASS_MATRIX, nx):
                raise ValueError(f"{name}: mass_matrix must be square, 1x1 to "
                                 f"{MAX_MASS_MATRIX}x{MAX_MASS_MATRIX} (and k <= nx), got "
                                 f"{M.rows}x{M.cols}")
            if eqs.forces is None or len(eqs.forces) != k:
                raise ValueError(f"{name}: forces must have {k} entries (one per row of the "
                                 f"mass matrix)")
            if len(rhs) != nx - k:
                raise ValueError(f"{name}: with a {k}x{k} mass matrix rhs gives the first "
                                 f"{nx - k} of the {nx} state derivatives, got {len(rhs)}")
            self.k = k
            self.M = sp.Matrix(k, k, lambda a, b: conv(f"mass_matrix[{a}, {b}]", M[a, b], xp))
            self.F = [conv(f"forces[{a}]", f, dyn_allowed) for a, f in enumerate(eqs.forces)]
        else:
            if eqs.forces is not None:
                raise ValueError(f"{name}: forces need a mass_matrix")
            if len(rhs) != nx:
                raise ValueError(f"{name}: rhs must have {nx} entries (one per state), got "
                                 f"{len(rhs)}")
            self.k = 0
        self.rhs = [conv(f"rhs[{i}]", e, dyn_allowed) for i, e in enumerate(rhs)]
        for what, m in (("measured", eqs.measured), ("tracked", eqs.tracked)):
            if not isinstance(m, Mapping) or not m:
                raise TypeError(f"{name}: {what} must be a non-empty mapping name -> expression")
            _check_names(f"{name}: {what} names", tuple(m))
        self.measured = {n: conv(f"measured[{n!r}]", e, xp) for n, e in eqs.measured.items()}
        self.tracked = {n: conv(f"tracked[{n!r}]", e, xp) for n, e in eqs.tracked.items()}
        self.penalty = []
        for i, b in enumerate(eqs.penalty):
            if not isinstance(b, Bound):
                raise TypeError(f"{name}: penalty entries must be Bound, got {b!r}")
            pb = xp | {self.lim}
            self.penalty.append(tuple(None if v is None else conv(f"penalty[{i}]", v, pb)
                                      for v in (b.expr, b.lower, b.upper)))
        self.status = []
        for i, item in enumerate(eqs.status):
            if (not isinstance(item, tuple) or len(item) != 2
                    or not isinstance(item[0], str)):
                raise TypeError(f"{name}: status entries must be (reason, expression), got "
                                f"{item!r}")
            self.status.append((item[0], conv(f"status[{i}]", item[1], base)))
        reasons = [r for r, _ in self.status]
        if len(set(reasons)) != len(reasons):
            raise ValueError(f"{name}: status reasons must differ, got {reasons}")
        self._mass_defs()

    # ------------------------------------------------------------------ derivatives
    def _total(self, e, wrt):
        """d e / d wrt with the friction terms' chain rule."""
        sp = self.sp
        out = sp.diff(e, wrt)
        for j, h in self.HF.items():
            dv = sp.diff(self.fric[j], wrt)
            if dv != 0:
                de = sp.diff(e, h)
                if de != 0:
                    out += de * self.DHF[j] * dv
        return out

    def _mass_defs(self):
        """Definitions of the mass-matrix form: ``m_a_b``, ``F_a``, the inverse ``i_a_b``
        (adjugate over determinant) and the accelerations ``a_i``."""
        sp = self.sp
        self.defs: list[tuple[Any, Any]] = []
        if not self.mass:
            self.acc = []
            return
        k = self.k
        Ms = sp.zeros(k, k)
        for a in range(k):
            for b in range(k):
                if b < a and sp.expand(self.M[a, b] - self.M[b, a]) == 0:
                    Ms[a, b] = Ms[b, a]
                    continue
                s = sp.Symbol(f"m_{a}_{b}", real=True)
                Ms[a, b] = s
                self.defs.append((s, self.M[a, b]))
        Fs = []
        for a in range(k):
            s = sp.Symbol(f"F_{a}", real=True)
            Fs.append(s)
            self.defs.append((s, self.F[a]))
        rdet = sp.Symbol("rdet", real=True)
        if k == 1:
            self.defs.append((rdet, 1 / Ms[0, 0]))
            adj = sp.Matrix([[1]])
        else:
            self.defs.append((rdet, 1 / Ms.det(method="berkowitz")))
            adj = Ms.adjugate(method="berkowitz")
        Is = sp.zeros(k, k)
        for a in range(k):
            for b in range(k):
                if b < a and sp.expand(adj[a, b] - adj[b, a]) == 0:
                    Is[a, b] = Is[b, a]
                    continue
                s = sp.Symbol(f"i_{a}_{b}", real=True)
                Is[a, b] = s
                self.defs.append((s, adj[a, b] * rdet))
        self.Ms, self.Fs, self.Is = Ms, Fs, Is
        self.acc = []
        for a in range(k):
            s = sp.Symbol(f"a_{a}", real=True)
            self.acc.append(s)
            self.defs.append((s, sum(Is[a, b] * Fs[b] for b in range(k))))

    def f_exprs(self):
        """``dx/dt`` in internal symbols (mass form: ``a_i`` for the last ``k``)."""
        return self.rhs + self.acc

    def jac_exprs(self):
        """``(Fx, Fu)`` as nested lists of expressions."""
        nx, k = self.nx, self.k
        Z = self.X + self.U
        rows = []
        for e in self.rhs:
            rows.append([self._total(e, z) for z in Z])
        if self.mass:
            dF = [[self._total(self.F[a], z) for z in Z] for a in range(k)]
            dM = [[[self.sp.diff(self.M[a, b], z) for z in self.X] for b in range(k)]
                  for a in range(k)]
            for i in range(k):
                row = []
                for c, _ in enumerate(Z):
                    terms = 0
                    for a in range(k):
                        g = dF[a][c]
                        if c < nx:
                            g = g - sum(dM[a][b][c] * self.acc[b] for b in range(k))
                        if g != 0:
                            terms += self.Is[i, a] * g
                    row.append(terms)
                rows.append(row)
        return [r[:nx] for r in rows], [r[nx:] for r in rows]

    def _calls(self):
        return [(self.HF[j], self.DHF[j], self.fric[j], j) for j in sorted(self.HF)]

    # ------------------------------------------------------------------ kernels
    def _header(self, name, args, doc):
        return ["@njit(cache=True)", f"def {name}({args}):", f'    """{doc}"""']

    def _body(self, exprs, unpack_x="x", unpack_u="ud"):
        lines, red, used = _emit_nodes(self.defs, self._calls(), exprs)
        head = []
        if unpack_x:
            head += _unpack(self.X, unpack_x, used)
        if unpack_u:
            head += _unpack(self.U, unpack_u, used)
        head += _unpack(self.P, "p", used)
        return head + lines, red

    def kernel_rhs(self):
        f = self.f_exprs()
        lines, red = self._body(f)
        out = self._header("rhs", "x, ud, p, fk, fp, w, f",
                           "f <- dx/dt (w is not used).")
        out += lines + [f"    f[{i}] = {_value(e)}" for i, e in enumerate(red)]
        return out

    def kernel_accel(self):
        f = self.f_exprs()
        args = ", ".join(s.name for s in self.X + self.U)
        lines, red = self._body(f, unpack_x=None, unpack_u=None)
        out = self._header("accel", f"{args}, p, fk, fp",
                           "dx/dt at scalar states and inputs (the RK4 step's stages).")
        vals = ", ".join(_value(e) for e in red)
        return out + lines + [f"    return {vals}{',' if len(red) == 1 else ''}"]

    def kernel_rhs_jac(self):
        f = self.f_exprs()
        Fx, Fu = self.jac_exprs()
        flat = f + [e for r in Fx for e in r] + [e for r in Fu for e in r]
        lines, red = self._body(flat)
        out = self._header("rhs_jac", "x, ud, p, fk, fp, w, f, Fx, Fu",
                           "f <- dx/dt, Fx <- df/dx, Fu <- df/dud (exact; w is not used).")
        out += lines
        nx, nu = self.nx, self.nu
        it = iter(red)
        out += [f"    f[{i}] = {_value(next(it))}" for i in range(nx)]
        out += [f"    Fx[{i}, {j}] = {_value(next(it))}" for i in range(nx) for j in range(nx)]
        out += [f"    Fu[{i}, {j}] = {_value(next(it))}" for i in range(nx) for j in range(nu)]
        return out

    def kernel_step(self):
        nx, nu = self.nx, self.nu
        out = self._header("step", "x, ud, p, fk, fp, dt, n_sub",
                           "x_next: RK4 over dt with n_sub substeps, ud held.")
        s = [f"s{i}" for i in range(nx)]
        out += [f"    {s[i]} = x[{i}]" for i in range(nx)]
        out += [f"    v{j} = ud[{j}]" for j in range(nu)]
        us = "".join(f"v{j}, " for j in range(nu))
        out += ["    h = dt / n_sub", "    for _ in range(n_sub):"]

        def call(k, args):
            lhs = ", ".join(f"k{k}_{i}" for i in range(nx)) + ("," if nx == 1 else "")
            return f"        {lhs} = accel({', '.join(args)}, {us}p, fk, fp)"

        out.append(call(1, s))
        out.append(call(2, [f"{s[i]} + 0.5 * h * k1_{i}" for i in range(nx)]))
        out.append(call(3, [f"{s[i]} + 0.5 * h * k2_{i}" for i in range(nx)]))
        out.append(call(4, [f"{s[i]} + h * k3_{i}" for i in range(nx)]))
        out += [f"        {s[i]} += h / 6.0 * (k1_{i} + 2.0 * k2_{i} + 2.0 * k3_{i} + k4_{i})"
                for i in range(nx)]
        out.append(f"    out = np.empty({nx})")
        out += [f"    out[{i}] = {s[i]}" for i in range(nx)]
        out.append("    return out")
        return out

    def _output_map(self, name, args, doc, outs, y, C):
        sp = self.sp
        exprs = list(outs.values())
        flat = exprs + [sp.diff(e, xi) for e in exprs for xi in self.X]
        lines, red = self._body(flat, unpack_u=None)
        n = len(exprs)
        res = self._header(name, args, doc) + lines
        res += [f"    {y}[{i}] = {_value(red[i])}" for i in range(n)]
        res += [f"    {C}[{i}, {j}] = {_value(red[n + i * self.nx + j])}"
                for i in range(n) for j in range(self.nx)]
        return res

    def kernel_track(self):
        return self._output_map("track", "x, p, w, y, C",
                                "y <- g(x) (tracked output), C <- dg/dx (w is not used).",
                                self.tracked, "y", "C")

    def kernel_measure(self):
        return self._output_map("measure", "x, p, y, H",
                                "y <- h(x) (measured output), H <- dh/dx.",
                                self.measured, "y", "H")

    def kernel_penalty(self):
        sp = self.sp
        nx, npen = self.nx, max(len(self.penalty), 1)
        out = self._header("penalty", "x, p, pen, w, r, J",
                           "r <- penalty residuals (cost |r|^2 / 2), J <- dr/dx; "
                           "pen = (weight, limit).")
        out += [f"    r[{i}] = 0.0" for i in range(npen)]
        out += [f"    J[{i}, {j}] = 0.0" for i in range(npen) for j in range(nx)]
        if not self.penalty:
            return out
        out += ["    if pen[0] <= 0.0:", "        return", "    sw = math.sqrt(pen[0])",
                "    lim = pen[1]"]
        exprs, layout = [], []
        for c, lo, hi in self.penalty:
            entry = {"c": len(exprs)}
            exprs.append(c)
            for side, b in (("hi", hi), ("lo", lo)):
                if b is None:
                    continue
                entry[side] = len(exprs)
                exprs.append(b)
                entry[side + "_grad"] = len(exprs)
                exprs.extend(sp.diff(c - b, xi) for xi in self.X)
            layout.append(entry)
        lines, red, used = _emit_nodes([], [], exprs)
        out += _unpack(self.X, "x", used) + _unpack(self.P, "p", used) + lines
        for i, entry in enumerate(layout):
            c = numba_code(red[entry["c"]])
            out.append(f"    c{i} = {c}")
            kw = "if"
            for side, op in (("hi", ">"), ("lo", "<")):
                if side not in entry:
                    continue
                b = numba_code(red[entry[side]])
                out.append(f"    {kw} c{i} {op} {b}:")
                out.append(f"        r[{i}] = sw * (c{i} - ({b}))")
                g = entry[side + "_grad"]
                for j in range(nx):
                    e = red[g + j]
                    if e != 0:
                        out.append(f"        J[{i}, {j}] = sw * {_value(e)}")
                kw = "elif"
        return out

    def kernel_friction_acting(self):
        out = self._header("friction_acting", "x, ud, p, fk, fp, out",
                           "out <- the friction acting, per input (0 without friction).")
        used = _used(self.fric.values())
        out += _unpack(self.X, "x", used) + _unpack(self.U, "ud", used)
        out += _unpack(self.P, "p", used)
        for j in range(self.nu):
            if j in self.fric:
                out.append(f"    out[{j}] = fk({numba_code(self.fric[j])}, fp, {j})[0]")
            else:
                out.append(f"    out[{j}] = 0.0")
        return out

    def kernel_status(self):
        out = self._header("status", "x, ud, p, fk, fp, limits",
                           "0 if x is physical, else 1 + the index of the reason.")
        if not self.status:
            return out + ["    return 0"]
        lines, red, used = _emit_nodes([], [], [e for _, e in self.status])
        out += _unpack(self.X, "x", used) + _unpack(self.U, "ud", used)
        out += _unpack(self.P, "p", used) + lines
        for i, e in enumerate(red):
            out += [f"    if {numba_code(e)} > limits[{i}]:", f"        return {i + 1}"]
        return out + ["    return 0"]

    def source(self) -> str:
        sp = self.sp
        meta = dict(
            KEY=self.key, NAME=self.name, STATE_NAMES=self.state_names,
            INPUT_NAMES=self.input_names, PARAM_NAMES=self.param_names,
            OUTPUT_NAMES=tuple(self.measured), TRACKED_NAMES=tuple(self.tracked),
            TERMINATION_REASONS=tuple(r for r, _ in self.status),
            N_PENALTY=max(len(self.penalty), 1), WORK_SIZE=1,
            FRICTION_INPUTS=tuple(sorted(self.HF)),
        )
        parts = [
            "# ruff: noqa",
            f'"""GENERATED FILE - DO NOT EDIT: the compiled kernels of the plant {self.name!r}.',
            "",
            f"Written by nmpc_gym.plants.symbolic (generator {GENERATOR_VERSION}, sympy "
            f"{sp.__version__}) from its equations; states x = {self.state_names}, inputs ud "
            f"= {self.input_names}, params p = {self.param_names}.",
            '"""',
            "",
            "import math",
            "",
            "import numpy as np",
            "from numba import njit",
            "",
            f"GENERATOR_VERSION = {GENERATOR_VERSION!r}",
        ]
        parts += [f"{k} = {v!r}" for k, v in meta.items()]
        for make in (self.kernel_accel, self.kernel_rhs, self.kernel_rhs_jac, self.kernel_step,
                     self.kernel_track, self.kernel_measure, self.kernel_penalty,
                     self.kernel_friction_acting, self.kernel_status):
            parts += ["", ""] + make()
        return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------------------
def cache_dir() -> Path:
    """The folder of the generated plant modules: ``$NMPC_GYM_CACHE_DIR/generated``, else
    ``$XDG_CACHE_HOME/nmpc_gym/generated``, else ``~/.cache/nmpc_gym/generated``."""
    base = os.environ.get("NMPC_GYM_CACHE_DIR")
    if base:
        return Path(base) / "generated"
    xdg = os.environ.get("XDG_CACHE_HOME")
    root = Path(xdg) if xdg else Path.home() / ".cache"
    return root / "nmpc_gym" / "generated"


def _equations_source(fn: Callable) -> bytes | None:
    try:
        path = inspect.getsourcefile(fn)
    except TypeError:
        return None
    if path is None or not os.path.isfile(path):
        return None
    return Path(path).read_bytes()


def _write_once(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically unless the file exists (the first writer
    wins; readers never see a partial file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(tmp, path)  # atomic, fails if another process was first
        except FileExistsError:
            pass
        except OSError:  # no hard links on this file system
            if not path.exists():
                os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _import_file(path: Path, module_name: str):
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(module_name, None)
        raise
    return module


# --------------------------------------------------------------------------------------
# The result
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GeneratedPlant:
    """The kernels generated from a plant's equations, and what a
    :class:`~nmpc_gym.plants.spec.PlantSpec` needs from them (:meth:`spec_fields`)."""

    name: str
    params_cls: type
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    output_names: tuple[str, ...]
    tracked_names: tuple[str, ...]
    termination_reasons: tuple[str, ...]
    n_penalty: int
    work_size: int
    kernels: Any
    """The :class:`~nmpc_gym.plants.spec.PlantKernels` (compiled on first call)."""
    module: Any
    """The generated module (its ``accel`` is the scalar ``dx/dt`` of the RK4 step)."""
    path: Path
    """Where the generated source is."""
    equations: Callable = field(repr=False)
    version: str = ""

    @property
    def symbolic(self) -> str:
        """The spec's ``symbolic`` field: the builder of the CasADi form."""
        return f"{__name__}:casadi_{self.name}"

    def spec_fields(self, units: Mapping[str, Any]) -> dict[str, Any]:
        """The :class:`~nmpc_gym.plants.spec.PlantSpec` fields that come from the
        equations: ``name``, ``params_cls``, the signals (``states``, ``inputs``,
        ``outputs``, ``tracked``, with their units from ``units``, a mapping signal name
        -> unit, or -> ``(unit, description)``, that covers every state, input and output
        name), ``kernels``,
        ``work_size``, ``n_penalty`` and the CasADi builder ``symbolic``. The status
        kernel's reasons are :attr:`termination_reasons` (for the spec's ``Safety``)."""
        from nmpc_gym.plants.spec import Signal, Signals

        if not isinstance(units, Mapping):
            raise TypeError(f"units must be a mapping signal name -> unit, got {units!r}")
        names = (self.state_names + self.input_names + self.output_names
                 + self.tracked_names)
        missing = sorted({n for n in names if n not in units})
        if missing:
            raise ValueError(f"{self.name}: no unit for {missing} (units must name every "
                             f"state, input and output)")

        def one(n):
            u = units[n]
            return Signal(n, *u) if isinstance(u, tuple) else Signal(n, u)

        def sig(group):
            return Signals(tuple(one(n) for n in group))

        return dict(name=self.name, params_cls=self.params_cls,
                    states=sig(self.state_names), inputs=sig(self.input_names),
                    outputs=sig(self.output_names), tracked=sig(self.tracked_names),
                    kernels=self.kernels, work_size=self.work_size, n_penalty=self.n_penalty,
                    symbolic=self.symbolic)

    def casadi(self):
        """The CasADi form of the plant (:class:`~nmpc_gym.plants.casadi_forms.SymbolicPlant`)
        for the reference solver, converted from the same sympy equations."""
        import casadi as ca

        from nmpc_gym.plants.casadi_forms import SymbolicPlant, sympy_to_casadi

        gen = _build_generator(self.equations, self.name, self.state_names, self.input_names,
                               self.param_names, self.path.stem)
        nx, nu, npar = len(self.state_names), len(self.input_names), len(self.param_names)

        def base(x, p, ud=None):
            m = {s: x[i] for i, s in enumerate(gen.X)}
            m.update({s: p[i] for i, s in enumerate(gen.P)})
            if ud is not None:
                m.update({s: ud[i] for i, s in enumerate(gen.U)})
            return m

        def rhs(x, ud, p, friction):
            m, memo = base(x, p, ud), {}
            for j in sorted(gen.HF):
                m[gen.HF[j]] = friction(sympy_to_casadi(gen.fric[j], m, memo), j)
            for s, e in gen.defs:  # mass form: in dependency order
                m[s] = sympy_to_casadi(e, m, memo)
            return ca.vertcat(*(sympy_to_casadi(e, m, memo) for e in gen.f_exprs()))

        def track(x, p):
            m, memo = base(x, p), {}
            return ca.vertcat(*(sympy_to_casadi(e, m, memo) for e in gen.tracked.values()))

        def penalty(x, p, pen):
            if not gen.penalty:
                return ca.SX.zeros(1)
            m, memo = base(x, p), {}
            m[gen.lim] = pen[1]
            sw = ca.sqrt(ca.fmax(pen[0], 0.0))
            res = []
            for c, lo, hi in gen.penalty:
                cc = sympy_to_casadi(c, m, memo)
                r = ca.SX(0.0)
                if lo is not None:
                    b = sympy_to_casadi(lo, m, memo)
                    r = ca.if_else(cc < b, cc - b, r)
                if hi is not None:
                    b = sympy_to_casadi(hi, m, memo)
                    r = ca.if_else(cc > b, cc - b, r)
                res.append(sw * r)
            return ca.vertcat(*res)

        n_friction = max(gen.HF) + 1 if gen.HF else 0
        return SymbolicPlant(self.name, nx, nu, npar, len(self.tracked_names), self.n_penalty,
                             rhs, track, penalty, n_friction=n_friction)


_GENERATED: dict[str, GeneratedPlant] = {}


def __getattr__(attr: str):
    """``casadi_<plant>``: the CasADi builder of a plant generated in this process (what a
    generated spec's ``symbolic`` names)."""
    if attr.startswith("casadi_"):
        name = attr[len("casadi_"):]
        plant = _GENERATED.get(name)
        if plant is None:
            raise AttributeError(f"no plant {name!r} was generated in this process (import "
                                 f"the module that generates it first)")
        return plant.casadi
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def _build_generator(equations, name, states, inputs, params, key) -> _Generator:
    syms = PlantSymbols(states, inputs, params)
    eqs = equations(syms)
    if not isinstance(eqs, PlantEquations):
        raise TypeError(f"{name}: the equations function must return a PlantEquations, got "
                        f"{type(eqs).__name__}")
    return _Generator(name, states, inputs, params, eqs, syms, key)


def generate_plant(equations: Callable[[PlantSymbols], PlantEquations], *, name: str,
                   states: Sequence[str], inputs: Sequence[str], params_cls: type,
                   version: str = "", cache: str | os.PathLike | None = None,
                   ) -> GeneratedPlant:
    """The compiled kernels of the plant whose equations ``equations(s)`` returns (see
    the module docstring), generated once and cached.

    :param equations: ``equations(s: PlantSymbols) -> PlantEquations``.
    :param name: the plant's registry name (an identifier).
    :param states: state names, in the order of ``x``.
    :param inputs: input names, in the order of ``u``.
    :param params_cls: the frozen params dataclass; its fields (``as_array()`` order) are
        the parameter names.
    :param version: a string to change when code the equations call (outside their source
        file) changes; part of the cache key.
    :param cache: the cache folder (default :func:`cache_dir`).
    """
    from nmpc_gym.plants.spec import PlantKernels

    if not callable(equations):
        raise TypeError(f"equations must be a function of the PlantSymbols, got {equations!r}")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be an identifier, got {name!r}")
    states = _check_names("states", states)
    inputs = _check_names("inputs", inputs)
    try:
        params = tuple(f.name for f in fields(params_cls))
    except TypeError:
        raise TypeError(f"params_cls must be a dataclass, got {params_cls!r}") from None
    params = _check_names("params_cls fields", params)
    if not states or not inputs:
        raise ValueError("a plant needs at least one state and one input")
    every = states + inputs + params
    dup = sorted({n for n in every if every.count(n) > 1})
    if dup:
        raise ValueError(f"states, inputs and parameters need distinct names; repeated: {dup}")
    if not isinstance(version, str):
        raise TypeError(f"version must be a string, got {version!r}")
    folder = Path(cache) if cache is not None else cache_dir()
    source = _equations_source(equations)
    gen = None
    if source is None:  # no source file to hash: hash the equations themselves
        gen = _build_generator(equations, name, states, inputs, params, "")
        material = repr([gen.f_exprs(), gen.defs, gen.jac_exprs()[0], gen.measured,
                         gen.tracked, gen.penalty, gen.status, gen.fric]).encode()
    else:
        material = source
    digest = hashlib.sha256(json.dumps(
        [GENERATOR_VERSION, name, states, inputs, params, version,
         getattr(equations, "__qualname__", ""), hashlib.sha256(material).hexdigest()]
    ).encode()).hexdigest()[:20]
    path = folder / f"{name}_{digest}.py"
    if not path.exists():
        if gen is None:
            gen = _build_generator(equations, name, states, inputs, params, digest)
        gen.key = digest
        _write_once(path, gen.source())
    module_name = f"_nmpc_gym_generated_{name}_{digest}"
    module = sys.modules.get(module_name) or _import_file(path, module_name)
    if (getattr(module, "KEY", None) != digest or module.STATE_NAMES != states
            or module.INPUT_NAMES != inputs or module.PARAM_NAMES != params):
        raise ValueError(f"the generated module {path} does not belong to these equations; "
                         f"delete it to regenerate")
    kernels = PlantKernels(
        rhs=module.rhs, rhs_jac=module.rhs_jac, step=module.step, track=module.track,
        measure=module.measure, penalty=module.penalty,
        friction_acting=module.friction_acting, status=module.status)
    plant = GeneratedPlant(
        name=name, params_cls=params_cls, state_names=states, input_names=inputs,
        param_names=params,
        output_names=module.OUTPUT_NAMES, tracked_names=module.TRACKED_NAMES,
        termination_reasons=module.TERMINATION_REASONS, n_penalty=module.N_PENALTY,
        work_size=module.WORK_SIZE, kernels=kernels, module=module, path=path,
        equations=equations, version=version)
    _GENERATED[name] = plant
    return plant

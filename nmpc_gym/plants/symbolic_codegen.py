"""The numba code generator of :mod:`nmpc_gym.plants.symbolic`: the printer of sympy
expressions as numba-compilable Python (:func:`numba_code`) and the emitter that writes a
plant's kernels (``rhs``, ``rhs_jac``, the RK4 ``step``, ``track``, ``measure``,
``penalty``, ``friction_acting``, ``status``) from its checked equations, common
subexpressions shared (``sympy.cse``) and the mass-matrix form solved by its adjugate."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from nmpc_gym.plants.symbolic import (
    GENERATOR_VERSION,
    Bound,
    PlantEquations,
    PlantSymbols,
    _check_names,
    require_sympy,
)

__all__ = ["MAX_MASS_MATRIX", "numba_code"]

#: The most generalised coordinates a mass matrix may have (its adjugate is expanded).
MAX_MASS_MATRIX = 4

_PRINTER = None


def numba_code(expr) -> str:
    """``expr`` printed as Python code that numba compiles (``math.*`` functions)."""
    global _PRINTER
    if _PRINTER is None:
        from sympy.printing.pycode import PythonCodePrinter

        _PRINTER = PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})
    return _PRINTER.doprint(expr)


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
        return ["@njit(cache=True, no_cfunc_wrapper=True)", f"def {name}({args}):",
                f'    """{doc}"""']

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

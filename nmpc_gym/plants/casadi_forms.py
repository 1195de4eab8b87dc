"""CasADi forms of the paper's plants, for the reference solver
(:mod:`nmpc_gym.agents.reference_solver`).

Each plant's :class:`~nmpc_gym.plants.spec.PlantSpec` names its builder in ``symbolic``
(``"nmpc_gym.plants.casadi_forms:arm"`` etc.). A builder takes no arguments and returns a
:class:`SymbolicPlant`: the plant's dynamics, tracked output and penalty residuals as
functions of CasADi ``SX`` expressions, written independently of the compiled kernels
(they are what the reference solver checks the compiled solver against), with the same
meaning as the spec's kernels (signatures in :mod:`nmpc_gym.plants.spec`):

- ``rhs(x, ud, p, friction) -> SX (nx)``: ``dx/dt`` with friction at the applied input
  ``ud = u + d``; ``friction(v, j) -> SX`` is the friction torque of joint ``j`` (row
  ``fp[j]``) at velocity ``v``, supplied by the caller;
- ``track(x, p) -> SX (n_tracked)``: the tracked output ``g(x)``;
- ``penalty(x, p, pen) -> SX (n_penalty)``: the penalty residuals ``r`` (cost
  ``|r|^2 / 2``), in the same ``max(0, .)`` form as the spec's compiled ``penalty``;
  ``pen = (weight, limit)``.

A plant written outside the package provides its own builder the same way. The crane's
equations are converted from the sympy expressions of
:mod:`nmpc_gym.plants.crane.equations` (the source of its compiled model), not derived a
second time; sympy is needed only when the crane's form is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca

__all__ = ["FrictionFn", "SymbolicPlant", "arm", "crane", "mobile_robot", "sympy_to_casadi"]

#: ``friction(v, j)``: friction torque of joint ``j`` at velocity ``v`` (CasADi SX).
FrictionFn = Callable[[ca.SX, int], ca.SX]


@dataclass(frozen=True)
class SymbolicPlant:
    """The CasADi form of a plant (module docstring)."""

    name: str
    nx: int
    nu: int
    n_params: int
    """Length of ``p = params.as_array()``."""
    n_tracked: int
    n_penalty: int
    rhs: Callable[[ca.SX, ca.SX, ca.SX, FrictionFn], ca.SX]
    track: Callable[[ca.SX, ca.SX], ca.SX]
    penalty: Callable[[ca.SX, ca.SX, ca.SX], ca.SX]
    n_friction: int | None = None
    """Friction rows ``rhs`` reads (joints ``0 .. n_friction - 1``); None: ``nu``."""

    def __post_init__(self):
        if self.n_friction is None:
            object.__setattr__(self, "n_friction", self.nu)
        for n in ("nx", "nu", "n_params", "n_tracked", "n_penalty", "n_friction"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"SymbolicPlant({self.name!r}).{n} must be an int >= 0, "
                                 f"got {v!r}")


def _index(order: tuple[str, ...], *names: str) -> tuple[int, ...]:
    return tuple(order.index(n) for n in names)


def _penalty_weight(pen: ca.SX) -> ca.SX:
    """``sqrt(weight)`` of the residuals; a weight <= 0 switches the penalty off."""
    return ca.sqrt(ca.fmax(pen[0], 0.0))


# --------------------------------------------------------------------------------- arm
def arm() -> SymbolicPlant:
    """The 2-DOF arm, eq. (5)-(6): ``H(q) ddq + h(q, dq) + h_f(dq) = u + d``; tracked
    output ``q``; penalties on joint speeds beyond ``limit``."""
    from nmpc_gym.plants.arm.model import ARM_PARAM_ORDER

    iM1, iM2, iI1, iI2, iL1, iLC1, iLC2, iG = _index(
        ARM_PARAM_ORDER, "m1", "m2", "I1", "I2", "l1", "lc1", "lc2", "g")

    def rhs(x: ca.SX, ud: ca.SX, p: ca.SX, friction: FrictionFn) -> ca.SX:
        m1, m2, I1, I2 = p[iM1], p[iM2], p[iI1], p[iI2]
        l1, lc1, lc2, g = p[iL1], p[iLC1], p[iLC2], p[iG]
        a1 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + I1 + I2
        a2 = m2 * l1 * lc2
        a3 = m2 * lc2 * lc2 + I2
        a4 = g * (m1 * lc1 + m2 * l1)
        a5 = g * m2 * lc2
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2, c2 = ca.sin(q2), ca.cos(q2)
        c1, c12 = ca.cos(q1), ca.cos(q1 + q2)
        d = -s2 * a2
        r1 = ud[0] - friction(dq1, 0) - (2.0 * d * dq1 * dq2 + d * dq2 * dq2 + c1 * a4
                                          + c12 * a5)
        r2 = ud[1] - friction(dq2, 1) - (-d * dq1 * dq1 + c12 * a5)
        h11 = a1 + 2.0 * c2 * a2
        h12 = a3 + c2 * a2
        det = h11 * a3 - h12 * h12
        return ca.vertcat(dq1, dq2, (a3 * r1 - h12 * r2) / det, (-h12 * r1 + h11 * r2) / det)

    def track(x: ca.SX, p: ca.SX) -> ca.SX:
        return x[0:2]

    def penalty(x: ca.SX, p: ca.SX, pen: ca.SX) -> ca.SX:
        sw, lim = _penalty_weight(pen), pen[1]
        res = []
        for j in (2, 3):
            v = x[j]
            res.append(sw * ca.if_else(v > lim, v - lim, ca.if_else(v < -lim, v + lim, 0.0)))
        return ca.vertcat(*res)

    return SymbolicPlant("arm", 4, 2, len(ARM_PARAM_ORDER), 2, 2, rhs, track, penalty)


# ------------------------------------------------------------------------------- crane
def sympy_to_casadi(expr: Any, symbols: Mapping[Any, ca.SX], memo: dict) -> ca.SX:
    """A CasADi SX expression of the sympy ``expr`` (``symbols`` maps its free symbols);
    ``memo`` shares the nodes of identical subexpressions between calls."""
    import sympy as sp

    hit = memo.get(expr)
    if hit is not None:
        return hit
    if expr.is_Symbol:
        if expr not in symbols:
            raise ValueError(f"sympy expression has an unmapped symbol {expr}")
        out = symbols[expr]
    elif expr.is_Number or expr.is_NumberSymbol:
        out = ca.SX(float(expr))
    elif expr.is_Add:
        out = sympy_to_casadi(expr.args[0], symbols, memo)
        for a in expr.args[1:]:
            out = out + sympy_to_casadi(a, symbols, memo)
    elif expr.is_Mul:
        out = sympy_to_casadi(expr.args[0], symbols, memo)
        for a in expr.args[1:]:
            out = out * sympy_to_casadi(a, symbols, memo)
    elif expr.is_Pow:
        base = sympy_to_casadi(expr.base, symbols, memo)
        e = expr.exp
        if e == sp.S.Half:
            out = ca.sqrt(base)
        elif e == -1:
            out = 1.0 / base
        elif e.is_Integer and int(e) == 2:
            out = base * base
        elif e.is_Number:
            out = base ** float(e)
        else:
            out = base ** sympy_to_casadi(e, symbols, memo)
    else:
        funcs: dict[Any, Callable[..., ca.SX]] = {
            sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.asin: ca.asin,
            sp.acos: ca.acos, sp.atan: ca.atan, sp.exp: ca.exp, sp.log: ca.log,
            sp.Abs: ca.fabs, sp.atan2: ca.atan2, sp.tanh: ca.tanh,
        }
        fun = funcs.get(expr.func)
        if fun is None:
            raise TypeError(f"no CasADi counterpart for sympy's {expr.func.__name__}")
        out = fun(*(sympy_to_casadi(a, symbols, memo) for a in expr.args))
    memo[expr] = out
    return out


@lru_cache(maxsize=1)
def _crane_function() -> ca.Function:
    """CasADi Function ``(x (6), p (9)) -> (A (3x3), b (3), pos (2))`` of eq. (16) and
    (13), converted from :mod:`nmpc_gym.plants.crane.equations` (built once)."""
    from nmpc_gym.plants.crane.equations import (
        PARAM_NAMES,
        STATE_NAMES,
        crane_dynamics_expressions,
        crane_symbols,
    )
    from nmpc_gym.plants.crane.model import CRANE_SPEC
    from nmpc_gym.plants.crane.params import CRANE_PARAM_ORDER

    s = crane_symbols()
    geo, A, b = crane_dynamics_expressions()
    x = ca.SX.sym("x", len(CRANE_SPEC.state_names))
    p = ca.SX.sym("p", len(CRANE_PARAM_ORDER))
    # by name: the sympy symbols' order need not be the kernels' order
    symbols = {sym: x[CRANE_SPEC.state_names.index(n)] for sym, n in zip(s.states, STATE_NAMES)}
    symbols.update({sym: p[CRANE_PARAM_ORDER.index(n)] for sym, n in zip(s.params, PARAM_NAMES)})
    memo: dict = {}
    conv = lambda e: sympy_to_casadi(e, symbols, memo)  # noqa: E731
    A_ca = ca.SX(3, 3)
    for i in range(3):
        for j in range(3):
            A_ca[i, j] = conv(A[i, j])
    b_ca = ca.vertcat(*(conv(b[i]) for i in range(3)))
    pos = ca.vertcat(conv(geo["x"]), conv(geo["z"]))
    return ca.Function("crane_eq16", [x, p], [A_ca, b_ca, pos], ["x", "p"],
                       ["A", "b", "pos"])


def _solve3(A: ca.SX, r: ca.SX) -> ca.SX:
    """``A^-1 r`` for a 3x3 ``A`` by the adjugate (as the compiled model does)."""
    c = [[A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1], A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2],
          A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]],
         [A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2], A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0],
          A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]],
         [A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0], A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1],
          A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]]]
    det = A[0, 0] * c[0][0] + A[0, 1] * c[1][0] + A[0, 2] * c[2][0]
    return ca.vertcat(*((c[i][0] * r[0] + c[i][1] * r[1] + c[i][2] * r[2]) / det
                        for i in range(3)))


def crane() -> SymbolicPlant:
    """The 2D crane, eq. (16): ``A(L) ddL = b(L, dL) - u_eff``, ``u_eff = (0, u + d +
    h_f(omega))``, ``omega = (dL1 / rho1, (dL2 + dL3) / rho2)``; tracked output the load
    position (13); penalty on the pushing-rope margin ``(L1^2 + L2^2 - limit l^2) / l^2``
    beyond zero."""
    from nmpc_gym.plants.crane.params import CRANE_PARAM_ORDER

    iL, iRHO1, iRHO2 = _index(CRANE_PARAM_ORDER, "l", "rho1", "rho2")

    def rhs(x: ca.SX, ud: ca.SX, p: ca.SX, friction: FrictionFn) -> ca.SX:
        A, b, _ = _crane_function()(x, p)
        u1 = ud[0] + friction(x[3] / p[iRHO1], 0)
        u2 = ud[1] + friction((x[4] + x[5]) / p[iRHO2], 1)
        dd = _solve3(A, ca.vertcat(b[0], b[1] - u1, b[2] - u2))
        return ca.vertcat(x[3], x[4], x[5], dd)

    def track(x: ca.SX, p: ca.SX) -> ca.SX:
        return _crane_function()(x, p)[2]

    def penalty(x: ca.SX, p: ca.SX, pen: ca.SX) -> ca.SX:
        l2 = p[iL] * p[iL]
        c = (x[0] * x[0] + x[1] * x[1] - pen[1] * l2) / l2
        return _penalty_weight(pen) * ca.fmax(c, 0.0)

    return SymbolicPlant("crane", 6, 2, len(CRANE_PARAM_ORDER), 2, 1, rhs, track, penalty)


# ------------------------------------------------------------------------ mobile robot
def mobile_robot() -> SymbolicPlant:
    """The unicycle at the realised speeds ``w - clip(h_f(w), min(0, w), max(0, w))``,
    ``w = u + d`` (friction stops a drive but never reverses or adds to its motion);
    tracked output the position; no penalty (one zero residual)."""
    from nmpc_gym.plants.mobile_robot.model import MobileRobotParams

    def rhs(x: ca.SX, ud: ca.SX, p: ca.SX, friction: FrictionFn) -> ca.SX:
        speeds = []
        for j in range(2):
            w = ud[j]
            h = friction(w, j)
            speeds.append(w - ca.fmin(ca.fmax(h, ca.fmin(0.0, w)), ca.fmax(0.0, w)))
        v, om = speeds
        return ca.vertcat(v * ca.cos(x[2]), v * ca.sin(x[2]), om)

    def track(x: ca.SX, p: ca.SX) -> ca.SX:
        return x[0:2]

    def penalty(x: ca.SX, p: ca.SX, pen: ca.SX) -> ca.SX:
        return ca.SX.zeros(1)

    n_params = len(MobileRobotParams().as_array())
    return SymbolicPlant("mobile_robot", 3, 2, n_params, 2, 1, rhs, track, penalty)

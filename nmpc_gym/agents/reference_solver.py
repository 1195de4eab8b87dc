"""Reference solution of the NMPC's optimal control problem with CasADi and IPOPT.

:func:`solve_ipopt` solves exactly the problem that :func:`nmpc_gym.agents.solver.solve_ocp`
solves (see that module's docstring), but as a *multiple-shooting* nonlinear program with
an interior-point method, to check the compiled solver's optima and to put its solve times
next to a general-purpose solver's::

    min_{U, X}  sum_{i=0}^{N-1} L_i(x_i, u_i) + Phi(x_N)
    s.t.        x_{i+1} - (x_i + T f(x_i, u_i + d_i)) = 0,   i = 0 .. N-1,  x_0 given
                lo <= u_i <= hi

with the decision variables ``w = (u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N)``, the same
stage and terminal costs (the constant state part of ``L_0`` included, so that the
objective equals :func:`~nmpc_gym.agents.solver.total_cost`), the same output maps and the
penalties in the same ``max(0, .)^2`` form. ``f`` is the plant's dynamics with the
controller's friction model ``fp`` (eq. 17, or its smooth form of
:mod:`nmpc_gym.models.friction` when ``eps > 0``):

- arm: ``H(q) ddq + h(q, dq) + h_f(dq) = u + d`` (eq. 5-6);
- crane: ``A(L) ddL = b(L, dL) - u_eff``, ``u_eff = u + d + h_f(omega)``, ``omega =
  (dL1 / rho1, (dL2 + dL3) / rho2)`` (eq. 16), with ``A``, ``b`` and the load position
  (eq. 13) converted from the sympy expressions of ``scripts/generate_crane_model.py``
  (the source of the compiled model), not derived a second time;
- mobile robot: unicycle at the realised speeds ``v - sat(h_f(v), |v|)``, ``v = u + d``;
- linear: ``A x + B (u + d)`` with ``p = (A.ravel(), B.ravel())``.

IPOPT uses the exact Hessian of the Lagrangian (CasADi's automatic differentiation). The
NLP is built once per problem *structure* (plant, horizon, sizes, which friction terms are
smooth or Gaussian, IPOPT options) with all problem data as NLP parameters, and cached, so
repeated closed-loop solves pay only IPOPT's solve.
"""

from __future__ import annotations

import importlib.util
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.agents.solver import (
    PLANT_ARM,
    PLANT_CRANE,
    PLANT_LINEAR,
    PLANT_MOBILE_ROBOT,
    simulate,
    total_cost,
)

__all__ = [
    "PROBLEM_KEYS",
    "clear_cache",
    "euler_step_function",
    "solve_ipopt",
]

#: Keys of a problem dict (the arguments of :func:`~nmpc_gym.agents.solver.solve_ocp`
#: without the method and the iteration options), as recorded by ``NMPCPolicy``.
PROBLEM_KEYS = ("plant", "x0", "U0", "D", "p", "fp", "T", "Yd", "Xd", "Ur", "q", "s", "r",
                "qN", "sN", "pen", "lo", "hi")

_PLANT_NAMES = {PLANT_ARM: "arm", PLANT_CRANE: "crane", PLANT_MOBILE_ROBOT: "mobile_robot",
                PLANT_LINEAR: "linear"}
#: Fixed sizes (nx, nu, len(p)) of the nonlinear plants.
_PLANT_SIZES = {PLANT_ARM: (4, 2, 9), PLANT_CRANE: (6, 2, 9), PLANT_MOBILE_ROBOT: (3, 2, 2)}
_FRICTION_COLUMNS = 9
_CRANE_SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "generate_crane_model.py"


# ----------------------------------------------------------------------------- structure
@dataclass(frozen=True)
class _Structure:
    """Everything the symbolic problem depends on; the rest is numeric parameter data."""

    plant: int
    N: int
    nx: int
    nu: int
    ny: int
    n_p: int
    n_f: int
    gaussian: tuple[bool, ...]
    """Per friction joint: Stribeck exponent exactly 2 (then ``(v / v_s)^2`` is used)."""
    smooth: tuple[bool, ...]
    """Per friction joint: smooth switch (``eps > 0``) or the exact step of eq. (17)."""


def _friction_flags(fp: np.ndarray) -> tuple[tuple[bool, ...], tuple[bool, ...]]:
    gaussian = tuple(bool(v == 2.0) for v in fp[:, 7])
    smooth = tuple(bool(v > 0.0) for v in fp[:, 8])
    return gaussian, smooth


# ----------------------------------------------------------------------------- validation
def _array(name: str, value: Any, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(
            f"problem[{name!r}] must be a float array, got {type(value).__name__}"
        ) from None
    if arr.ndim != ndim:
        raise ValueError(f"problem[{name!r}] must be {ndim}-D, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> None:
    if arr.shape != shape:
        raise ValueError(f"problem[{name!r}] must have shape {shape}, got {arr.shape}")


def _validated(problem: Mapping[str, Any]) -> dict[str, Any]:
    """The problem with float64 contiguous arrays, all shapes and plant sizes checked."""
    if not isinstance(problem, Mapping):
        raise TypeError(f"problem must be a dict, got {type(problem).__name__}")
    missing = [k for k in PROBLEM_KEYS if k not in problem]
    if missing:
        raise ValueError(f"problem lacks the keys {missing} (needs {list(PROBLEM_KEYS)})")
    plant = problem["plant"]
    if isinstance(plant, bool) or not isinstance(plant, (int, np.integer)):
        raise TypeError(f"problem['plant'] must be an int plant code, got {plant!r}")
    plant = int(plant)
    if plant not in _PLANT_NAMES:
        raise ValueError(f"problem['plant'] must be one of {sorted(_PLANT_NAMES)}, got {plant}")
    ndims = {"x0": 1, "U0": 2, "D": 2, "p": 1, "fp": 2, "Yd": 2, "Xd": 2, "Ur": 2, "q": 1,
             "s": 1, "r": 1, "qN": 1, "sN": 1, "pen": 1, "lo": 1, "hi": 1}
    out: dict[str, Any] = {"plant": plant}
    for name, nd in ndims.items():
        out[name] = _array(name, problem[name], nd)
    try:
        T = float(problem["T"])
    except (TypeError, ValueError):
        raise TypeError(f"problem['T'] must be a real number, got {problem['T']!r}") from None
    if not (math.isfinite(T) and T > 0.0):
        raise ValueError(f"problem['T'] must be finite and > 0, got {T}")
    out["T"] = T
    N, nu = out["U0"].shape
    nx = out["x0"].shape[0]
    ny = out["q"].shape[0]
    if N < 1 or nu < 1 or nx < 1 or ny < 1:
        raise ValueError(f"empty problem: N={N}, nu={nu}, nx={nx}, ny={ny}")
    for name, shape in (("D", (N, nu)), ("Ur", (N, nu)), ("Yd", (N + 1, ny)),
                        ("Xd", (N + 1, nx)), ("s", (nx,)), ("r", (nu,)), ("qN", (ny,)),
                        ("sN", (nx,)), ("pen", (2,)), ("lo", (nu,)), ("hi", (nu,))):
        _check_shape(name, out[name], shape)
    if out["fp"].ndim != 2 or out["fp"].shape[1] != _FRICTION_COLUMNS:
        raise ValueError(f"problem['fp'] must have shape (n_joints, {_FRICTION_COLUMNS}), "
                         f"got {out['fp'].shape}")
    for name in ndims:
        if name in ("lo", "hi"):
            if np.any(np.isnan(out[name])):
                raise ValueError(f"problem[{name!r}] must not contain NaN")
        elif not np.all(np.isfinite(out[name])):
            raise ValueError(f"problem[{name!r}] must be finite")
    if np.any(out["lo"] > out["hi"]):
        raise ValueError(f"input bounds need lo <= hi, got lo={out['lo']}, hi={out['hi']}")
    name = _PLANT_NAMES[plant]
    if plant == PLANT_LINEAR:
        n_p = nx * nx + nx * nu
        if out["p"].shape != (n_p,):
            raise ValueError(f"linear plant: p must hold A.ravel() and B.ravel(), "
                             f"{n_p} entries, got {out['p'].shape}")
    else:
        sx, su, sp_ = _PLANT_SIZES[plant]
        if (nx, nu) != (sx, su):
            raise ValueError(f"{name}: needs nx={sx}, nu={su}, got nx={nx}, nu={nu}")
        if out["p"].shape != (sp_,):
            raise ValueError(f"{name}: p must have {sp_} entries, got {out['p'].shape}")
        if out["fp"].shape[0] < su:
            raise ValueError(f"{name}: fp needs {su} friction rows, got {out['fp'].shape[0]}")
        if np.any(out["fp"][:su, 6] <= 0.0) or np.any(out["fp"][:su, 7] <= 0.0) \
                or np.any(out["fp"][:su, 8] < 0.0):
            raise ValueError(f"{name}: friction needs v_s > 0, delta > 0 and eps >= 0, got "
                             f"{out['fp'][:su, 6:]}")
    if plant == PLANT_CRANE and ny != 2:
        raise ValueError(f"crane: the tracked output is the load position (ny=2), got ny={ny}")
    if plant != PLANT_CRANE and ny > nx:
        raise ValueError(f"{name}: the output is the first ny states, ny={ny} > nx={nx}")
    if plant == PLANT_ARM and out["pen"][0] > 0.0 and out["pen"][1] < 0.0:
        raise ValueError(f"arm: the speed-penalty limit must be >= 0, got {out['pen'][1]}")
    return out


def _structure(prob: Mapping[str, Any]) -> _Structure:
    N, nu = prob["U0"].shape
    fp = prob["fp"]
    if prob["plant"] == PLANT_LINEAR:
        gaussian, smooth, n_f = (), (), 0
    else:
        gaussian, smooth = _friction_flags(fp[:nu])
        n_f = nu
    return _Structure(prob["plant"], N, prob["x0"].shape[0], nu, prob["q"].shape[0],
                      prob["p"].shape[0], n_f, gaussian, smooth)


# ----------------------------------------------------------------------------- the models
def _sympy_to_casadi(expr: Any, symbols: Mapping[Any, ca.SX], memo: dict) -> ca.SX:
    """A CasADi SX expression of the sympy ``expr`` (``symbols`` maps the free symbols);
    ``memo`` shares the nodes of identical subexpressions."""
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
        out = _sympy_to_casadi(expr.args[0], symbols, memo)
        for a in expr.args[1:]:
            out = out + _sympy_to_casadi(a, symbols, memo)
    elif expr.is_Mul:
        out = _sympy_to_casadi(expr.args[0], symbols, memo)
        for a in expr.args[1:]:
            out = out * _sympy_to_casadi(a, symbols, memo)
    elif expr.is_Pow:
        base = _sympy_to_casadi(expr.base, symbols, memo)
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
            out = base ** _sympy_to_casadi(e, symbols, memo)
    else:
        funcs: dict[Any, Callable[..., ca.SX]] = {
            sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.asin: ca.asin,
            sp.acos: ca.acos, sp.atan: ca.atan, sp.exp: ca.exp, sp.log: ca.log,
            sp.Abs: ca.fabs, sp.atan2: ca.atan2, sp.tanh: ca.tanh,
        }
        fun = funcs.get(expr.func)
        if fun is None:
            raise TypeError(f"no CasADi counterpart for sympy's {expr.func.__name__}")
        out = fun(*(_sympy_to_casadi(a, symbols, memo) for a in expr.args))
    memo[expr] = out
    return out


@lru_cache(maxsize=1)
def _crane_function() -> ca.Function:
    """CasADi Function ``(x (6), p (9)) -> (A (3x3), b (3), pos (2))`` of eq. (16) and
    (13), converted from the sympy source of the compiled crane model (built once)."""
    if not _CRANE_SCRIPT.is_file():
        raise ImportError(f"the crane's sympy source {_CRANE_SCRIPT.name} is not available "
                          f"(it ships with the source tree, in scripts/)")
    spec = importlib.util.spec_from_file_location("_nmpc_gym_crane_equations", _CRANE_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    geo, A, b = module.crane_dynamics_expressions()
    x = ca.SX.sym("x", 6)
    p = ca.SX.sym("p", 9)
    symbols = {s: x[i] for i, s in enumerate((*module.LENGTHS, *module.RATES))}
    symbols.update({s: p[i] for i, s in enumerate(module.PARAMS)})
    memo: dict = {}
    conv = lambda e: _sympy_to_casadi(e, symbols, memo)  # noqa: E731
    A_ca = ca.SX(3, 3)
    for i in range(3):
        for j in range(3):
            A_ca[i, j] = conv(A[i, j])
    b_ca = ca.vertcat(*(conv(b[i]) for i in range(3)))
    pos = ca.vertcat(conv(geo["x"]), conv(geo["z"]))
    return ca.Function("crane_eq16", [x, p], [A_ca, b_ca, pos], ["x", "p"],
                       ["A", "b", "pos"])


def _friction(v: ca.SX, fpj: ca.SX, gaussian: bool, smooth: bool) -> ca.SX:
    """Friction torque of eq. (17) at velocity ``v``; ``fpj`` one row of ``fp`` (9)."""
    r = v / fpj[6]
    if gaussian:
        s = ca.exp(-(r * r))
    else:
        s = ca.exp(-(ca.fabs(r) ** fpj[7]))
    if smooth:  # the odd smooth form of nmpc_gym.models.friction
        t = ca.tanh(v / fpj[8])
        mu = 0.5 * (1.0 + t)
        c = mu * (fpj[3] + fpj[5] * s) + (1.0 - mu) * (fpj[0] + fpj[2] * s)
        return t * c + v * (mu * fpj[4] + (1.0 - mu) * fpj[1])
    hn = -fpj[0] + fpj[1] * v - fpj[2] * s
    hp = fpj[3] + fpj[4] * v + fpj[5] * s
    return ca.if_else(v >= 0.0, hp, hn)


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


def _rhs(st: _Structure, x: ca.SX, ud: ca.SX, p: ca.SX, fp: list[ca.SX]) -> ca.SX:
    """Continuous dynamics with the controller's friction at ``ud = u + d``."""
    if st.plant == PLANT_ARM:
        m1, m2, I1, I2, l1, lc1, lc2, g = p[0], p[1], p[2], p[3], p[4], p[6], p[7], p[8]
        a1 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + I1 + I2
        a2 = m2 * l1 * lc2
        a3 = m2 * lc2 * lc2 + I2
        a4 = g * (m1 * lc1 + m2 * l1)
        a5 = g * m2 * lc2
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        s2, c2 = ca.sin(q2), ca.cos(q2)
        c1, c12 = ca.cos(q1), ca.cos(q1 + q2)
        d = -s2 * a2
        r1 = ud[0] - _friction(dq1, fp[0], st.gaussian[0], st.smooth[0]) - (
            2.0 * d * dq1 * dq2 + d * dq2 * dq2 + c1 * a4 + c12 * a5)
        r2 = ud[1] - _friction(dq2, fp[1], st.gaussian[1], st.smooth[1]) - (
            -d * dq1 * dq1 + c12 * a5)
        h11 = a1 + 2.0 * c2 * a2
        h12 = a3 + c2 * a2
        det = h11 * a3 - h12 * h12
        return ca.vertcat(dq1, dq2, (a3 * r1 - h12 * r2) / det, (-h12 * r1 + h11 * r2) / det)
    if st.plant == PLANT_CRANE:
        A, b, _ = _crane_function()(x, p)
        u1 = ud[0] + _friction(x[3] / p[5], fp[0], st.gaussian[0], st.smooth[0])
        u2 = ud[1] + _friction((x[4] + x[5]) / p[6], fp[1], st.gaussian[1], st.smooth[1])
        dd = _solve3(A, ca.vertcat(b[0], b[1] - u1, b[2] - u2))
        return ca.vertcat(x[3], x[4], x[5], dd)
    if st.plant == PLANT_MOBILE_ROBOT:
        speeds = []
        for j in range(2):
            h = _friction(ud[j], fp[j], st.gaussian[j], st.smooth[j])
            lim = ca.fabs(ud[j])
            speeds.append(ud[j] - ca.fmin(ca.fmax(h, -lim), lim))
        v, w = speeds
        return ca.vertcat(v * ca.cos(x[2]), v * ca.sin(x[2]), w)
    nx, nu = st.nx, st.nu
    rows = []
    for i in range(nx):
        acc = ca.SX(0.0)
        for j in range(nx):
            acc = acc + p[i * nx + j] * x[j]
        for j in range(nu):
            acc = acc + p[nx * nx + i * nu + j] * ud[j]
        rows.append(acc)
    return ca.vertcat(*rows)


def _output(st: _Structure, x: ca.SX, p: ca.SX) -> ca.SX:
    """Tracked output ``g(x)``: the crane's load position, else the first ``ny`` states."""
    if st.plant == PLANT_CRANE:
        return _crane_function()(x, p)[2]
    return x[: st.ny]


def _penalty(st: _Structure, x: ca.SX, p: ca.SX, pen: ca.SX) -> ca.SX:
    """``|r_pen(x)|^2`` of :func:`~nmpc_gym.agents.solver.penalty_residuals`, in the
    ``max(0, .)^2`` form."""
    w = ca.fmax(pen[0], 0.0)
    if st.plant == PLANT_ARM:
        lim = pen[1]
        acc = ca.SX(0.0)
        for j in (2, 3):
            acc = acc + ca.fmax(0.0, x[j] - lim) ** 2 + ca.fmax(0.0, -x[j] - lim) ** 2
        return w * acc
    if st.plant == PLANT_CRANE:
        l2 = p[2] * p[2]
        c = (x[0] * x[0] + x[1] * x[1] - pen[1] * l2) / l2
        return w * ca.fmax(0.0, c) ** 2
    return ca.SX(0.0)


def _split_fp(st: _Structure, fp_flat: ca.SX) -> list[ca.SX]:
    return [fp_flat[j * _FRICTION_COLUMNS:(j + 1) * _FRICTION_COLUMNS] for j in range(st.n_f)]


def _euler(st: _Structure, x: ca.SX, u: ca.SX, d: ca.SX, p: ca.SX, fp_flat: ca.SX,
           T: ca.SX) -> ca.SX:
    return x + T * _rhs(st, x, u + d, p, _split_fp(st, fp_flat))


def euler_step_function(plant: int, nx: int, nu: int, fp: np.ndarray) -> ca.Function:
    """The CasADi prediction model ``x_next = x + T f(x, u + d)`` of one step, as used in
    the NLP of :func:`solve_ipopt`.

    Parameters
    ----------
    plant : int
        One of the ``PLANT_*`` codes of :mod:`nmpc_gym.agents.solver`.
    nx, nu : int
        State and input sizes (fixed for the nonlinear plants).
    fp : numpy.ndarray
        Friction parameters (n_joints, 9); they only fix the structure (which joints have
        the Gaussian Stribeck exponent 2 and a smooth switch). The numeric values are an
        input of the returned Function.

    Returns
    -------
    casadi.Function
        ``F(x, u, d, p, fp_flat, T) -> x_next`` with ``fp_flat = fp.ravel()`` (row-major).
    """
    for name, v in (("plant", plant), ("nx", nx), ("nu", nu)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {v!r}")
    if plant not in _PLANT_NAMES:
        raise ValueError(f"plant must be one of {sorted(_PLANT_NAMES)}, got {plant}")
    fp = np.asarray(fp, dtype=np.float64)
    if fp.ndim != 2 or fp.shape[1] != _FRICTION_COLUMNS:
        raise ValueError(f"fp must have shape (n_joints, {_FRICTION_COLUMNS}), got {fp.shape}")
    if plant == PLANT_LINEAR:
        n_p, gaussian, smooth, n_f = nx * nx + nx * nu, (), (), 0
    else:
        sx, su, n_p = _PLANT_SIZES[plant]
        if (nx, nu) != (sx, su):
            raise ValueError(f"{_PLANT_NAMES[plant]}: needs nx={sx}, nu={su}, got {nx}, {nu}")
        if fp.shape[0] < nu:
            raise ValueError(f"fp needs {nu} rows, got {fp.shape[0]}")
        gaussian, smooth = _friction_flags(fp[:nu])
        n_f = nu
    st = _Structure(int(plant), 1, int(nx), int(nu), 1, n_p, n_f, gaussian, smooth)
    return _euler_function(st, fp.shape[0])


@lru_cache(maxsize=64)
def _euler_function(st: _Structure, fp_rows: int) -> ca.Function:
    x = ca.SX.sym("x", st.nx)
    u = ca.SX.sym("u", st.nu)
    d = ca.SX.sym("d", st.nu)
    p = ca.SX.sym("p", st.n_p)
    fp = ca.SX.sym("fp", fp_rows * _FRICTION_COLUMNS)
    T = ca.SX.sym("T")
    return ca.Function("euler_step", [x, u, d, p, fp, T], [_euler(st, x, u, d, p, fp, T)],
                       ["x", "u", "d", "p", "fp", "T"], ["x_next"])


# ----------------------------------------------------------------------------- the NLP
@dataclass
class _CompiledNLP:
    solver: ca.Function
    n_w: int
    u_index: np.ndarray  # (N, nu) positions of the controls in w
    x_index: np.ndarray  # (N, nx) positions of x_1 .. x_N in w
    build_time: float


def _pack_parameters(st: _Structure, prob: Mapping[str, Any]) -> np.ndarray:
    fp = prob["fp"][: st.n_f].ravel() if st.n_f else np.zeros(0)
    return np.concatenate([
        prob["x0"], prob["D"].ravel(), prob["p"], fp, [prob["T"]], prob["Yd"].ravel(),
        prob["Xd"].ravel(), prob["Ur"].ravel(), prob["q"], prob["s"], prob["r"],
        prob["qN"], prob["sN"], prob["pen"],
    ])


def _build_nlp(st: _Structure, tol: float, max_iter: int, print_level: int) -> _CompiledNLP:
    t0 = time.perf_counter()
    N, nx, nu, ny = st.N, st.nx, st.nu, st.ny
    x0 = ca.SX.sym("x0", nx)
    D = ca.SX.sym("D", N * nu)
    p = ca.SX.sym("p", st.n_p)
    fp = ca.SX.sym("fp", st.n_f * _FRICTION_COLUMNS)
    T = ca.SX.sym("T")
    Yd = ca.SX.sym("Yd", (N + 1) * ny)
    Xd = ca.SX.sym("Xd", (N + 1) * nx)
    Ur = ca.SX.sym("Ur", N * nu)
    q, s, r = ca.SX.sym("q", ny), ca.SX.sym("s", nx), ca.SX.sym("r", nu)
    qN, sN = ca.SX.sym("qN", ny), ca.SX.sym("sN", nx)
    pen = ca.SX.sym("pen", 2)
    params = ca.vertcat(x0, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen)

    step = _euler_function(replace(st, N=1, ny=1), st.n_f)
    us = [ca.SX.sym(f"u{i}", nu) for i in range(N)]
    xs = [x0] + [ca.SX.sym(f"x{i + 1}", nx) for i in range(N)]
    w_parts, u_index, x_index = [], np.empty((N, nu), dtype=np.int64), \
        np.empty((N, nx), dtype=np.int64)
    pos = 0
    for i in range(N):
        w_parts += [us[i], xs[i + 1]]
        u_index[i] = np.arange(pos, pos + nu)
        x_index[i] = np.arange(pos + nu, pos + nu + nx)
        pos += nu + nx

    def state_cost(x: ca.SX, i: int, wq: ca.SX, ws: ca.SX) -> ca.SX:
        ey = _output(st, x, p) - Yd[i * ny:(i + 1) * ny]
        ex = x - Xd[i * nx:(i + 1) * nx]
        return 0.5 * (ca.dot(wq, ey * ey) + ca.dot(ws, ex * ex) + _penalty(st, x, p, pen))

    J = ca.SX(0.0)
    defects = []
    for i in range(N):
        di = D[i * nu:(i + 1) * nu]
        eu = us[i] - Ur[i * nu:(i + 1) * nu]
        J = J + state_cost(xs[i], i, q, s) + 0.5 * ca.dot(r, eu * eu)
        defects.append(xs[i + 1] - step(xs[i], us[i], di, p, fp, T))
    J = J + state_cost(xs[N], N, qN, sN)
    nlp = {"x": ca.vertcat(*w_parts), "p": params, "f": J, "g": ca.vertcat(*defects)}
    options = {
        "print_time": False,
        "record_time": True,
        "ipopt.print_level": print_level,
        "ipopt.sb": "yes",
        "ipopt.tol": tol,
        "ipopt.max_iter": max_iter,
        "ipopt.hessian_approximation": "exact",
    }
    solver = ca.nlpsol(f"ocp_{_PLANT_NAMES[st.plant]}_N{N}", "ipopt", nlp, options)
    return _CompiledNLP(solver, pos, u_index, x_index, time.perf_counter() - t0)


_NLP_CACHE: dict[tuple, _CompiledNLP] = {}


def clear_cache() -> None:
    """Forget all built NLPs (the next :func:`solve_ipopt` per structure rebuilds)."""
    _NLP_CACHE.clear()


def _compiled(st: _Structure, tol: float, max_iter: int, print_level: int) -> _CompiledNLP:
    key = (st, tol, max_iter, print_level)
    nlp = _NLP_CACHE.get(key)
    if nlp is None:
        nlp = _NLP_CACHE[key] = _build_nlp(st, tol, max_iter, print_level)
    return nlp


def solve_ipopt(problem: Mapping[str, Any], warm_start: bool = True, tol: float = 1e-10,
                max_iter: int = 500, print_level: int = 0) -> dict[str, Any]:
    """Solve one recorded OCP with IPOPT (multiple shooting, exact Hessian).

    Parameters
    ----------
    problem : dict
        The solver's arguments, keys :data:`PROBLEM_KEYS` (as in ``NMPCPolicy.recorded``).
    warm_start : bool
        Start from ``problem["U0"]`` (projected on the box) and the states it simulates;
        otherwise from ``problem["Ur"]`` (projected) and its states.
    tol : float
        IPOPT's ``tol`` (scaled NLP error), > 0.
    max_iter : int
        IPOPT's iteration cap, >= 1.
    print_level : int
        IPOPT's ``print_level``, 0 (silent) to 12.

    Returns
    -------
    dict
        ``U`` (N, nu) and ``X`` (N + 1, nx, ``X[0] = x0``) of IPOPT's solution; ``cost``,
        :func:`~nmpc_gym.agents.solver.total_cost` of ``U`` (the same footing as the
        compiled solver's costs); ``nlp_cost``, IPOPT's objective; ``defect``, the largest
        violation of the shooting constraints; ``iterations``; ``status`` (IPOPT's return
        status) and ``success``; ``solve_time``, IPOPT's own wall time
        (``t_wall_total``) [s]; ``wall_time``, the wall time of the whole call around the
        solver [s]; ``build_time``, the time the cached NLP took to build [s] (not part of
        the two timings).

    Raises
    ------
    TypeError, ValueError
        On a malformed problem or options.
    """
    if not isinstance(warm_start, (bool, np.bool_)):
        raise TypeError(f"warm_start must be a bool, got {warm_start!r}")
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise TypeError(f"tol must be a real number, got {tol!r}") from None
    if not (math.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol must be finite and > 0, got {tol}")
    for name, v, lo_, hi_ in (("max_iter", max_iter, 1, None), ("print_level", print_level,
                                                                 0, 12)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {v!r}")
        if v < lo_ or (hi_ is not None and v > hi_):
            raise ValueError(f"{name} must be in [{lo_}, {hi_ or 'inf'}], got {v}")
    prob = _validated(problem)
    st = _structure(prob)
    nlp = _compiled(st, tol, int(max_iter), int(print_level))
    plant, x0, D, p, fp, T = (prob["plant"], prob["x0"], prob["D"], prob["p"], prob["fp"],
                              prob["T"])
    lo, hi = prob["lo"], prob["hi"]
    U_init = np.clip(prob["U0"] if warm_start else prob["Ur"], lo, hi)
    X_init = simulate(plant, x0, U_init, D, p, fp, T)
    if not np.all(np.isfinite(X_init)):
        X_init = np.tile(x0, (st.N + 1, 1))
    w0 = np.empty(nlp.n_w)
    w0[nlp.u_index] = U_init
    w0[nlp.x_index] = X_init[1:]
    lbw = np.full(nlp.n_w, -np.inf)
    ubw = np.full(nlp.n_w, np.inf)
    lbw[nlp.u_index] = np.broadcast_to(lo, (st.N, st.nu))
    ubw[nlp.u_index] = np.broadcast_to(hi, (st.N, st.nu))
    params = _pack_parameters(st, prob)

    t0 = time.perf_counter()
    sol = nlp.solver(x0=w0, p=params, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
    wall = time.perf_counter() - t0
    stats = nlp.solver.stats()
    w = np.asarray(sol["x"], dtype=np.float64).ravel()
    U = np.clip(w[nlp.u_index], lo, hi)
    X = np.vstack([x0[None, :], w[nlp.x_index]])
    g = np.asarray(sol["g"], dtype=np.float64).ravel()
    cost = total_cost(plant, x0, np.ascontiguousarray(U), D, p, fp, T, prob["Yd"],
                      prob["Xd"], prob["Ur"], prob["q"], prob["s"], prob["r"], prob["qN"],
                      prob["sN"], prob["pen"])
    return {
        "U": U,
        "X": X,
        "cost": float(cost),
        "nlp_cost": float(sol["f"]),
        "defect": float(np.max(np.abs(g))) if g.size else 0.0,
        "iterations": int(stats["iter_count"]),
        "status": str(stats["return_status"]),
        "success": bool(stats["success"]),
        "solve_time": float(stats.get("t_wall_total", wall)),
        "wall_time": wall,
        "build_time": nlp.build_time,
    }

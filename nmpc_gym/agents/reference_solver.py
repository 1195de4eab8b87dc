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
objective equals :func:`~nmpc_gym.agents.solver.total_cost`), the same tracked outputs and
the penalty residuals in the same ``max(0, .)`` form.

The solver is generic over the plant description: ``f``, the tracked output ``g`` and the
penalty residuals come from the CasADi form the plant's
:class:`~nmpc_gym.plants.spec.PlantSpec` names in ``symbolic`` (``"module:function"``, a
builder of a :class:`~nmpc_gym.plants.casadi_forms.SymbolicPlant`; the paper's plants are in
:mod:`nmpc_gym.plants.casadi_forms`), written independently of the compiled kernels. The
friction in ``f`` is the controller's model ``(fk, fp)`` of the problem, which must be the
linear model of eq. (17) (``fk = linear_joint_friction``; its smooth form of
:mod:`nmpc_gym.models.friction` when ``eps > 0``, the exact switch when ``eps = 0``); the
Takagi-Sugeno (neuro-fuzzy) model is not supported.

IPOPT uses the exact Hessian of the Lagrangian (CasADi's automatic differentiation). The
NLP is built once per problem *structure* (plant, horizon, sizes, which friction terms are
smooth or Gaussian, IPOPT options) with all problem data as NLP parameters, and cached, so
repeated closed-loop solves pay only IPOPT's solve.
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from nmpc_gym.agents.records import problem_records
from nmpc_gym.agents.solver import ocp_plant, simulate, total_cost
from nmpc_gym.models.friction import linear_joint_friction, ts_joint_friction
from nmpc_gym.plants.casadi_forms import SymbolicPlant
from nmpc_gym.plants.spec import PlantSpec, get_plant

__all__ = [
    "PROBLEM_KEYS",
    "clear_cache",
    "euler_step_function",
    "solve_ipopt",
    "symbolic_plant",
]

#: Keys of a problem dict (the arguments of :func:`~nmpc_gym.agents.solver.solve_ocp`
#: without the method and the iteration options, the plant by name), as recorded by
#: ``NMPCPolicy.problem_data``.
PROBLEM_KEYS = ("plant", "x0", "U0", "D", "p", "fk", "fp", "T", "Yd", "Xd", "Ur", "q", "s",
                "r", "qN", "sN", "pen", "lo", "hi")

#: Columns of a linear friction row (``LinearFrictionParams.as_array()``).
_FRICTION_COLUMNS = 9


# ----------------------------------------------------------------------------- the plant
@lru_cache(maxsize=32)
def _build_symbolic(path: str) -> SymbolicPlant:
    module, sep, name = path.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"PlantSpec.symbolic must be 'module:function', got {path!r}")
    builder = getattr(importlib.import_module(module), name, None)
    if not callable(builder):
        raise ValueError(f"PlantSpec.symbolic {path!r}: {module} has no function {name!r}")
    sym = builder()
    if not isinstance(sym, SymbolicPlant):
        raise TypeError(f"PlantSpec.symbolic {path!r} must build a SymbolicPlant, got "
                        f"{type(sym).__name__}")
    return sym


def symbolic_plant(plant: str | PlantSpec) -> SymbolicPlant:
    """The CasADi form of ``plant`` (a registered name or a spec), built by the function
    its spec names in ``symbolic`` (once per process) and checked against the spec's sizes.

    Raises
    ------
    ValueError
        If the spec has no CasADi form (``symbolic=None``), names none that can be found,
        or its sizes differ from the spec's.
    """
    spec = get_plant(plant)
    if spec.symbolic is None:
        raise ValueError(f"plant {spec.name!r} has no CasADi form (its PlantSpec.symbolic "
                         f"is None), which the reference solver needs")
    if not isinstance(spec.symbolic, str):
        raise TypeError(f"PlantSpec({spec.name!r}).symbolic must be a 'module:function' "
                        f"string, got {spec.symbolic!r}")
    sym = _build_symbolic(spec.symbolic)
    for what, have, want in (("nx", sym.nx, spec.nx), ("nu", sym.nu, spec.nu),
                             ("n_tracked", sym.n_tracked, spec.n_tracked)):
        if have != want:
            raise ValueError(f"{spec.name}: the CasADi form {spec.symbolic} has {what}={have}, "
                             f"the spec {want}")
    return sym


# ----------------------------------------------------------------------------- structure
@dataclass(frozen=True)
class _Structure:
    """Everything the symbolic problem depends on; the rest is numeric parameter data."""

    plant: str
    symbolic: str
    N: int
    nx: int
    nu: int
    ny: int
    n_p: int
    n_f: int
    """Friction rows the dynamics read (the first ``n_f`` rows of ``fp``)."""
    gaussian: tuple[bool, ...]
    """Per friction joint: Stribeck exponent exactly 2 (then ``(v / v_s)^2`` is used)."""
    smooth: tuple[bool, ...]
    """Per friction joint: smooth switch (``eps > 0``) or the exact step of eq. (17)."""


def _friction_flags(fp: np.ndarray) -> tuple[tuple[bool, ...], tuple[bool, ...]]:
    gaussian = tuple(bool(v == 2.0) for v in fp[:, 7])
    smooth = tuple(bool(v > 0.0) for v in fp[:, 8])
    return gaussian, smooth


def _is_kernel(fk: Any, kernel: Any) -> bool:
    """``fk`` is the compiled ``kernel`` (also as a copy unpickled in another process)."""
    return fk is kernel or getattr(fk, "py_func", None) is kernel.py_func


def _check_friction(owner: str, fk: Any, fp: np.ndarray, n_f: int) -> None:
    """The friction model must be the linear one with ``n_f`` valid rows."""
    if _is_kernel(fk, ts_joint_friction):
        raise ValueError(f"{owner}: Takagi-Sugeno (neuro-fuzzy) friction is not supported "
                         f"by the reference solver (only fk=linear_joint_friction)")
    if not _is_kernel(fk, linear_joint_friction):
        raise ValueError(f"{owner}: the reference solver supports only the linear friction "
                         f"model, fk=linear_joint_friction, got {fk!r}")
    if fp.ndim != 2 or fp.shape[1] < _FRICTION_COLUMNS:
        raise ValueError(f"{owner}: fp must have shape (n_joints, {_FRICTION_COLUMNS}), "
                         f"got {fp.shape}")
    if fp.shape[0] < n_f:
        raise ValueError(f"{owner}: fp needs {n_f} friction rows, got {fp.shape[0]}")
    rows = fp[:n_f]
    if np.any(rows[:, 6] <= 0.0) or np.any(rows[:, 7] <= 0.0) or np.any(rows[:, 8] < 0.0):
        raise ValueError(f"{owner}: linear friction needs v_s > 0, delta > 0 and eps >= 0, "
                         f"got {rows[:, 6:_FRICTION_COLUMNS]}")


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
    """The problem with float64 contiguous arrays, all shapes and plant sizes checked;
    ``"spec"`` and ``"sym"`` added (the plant's spec and its CasADi form)."""
    if not isinstance(problem, Mapping):
        raise TypeError(f"problem must be a dict, got {type(problem).__name__}")
    missing = [k for k in PROBLEM_KEYS if k not in problem]
    if missing:
        raise ValueError(f"problem lacks the keys {missing} (needs {list(PROBLEM_KEYS)})")
    plant = problem["plant"]
    if not isinstance(plant, (str, PlantSpec)):
        raise TypeError(f"problem['plant'] must be a plant name (str) or a PlantSpec, "
                        f"got {plant!r}")
    spec = get_plant(plant)
    sym = symbolic_plant(spec)
    name = spec.name
    ndims = {"x0": 1, "U0": 2, "D": 2, "p": 1, "fp": 2, "Yd": 2, "Xd": 2, "Ur": 2, "q": 1,
             "s": 1, "r": 1, "qN": 1, "sN": 1, "pen": 1, "lo": 1, "hi": 1}
    out: dict[str, Any] = {"plant": name, "spec": spec, "sym": sym, "fk": problem["fk"]}
    for key, nd in ndims.items():
        out[key] = _array(key, problem[key], nd)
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
    if (nx, nu) != (sym.nx, sym.nu):
        raise ValueError(f"{name}: needs nx={sym.nx}, nu={sym.nu}, got nx={nx}, nu={nu}")
    if ny != sym.n_tracked:
        raise ValueError(f"{name}: the tracked output has {sym.n_tracked} entries "
                         f"(q, qN, Yd), got ny={ny}")
    for key, shape in (("D", (N, nu)), ("Ur", (N, nu)), ("Yd", (N + 1, ny)),
                       ("Xd", (N + 1, nx)), ("s", (nx,)), ("r", (nu,)), ("qN", (ny,)),
                       ("sN", (nx,)), ("pen", (2,)), ("lo", (nu,)), ("hi", (nu,)),
                       ("p", (sym.n_params,))):
        _check_shape(key, out[key], shape)
    for key in ndims:
        if key in ("lo", "hi"):
            if np.any(np.isnan(out[key])):
                raise ValueError(f"problem[{key!r}] must not contain NaN")
        elif not np.all(np.isfinite(out[key])):
            raise ValueError(f"problem[{key!r}] must be finite")
    if np.any(out["lo"] > out["hi"]):
        raise ValueError(f"input bounds need lo <= hi, got lo={out['lo']}, hi={out['hi']}")
    _check_friction(name, out["fk"], out["fp"], sym.n_friction)
    return out


def _structure(prob: Mapping[str, Any]) -> _Structure:
    N, nu = prob["U0"].shape
    sym = prob["sym"]
    gaussian, smooth = _friction_flags(prob["fp"][: sym.n_friction])
    return _Structure(prob["plant"], prob["spec"].symbolic, N, prob["x0"].shape[0], nu,
                      prob["q"].shape[0], prob["p"].shape[0], sym.n_friction, gaussian,
                      smooth)


# ----------------------------------------------------------------------------- the model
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


def _euler(st: _Structure, x: ca.SX, u: ca.SX, d: ca.SX, p: ca.SX, fp_flat: ca.SX,
           fp_cols: int, T: ca.SX) -> ca.SX:
    """``x + T f(x, u + d)`` with the plant's CasADi dynamics and the friction rows
    ``fp_flat`` (row-major, ``fp_cols`` columns)."""
    sym = _build_symbolic(st.symbolic)

    def friction(v: ca.SX, j: int) -> ca.SX:
        if not 0 <= j < st.n_f:
            raise ValueError(f"{st.plant}: the dynamics read friction row {j}, the CasADi "
                             f"form declares n_friction={st.n_f}")
        row = fp_flat[j * fp_cols:j * fp_cols + _FRICTION_COLUMNS]
        return _friction(v, row, st.gaussian[j], st.smooth[j])

    f = sym.rhs(x, u + d, p, friction)
    if f.shape != (st.nx, 1):
        raise ValueError(f"{st.plant}: the CasADi rhs must return {st.nx} entries, got "
                         f"shape {f.shape}")
    return x + T * f


def euler_step_function(plant: str | PlantSpec, fp: np.ndarray) -> ca.Function:
    """The CasADi prediction model ``x_next = x + T f(x, u + d)`` of one step, as used in
    the NLP of :func:`solve_ipopt`.

    Parameters
    ----------
    plant : str or PlantSpec
        A registered plant name (or its spec) whose spec has a CasADi form (``symbolic``).
    fp : numpy.ndarray
        Linear friction parameters (n_joints, 9) (``LinearFrictionParams.as_array()``);
        they only fix the structure (which joints have the Gaussian Stribeck exponent 2 and
        a smooth switch). The numeric values are an input of the returned Function.

    Returns
    -------
    casadi.Function
        ``F(x, u, d, p, fp_flat, T) -> x_next`` with ``fp_flat = fp.ravel()`` (row-major).
    """
    if not isinstance(plant, (str, PlantSpec)):
        raise TypeError(f"plant must be a plant name (str) or a PlantSpec, got {plant!r}")
    spec = get_plant(plant)
    sym = symbolic_plant(spec)
    fp = np.asarray(fp, dtype=np.float64)
    _check_friction(spec.name, linear_joint_friction, fp, sym.n_friction)
    gaussian, smooth = _friction_flags(fp[: sym.n_friction])
    st = _Structure(spec.name, spec.symbolic, 1, sym.nx, sym.nu, sym.n_tracked,
                    sym.n_params, sym.n_friction, gaussian, smooth)
    return _euler_function(st, fp.shape[0], fp.shape[1])


@lru_cache(maxsize=64)
def _euler_function(st: _Structure, fp_rows: int, fp_cols: int) -> ca.Function:
    x = ca.SX.sym("x", st.nx)
    u = ca.SX.sym("u", st.nu)
    d = ca.SX.sym("d", st.nu)
    p = ca.SX.sym("p", st.n_p)
    fp = ca.SX.sym("fp", fp_rows * fp_cols)
    T = ca.SX.sym("T")
    return ca.Function("euler_step", [x, u, d, p, fp, T],
                       [_euler(st, x, u, d, p, fp, fp_cols, T)],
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
    fp = prob["fp"][: st.n_f, :_FRICTION_COLUMNS].ravel()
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

    sym = _build_symbolic(st.symbolic)
    step = _euler_function(replace(st, N=1), st.n_f, _FRICTION_COLUMNS)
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
        ey = sym.track(x, p) - Yd[i * ny:(i + 1) * ny]
        ex = x - Xd[i * nx:(i + 1) * nx]
        rp = sym.penalty(x, p, pen)
        return 0.5 * (ca.dot(wq, ey * ey) + ca.dot(ws, ex * ex) + ca.sumsqr(rp))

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
    solver = ca.nlpsol(f"ocp_{st.plant}_N{N}", "ipopt", nlp, options)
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
        The solver's arguments, keys :data:`PROBLEM_KEYS` (as in ``NMPCPolicy.recorded``):
        ``"plant"`` a registered plant name (or a :class:`~nmpc_gym.plants.spec.PlantSpec`)
        whose spec has a CasADi form, ``"fk"`` must be ``linear_joint_friction``.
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
        On a malformed problem or options, a plant without a CasADi form
        (``PlantSpec.symbolic`` None) or a friction model other than the linear one.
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
    plant = ocp_plant(prob["spec"])
    x0, D = prob["x0"], prob["D"]
    model, ref, weights, _ = problem_records(prob)
    lo, hi = prob["lo"], prob["hi"]
    U_init = np.clip(prob["U0"] if warm_start else prob["Ur"], lo, hi)
    X_init = simulate(plant, x0, U_init, D, model)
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
    cost = total_cost(plant, x0, np.ascontiguousarray(U), D, model, ref, weights)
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

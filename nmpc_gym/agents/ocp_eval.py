"""Compiled evaluation of the NMPC's optimal control problem (see
:mod:`nmpc_gym.agents.solver` for the problem): the prediction model of eq. (4) from the
plant's kernels, the cost, its gradient by the adjoint recursion of eq. (3), and the
Gauss-Newton system of the condensed problem from forward sensitivities.

The inner loops run without heap allocation: the functions write into work arrays the
solver allocates once per solve (``cw`` plant scratch, ``f``/``Fx``/``Fu`` dynamics and
Jacobians, ...), passed explicitly: bundling them in a tuple would make every call copy
and reference-count all of them.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "OCPPlant",
    "make_ocp_plant",
    "cost_and_gradient",
    "euler_step",
    "euler_step_jacobians",
    "gauss_newton_stages",
    "gauss_newton_system",
    "ocp_plant",
    "output_map",
    "penalty_residuals",
    "simulate",
    "total_cost",
]

#: LLVM fast-math flags for the dense accumulations: reassociation and contraction (FMA)
#: only; NaN and inf keep their IEEE meaning, so failed evaluations are still detected.
_FAST = {"reassoc", "contract", "nsz", "arcp"}


# ------------------------------------------------------------------------- plant pieces
class OCPPlant(NamedTuple):
    """What the solver takes of a plant: its compiled kernels (see
    :mod:`nmpc_gym.plants.spec`), scratch sizes and its dimensions. Made from a spec by
    :func:`ocp_plant` (or :func:`make_ocp_plant`); the solver is compiled once per plant
    (and friction model type).

    ``x_slots``, ``u_slots``, ``y_slots`` are tuples of ``n_x``, ``n_u`` and ``n_y``
    (tracked outputs) zeros: the length of a tuple is part of its numba type, so the
    compiled code sees the dimensions as constants and unrolls and vectorises its small
    loops over states, inputs and outputs (``benchmarks/solver.py`` and ``gn_system.py``
    measure the effect). The public functions check the arrays against them."""

    rhs: Any
    rhs_jac: Any
    track: Any
    penalty: Any
    work_size: int
    n_penalty: int
    x_slots: tuple
    u_slots: tuple
    y_slots: tuple


def make_ocp_plant(rhs, rhs_jac, track, penalty, work_size: int, n_penalty: int, nx: int,
                   nu: int, ny: int) -> OCPPlant:
    """An :class:`OCPPlant` of kernels with these signatures and dimensions."""
    for name, v in (("work_size", work_size), ("n_penalty", n_penalty), ("nx", nx),
                    ("nu", nu), ("ny", ny)):
        least = 0 if name == "work_size" else 1
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < least:
            raise ValueError(f"{name} must be a positive integer (work_size may be 0), "
                             f"got {v!r}")
    return OCPPlant(rhs, rhs_jac, track, penalty, int(work_size), int(n_penalty),
                    (0,) * int(nx), (0,) * int(nu), (0,) * int(ny))


def ocp_plant(spec) -> OCPPlant:
    """The :class:`OCPPlant` of a :class:`~nmpc_gym.plants.spec.PlantSpec` (or its name)."""
    from nmpc_gym.plants.spec import get_plant

    spec = get_plant(spec)
    k = spec.kernels
    return make_ocp_plant(k.rhs, k.rhs_jac, k.track, k.penalty, spec.work_size,
                          max(spec.n_penalty, 1), spec.nx, spec.nu, spec.n_tracked)


@njit(cache=True)
def _check_dims(plant, nx, nu, ny):
    """``ValueError`` unless the sizes of the arrays passed (-1: none passed) are the
    plant's (the compiled loops run over the plant's sizes, without bounds checks)."""
    if nx >= 0 and nx != len(plant.x_slots):
        raise ValueError("the state array's length is not the plant's number of states")
    if nu >= 0 and nu != len(plant.u_slots):
        raise ValueError("the input arrays' length (the columns of U) is not the plant's "
                         "number of inputs")
    if ny >= 0 and ny != len(plant.y_slots):
        raise ValueError("the output weights' length (ny) is not the plant's number of "
                         "tracked outputs")


@njit(cache=True, inline="always")
def _copy1(src, dst):
    """``dst[:] = src`` for 1-D arrays of equal length, as a loop: numba's broadcasting
    assignment checks shapes with an error message whose formatting code takes seconds to
    compile at every such site."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True, inline="always")
def _copy2(src, dst):
    """``dst[:, :] = src`` for 2-D arrays of equal shape (see :func:`_copy1`)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True, inline="always")
def _euler_into(plant, x, u, d, p, fk, fp, T, cw, ud, f, out):
    """``out = x + T f(x, u + d)`` (eq. 4)."""
    for k in range(len(plant.u_slots)):
        ud[k] = u[k] + d[k]
    plant.rhs(x, ud, p, fk, fp, cw, f)
    for i in range(len(plant.x_slots)):
        out[i] = x[i] + T * f[i]


@njit(cache=True, inline="always")
def _euler_jac_into(plant, x, u, d, p, fk, fp, T, cw, ud, f, Fx, Fu, out, A, B):
    """Euler step into ``out`` and its Jacobians ``A = I + T Fx``, ``B = T Fu``."""
    for k in range(len(plant.u_slots)):
        ud[k] = u[k] + d[k]
    plant.rhs_jac(x, ud, p, fk, fp, cw, f, Fx, Fu)
    nx = len(plant.x_slots)
    for i in range(nx):
        out[i] = x[i] + T * f[i]
        for j in range(nx):
            A[i, j] = T * Fx[i, j]
        A[i, i] += 1.0
        for j in range(len(plant.u_slots)):
            B[i, j] = T * Fu[i, j]


# The stage loops below call the plant's kernels directly and leave everything else to
# helpers that make no call, compiled as functions of their own (LLVM may inline them).
# Numba counts references to arrays: a helper inlined by numba binds its array arguments
# to new variables, an atomic increment each and a decrement at its end, and a view is
# one more pair; numba's pruning of these pairs fails across the loops and calls of a
# stage, and the atomic updates then cost more than the stage's arithmetic. A compiled
# function without calls has its pairs pruned, and passing arrays to it costs none.
# (``_euler_into`` / ``_euler_jac_into`` above are the same step for 1-D arrays, for the
# public functions and the condensed system, where views cost nothing that matters.)
@njit(cache=True)
def _ud_into(plant, U, D, i, ud):
    """``ud = u_i + d_i``: the input the plant's kernels see at stage ``i``."""
    for k in range(len(plant.u_slots)):
        ud[k] = U[i, k] + D[i, k]


@njit(cache=True)
def _euler_store(plant, X, i, T, x, f):
    """After ``f = f(x_i, ..)``: ``x <- x_i + T f`` (eq. 4), also written into ``X[i + 1]``."""
    for j in range(len(plant.x_slots)):
        v = x[j] + T * f[j]
        x[j] = v
        X[i + 1, j] = v


@njit(cache=True)
def _euler_jac_store(plant, X, i, T, x, f, Fx, Fu, As, Bs):
    """:func:`_euler_store` and the stage's Jacobians ``As[i] = I + T Fx``,
    ``Bs[i] = T Fu``."""
    nx = len(plant.x_slots)
    for r_ in range(nx):
        v = x[r_] + T * f[r_]
        x[r_] = v
        X[i + 1, r_] = v
        for j in range(nx):
            As[i, r_, j] = T * Fx[r_, j]
        As[i, r_, r_] += 1.0
        for j in range(len(plant.u_slots)):
            Bs[i, r_, j] = T * Fu[r_, j]


@njit(cache=True)
def _row_into(X, i, x):
    """``x[:] = X[i]`` (a copy, not a view)."""
    for j in range(x.shape[0]):
        x[j] = X[i, j]


@njit(cache=True)
def euler_step(plant, x, u, d, p, fk, fp, T):
    """Prediction model of eq. (4): ``x + T f_c(x, w(x, u + d))``."""
    _check_dims(plant, x.shape[0], u.shape[0], -1)
    out = np.empty(x.shape[0])
    _euler_into(plant, x, u, d, p, fk, fp, T, np.empty(plant.work_size), np.empty(u.shape[0]),
                np.empty(x.shape[0]), out)
    return out


@njit(cache=True)
def euler_step_jacobians(plant, x, u, d, p, fk, fp, T):
    """``(x_next, A, B)`` with ``A = d x_next / dx``, ``B = d x_next / du`` (exact)."""
    _check_dims(plant, x.shape[0], u.shape[0], -1)
    nx, nu = len(plant.x_slots), len(plant.u_slots)
    out = np.empty(nx)
    A = np.empty((nx, nx))
    B = np.empty((nx, nu))
    _euler_jac_into(plant, x, u, d, p, fk, fp, T, np.empty(plant.work_size), np.empty(nu),
                    np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)), out, A, B)
    return out, A, B


@njit(cache=True)
def output_map(plant, x, p, ny):
    """Tracked output ``g(x)`` and its Jacobian ``C = dg/dx``: arm ``q``, crane the load
    position (eq. 13), robot ``(x, y)``, linear the first ``ny`` states."""
    _check_dims(plant, x.shape[0], -1, ny)
    y = np.empty(ny)
    C = np.empty((ny, x.shape[0]))
    plant.track(x, p, np.empty(plant.work_size), y, C)
    return y, C


@njit(cache=True)
def penalty_residuals(plant, x, p, pen):
    """Residuals ``r`` of the state-constraint penalties (cost ``|r|^2 / 2``) and ``dr/dx``.

    ``pen = (weight, limit)``: arm: joint speeds beyond ``limit`` [rad/s]; crane: the
    pushing-rope margin ``L1^2 + L2^2 - limit * l^2`` (``limit`` < 1) beyond zero, in
    units of ``l^2``; robot and linear plants: none. Zero weight switches them off."""
    _check_dims(plant, x.shape[0], -1, -1)
    r = np.empty(plant.n_penalty)
    J = np.empty((plant.n_penalty, x.shape[0]))
    plant.penalty(x, p, pen, np.empty(plant.work_size), r, J)
    return r, J


# ------------------------------------------------------------------------- cost, gradient
@njit(cache=True)
def _state_cost_terms(plant, x, i, Yd, Xd, q, s, y, rp):
    """State part of the stage cost at stage ``i`` from the tracked outputs ``y`` and the
    penalty residuals ``rp`` at ``x`` (the kernels already called)."""
    c = 0.0
    for k in range(len(plant.y_slots)):
        e = y[k] - Yd[i, k]
        c += q[k] * e * e
    for k in range(len(plant.x_slots)):
        e = x[k] - Xd[i, k]
        c += s[k] * e * e
    for k in range(rp.shape[0]):
        c += rp[k] * rp[k]
    return 0.5 * c


@njit(cache=True, inline="always")
def _state_cost(plant, x, i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp):
    """State part of the stage cost at stage ``i``."""
    plant.track(x, p, cw, y, C)
    plant.penalty(x, p, pen, cw, rp, Jp)
    return _state_cost_terms(plant, x, i, Yd, Xd, q, s, y, rp)


@njit(cache=True)
def _state_grad_terms(plant, x, i, Yd, Xd, q, s, y, C, rp, Jp, g):
    """``g += d(state part of the stage cost)/dx`` at stage ``i`` from the outputs, their
    Jacobian and the penalties at ``x`` (the kernels already called)."""
    nx = len(plant.x_slots)
    for k in range(len(plant.y_slots)):
        e = q[k] * (y[k] - Yd[i, k])
        for j in range(nx):
            g[j] += C[k, j] * e
    for k in range(nx):
        g[k] += s[k] * (x[k] - Xd[i, k])
    for k in range(rp.shape[0]):
        if rp[k] != 0.0:
            for j in range(nx):
                g[j] += Jp[k, j] * rp[k]


@njit(cache=True)
def _total_cost(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                cw, ud, f, X, y, C, rp, Jp, x):
    """The cost along the rollout (``x``: the current state's work array); the terms are
    added in stage order: state cost, input cost, then the next stage."""
    N, nu = U.shape[0], len(plant.u_slots)
    _copy1(x0, X[0])
    _copy1(x0, x)
    c = 0.0
    for i in range(N):
        plant.track(x, p, cw, y, C)
        plant.penalty(x, p, pen, cw, rp, Jp)
        c += _state_cost_terms(plant, x, i, Yd, Xd, q, s, y, rp)
        for k in range(nu):
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
        _ud_into(plant, U, D, i, ud)
        plant.rhs(x, ud, p, fk, fp, cw, f)
        _euler_store(plant, X, i, T, x, f)
    plant.track(x, p, cw, y, C)
    plant.penalty(x, p, pen, cw, rp, Jp)
    return c + _state_cost_terms(plant, x, N, Yd, Xd, qN, sN, y, rp)


@njit(cache=True)
def simulate(plant, x0, U, D, p, fk, fp, T):
    """States ``X`` (N+1, nx) of the prediction model under ``U`` (N, nu)."""
    _check_dims(plant, x0.shape[0], U.shape[1], -1)
    X = np.empty((U.shape[0] + 1, x0.shape[0]))
    _copy1(x0, X[0])
    cw, ud, f = np.empty(plant.work_size), np.empty(U.shape[1]), np.empty(x0.shape[0])
    x = x0.copy()
    for i in range(U.shape[0]):
        _ud_into(plant, U, D, i, ud)
        plant.rhs(x, ud, p, fk, fp, cw, f)
        _euler_store(plant, X, i, T, x, f)
    return X


@njit(cache=True)
def total_cost(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``J(U)`` of the module docstring (the constant ``L_0(x_0)`` state part included)."""
    _check_dims(plant, x0.shape[0], U.shape[1], q.shape[0])
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    return _total_cost(
        plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(plant.work_size),
        np.empty(U.shape[1]), np.empty(nx), np.empty((U.shape[0] + 1, nx)), np.empty(ny),
        np.empty((ny, nx)), np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)),
        np.empty(nx),
    )


@njit(cache=True)
def _cost_and_gradient(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                       cw, ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, lam, tmp, G):
    N, nu = U.shape[0], len(plant.u_slots)
    nx = len(plant.x_slots)
    # forward: rollout and cost (terms in stage order); the current state in ``tmp``
    _copy1(x0, X[0])
    _copy1(x0, tmp)
    c = 0.0
    for i in range(N):
        plant.track(tmp, p, cw, y, C)
        plant.penalty(tmp, p, pen, cw, rp, Jp)
        c += _state_cost_terms(plant, tmp, i, Yd, Xd, q, s, y, rp)
        for k in range(nu):
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
        _ud_into(plant, U, D, i, ud)
        plant.rhs_jac(tmp, ud, p, fk, fp, cw, f, Fx, Fu)
        _euler_jac_store(plant, X, i, T, tmp, f, Fx, Fu, As, Bs)
    plant.track(tmp, p, cw, y, C)
    plant.penalty(tmp, p, pen, cw, rp, Jp)
    c += _state_cost_terms(plant, tmp, N, Yd, Xd, qN, sN, y, rp)
    for j in range(nx):
        lam[j] = 0.0
    _state_grad_terms(plant, tmp, N, Yd, Xd, qN, sN, y, C, rp, Jp, lam)
    for i in range(N - 1, -1, -1):
        # dH_i/du_i = R (u_i - u_r,i) + B_i^T lambda_{i+1}
        for k in range(nu):
            acc = r[k] * (U[i, k] - Ur[i, k])
            for j in range(nx):
                acc += Bs[i, j, k] * lam[j]
            G[i, k] = acc
        # lambda_i = dL_i/dx_i + A_i^T lambda_{i+1}
        for j in range(nx):
            acc = 0.0
            for m in range(nx):
                acc += As[i, m, j] * lam[m]
            tmp[j] = acc
        _row_into(X, i, f)  # the state of stage i (f is free after the rollout)
        plant.track(f, p, cw, y, C)
        plant.penalty(f, p, pen, cw, rp, Jp)
        _state_grad_terms(plant, f, i, Yd, Xd, q, s, y, C, rp, Jp, tmp)
        _copy1(tmp, lam)
    return c


@njit(cache=True)
def cost_and_gradient(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(J, dJ/dU)`` by forward simulation and the costate recursion of eq. (3)."""
    _check_dims(plant, x0.shape[0], U.shape[1], q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    G = np.empty((N, nu))
    c = _cost_and_gradient(
        plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(plant.work_size),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu)), np.empty(ny),
        np.empty((ny, nx)), np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)),
        np.empty(nx), np.empty(nx), G,
    )
    return c, G


@njit(cache=True, fastmath=_FAST)
def _curvature_terms(plant, x, i, Yd, Xd, wq, ws, y, C, rp, Jp, Ws, vs, iw):
    """State part of the stage cost at stage ``i`` (returned), its gradient ``vs[iw]`` in
    ``x`` and its Gauss-Newton curvature ``Ws[iw] = C^T Q C + S + Jp^T Jp`` (``Jp`` rows of
    the active penalties only), from the outputs, their Jacobian and the penalties at
    ``x`` (the kernels already called)."""
    nx = len(plant.x_slots)
    c = 0.0
    for j in range(nx):
        e = ws[j] * (x[j] - Xd[i, j])
        c += 0.5 * e * (x[j] - Xd[i, j])
        vs[iw, j] = e
        for k in range(nx):
            Ws[iw, j, k] = 0.0
        Ws[iw, j, j] = ws[j]
    for k in range(len(plant.y_slots)):
        e = y[k] - Yd[i, k]
        c += 0.5 * wq[k] * e * e
        if wq[k] != 0.0:
            for j in range(nx):
                cj = C[k, j]
                if cj != 0.0:
                    vs[iw, j] += cj * wq[k] * e
                    for l_ in range(nx):
                        Ws[iw, j, l_] += cj * wq[k] * C[k, l_]
    for k in range(rp.shape[0]):
        if rp[k] != 0.0:
            c += 0.5 * rp[k] * rp[k]
            for j in range(nx):
                vs[iw, j] += Jp[k, j] * rp[k]
                for l_ in range(nx):
                    Ws[iw, j, l_] += Jp[k, j] * Jp[k, l_]
    return c


@njit(cache=True, fastmath=_FAST)
def _gauss_newton_system(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                         cw, ud, f, Fx, Fu, X, A, B, y, C, rp, Jp, Sx, Jr, res, JU, col,
                         g, H):
    N, nu = U.shape[0], len(plant.u_slots)
    nx = len(plant.x_slots)
    n = N * nu
    H[:, :] = 0.0
    g[:] = 0.0
    Sx[:, :] = 0.0
    _copy1(x0, X[0])
    c = _state_cost(plant, x0, 0, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp)
    for i in range(1, N + 1):
        _euler_jac_into(plant, X[i - 1], U[i - 1], D[i - 1], p, fk, fp, T, cw, ud, f, Fx, Fu,
                        X[i], A, B)
        cols = i * nu
        # Sx^T <- Sx^T A^T + [0 .. B .. 0]^T (stored transposed, rows = decision
        # variables, so that the inner loops run over contiguous memory); only the first
        # cols rows are non-zero
        for a_ in range(cols - nu):
            for j in range(nx):
                acc = 0.0
                for k in range(nx):
                    acc += A[j, k] * Sx[a_, k]
                col[j] = acc
            for j in range(nx):
                Sx[a_, j] = col[j]
        for k in range(nu):
            for j in range(nx):
                Sx[cols - nu + k, j] = B[j, k]
        wq = q if i < N else qN
        ws = s if i < N else sN
        # stage curvature W and gradient v (in x), then H += Sx^T W Sx and g += Sx^T v on
        # the first cols columns
        W3, v2 = Jr[:nx].reshape((1, nx, nx)), res[:nx].reshape((1, nx))
        plant.track(X[i], p, cw, y, C)
        plant.penalty(X[i], p, pen, cw, rp, Jp)
        c += _curvature_terms(plant, X[i], i, Yd, Xd, wq, ws, y, C, rp, Jp, W3, v2, 0)
        W, v = W3[0], v2[0]
        Tm = JU  # (W Sx)^T
        for b_ in range(cols):
            for j in range(nx):
                acc = 0.0
                for l_ in range(nx):
                    acc += W[j, l_] * Sx[b_, l_]
                Tm[b_, j] = acc
        for a_ in range(cols):
            acc = 0.0
            for j in range(nx):
                acc += Sx[a_, j] * v[j]
            g[a_] += acc
            for b_ in range(a_, cols):
                acc = 0.0
                for j in range(nx):
                    acc += Sx[a_, j] * Tm[b_, j]
                H[a_, b_] += acc
    for i in range(N):
        for k in range(nu):
            a_ = i * nu + k
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
            g[a_] += r[k] * e
            H[a_, a_] += r[k]
    for a_ in range(n):
        for b_ in range(a_):
            H[a_, b_] = H[b_, a_]
    return c


@njit(cache=True)
def gauss_newton_system(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(J, g, H)``: cost, gradient and Gauss-Newton Hessian of the condensed problem in
    the flattened variables ``U.ravel()``, from forward sensitivities ``dx_i/dU``."""
    _check_dims(plant, x0.shape[0], U.shape[1], q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    n = N * nu
    m = ny + nx + plant.n_penalty
    g = np.empty(n)
    H = np.empty((n, n))
    c = _gauss_newton_system(
        plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(plant.work_size),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty((N + 1, nx)), np.empty((nx, nx)), np.empty((nx, nu)), np.empty(ny),
        np.empty((ny, nx)), np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)),
        np.empty((n, nx)),
        np.empty((m, nx)), np.empty(m), np.empty((n, nx)), np.empty(nx), g, H,
    )
    return c, g, H


@njit(cache=True, fastmath=_FAST)
def _gauss_newton_stages(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                         cw, ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, Ws, vs, lam, tmp, G):
    """The Gauss-Newton model of the problem stage by stage, for a Riccati recursion
    (:func:`nmpc_gym.agents.solver.solve_ocp`): returns the cost; fills the states ``X``,
    the Euler Jacobians ``As[i], Bs[i]`` of stage ``i`` (0..N-1), the state curvatures
    ``Ws[i]`` and gradients ``vs[i]`` of stages 1..N (row 0 unused: ``x_0`` is fixed) and
    the gradient ``G`` by the adjoint recursion. The condensed Hessian is
    ``Sx^T blockdiag(Ws) Sx + R`` (:func:`gauss_newton_system`), never formed here."""
    N, nu = U.shape[0], len(plant.u_slots)
    nx = len(plant.x_slots)
    _copy1(x0, X[0])
    _copy1(x0, tmp)  # the current state (tmp is free until the adjoint)
    c = _state_cost(plant, x0, 0, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp)
    for i in range(1, N + 1):
        _ud_into(plant, U, D, i - 1, ud)
        plant.rhs_jac(tmp, ud, p, fk, fp, cw, f, Fx, Fu)
        _euler_jac_store(plant, X, i - 1, T, tmp, f, Fx, Fu, As, Bs)
        plant.track(tmp, p, cw, y, C)
        plant.penalty(tmp, p, pen, cw, rp, Jp)
        if i < N:
            c += _curvature_terms(plant, tmp, i, Yd, Xd, q, s, y, C, rp, Jp, Ws, vs, i)
        else:
            c += _curvature_terms(plant, tmp, i, Yd, Xd, qN, sN, y, C, rp, Jp, Ws, vs, i)
    for i in range(N):
        for k in range(nu):
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
    # adjoint: lambda_N = v_N, dJ/du_i = R (u_i - u_r,i) + B_i^T lambda_{i+1},
    # lambda_i = v_i + A_i^T lambda_{i+1}
    for j in range(nx):
        lam[j] = vs[N, j]
    for i in range(N - 1, -1, -1):
        A, B = As[i], Bs[i]
        for k in range(nu):
            acc = r[k] * (U[i, k] - Ur[i, k])
            for j in range(nx):
                acc += B[j, k] * lam[j]
            G[i, k] = acc
        if i > 0:
            for j in range(nx):
                acc = vs[i, j]
                for m in range(nx):
                    acc += A[m, j] * lam[m]
                tmp[j] = acc
            for j in range(nx):
                lam[j] = tmp[j]
    return c


@njit(cache=True)
def gauss_newton_stages(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(J, G, X, As, Bs, Ws, vs)``: cost, gradient, states and the stage-wise
    Gauss-Newton model (Euler Jacobians ``As``, ``Bs``; state curvatures ``Ws`` and
    gradients ``vs`` of stages 1..N, row 0 zero)."""
    _check_dims(plant, x0.shape[0], U.shape[1], q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    G = np.empty((N, nu))
    X = np.empty((N + 1, nx))
    As, Bs = np.empty((N, nx, nx)), np.empty((N, nx, nu))
    Ws, vs = np.zeros((N + 1, nx, nx)), np.zeros((N + 1, nx))
    c = _gauss_newton_stages(
        plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(plant.work_size),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)), X, As, Bs,
        np.empty(ny), np.empty((ny, nx)), np.empty(plant.n_penalty),
        np.empty((plant.n_penalty, nx)), Ws, vs, np.empty(nx), np.empty(nx), G,
    )
    return c, G, X, As, Bs, Ws, vs

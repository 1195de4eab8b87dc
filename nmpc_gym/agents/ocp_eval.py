"""Compiled evaluation of the NMPC's optimal control problem (see
:mod:`nmpc_gym.agents.solver` for the problem): the cost, its gradient by the adjoint
recursion of eq. (3), and the Gauss-Newton system of the condensed problem from forward
sensitivities, on the prediction model of eq. (4) from the plant's kernels
(:mod:`nmpc_gym.agents.ocp_model`).

The problem's data arrive as records (:mod:`nmpc_gym.agents.records`): the prediction
model (``PredictionModel``: params, friction, sample time), the references (``Tracking``)
and the weights (``OCPWeights``); the functions unpack them once, at their start. The
inner loops run without heap allocation: the functions write into work arrays the solver
allocates once per solve (``cw`` plant scratch, ``f``/``Fx``/``Fu`` dynamics and
Jacobians, ...), passed explicitly to the functions called per iteration: unpacking a
record of them would reference-count all of them at every call.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from nmpc_gym._numba import ignore_literals
from nmpc_gym.agents.ocp_model import (
    _check_dims,
    _copy1,
    _euler_jac_into,
    _euler_jac_store,
    _euler_store,
    _row_into,
    _ud_into,
)
from nmpc_gym.agents.records import OCPWeights, PredictionModel, Tracking  # noqa: F401

__all__ = [
    "GNSystemWork",
    "cost_and_gradient",
    "gauss_newton_stages",
    "gauss_newton_system",
    "total_cost",
]

#: LLVM fast-math flags for the dense accumulations: reassociation and contraction (FMA)
#: only; NaN and inf keep their IEEE meaning, so failed evaluations are still detected.
_FAST = {"reassoc", "contract", "nsz", "arcp"}


# ------------------------------------------------------------------------- cost, gradient
@ignore_literals  # stage i from a loop and the terminal stage N: one specialisation
@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _state_cost(plant, x, i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp):
    """State part of the stage cost at stage ``i``."""
    plant.track(x, p, cw, y, C)
    plant.penalty(x, p, pen, cw, rp, Jp)
    return _state_cost_terms(plant, x, i, Yd, Xd, q, s, y, rp)


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
def _total_cost(plant, x0, U, D, model, ref, wts, cw, ud, f, X, y, C, rp, Jp, x):
    """The cost along the rollout (``x``: the current state's work array); the terms are
    added in stage order: state cost, input cost, then the next stage."""
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    Yd, Xd, Ur = ref.Yd, ref.Xd, ref.Ur
    q, s, r, qN, sN, pen = wts.q, wts.s, wts.r, wts.qN, wts.sN, wts.pen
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



@njit(cache=True, no_cfunc_wrapper=True)
def total_cost(plant, x0, U, D, model, ref, wts):
    """``J(U)`` of the module docstring (the constant ``L_0(x_0)`` state part included)
    for the initial state ``x0``, the disturbance ``D`` (N, nu), the prediction model
    ``model`` (:class:`~nmpc_gym.agents.records.PredictionModel`), the references
    ``ref`` (:class:`~nmpc_gym.agents.records.Tracking`) and the weights ``wts``
    (:class:`~nmpc_gym.agents.records.OCPWeights`)."""
    _check_dims(plant, x0.shape[0], U.shape[1], wts.q.shape[0])
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    return _total_cost(
        plant, x0, U, D, model, ref, wts, np.empty(plant.work_size),
        np.empty(U.shape[1]), np.empty(nx), np.empty((U.shape[0] + 1, nx)), np.empty(ny),
        np.empty((ny, nx)), np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)),
        np.empty(nx),
    )


@njit(cache=True, no_cfunc_wrapper=True)
def _cost_and_gradient(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As, Bs, y, C,
                       rp, Jp, lam, tmp, G):
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    Yd, Xd, Ur = ref.Yd, ref.Xd, ref.Ur
    q, s, r, qN, sN, pen = wts.q, wts.s, wts.r, wts.qN, wts.sN, wts.pen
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


@njit(cache=True, no_cfunc_wrapper=True)
def cost_and_gradient(plant, x0, U, D, model, ref, wts):
    """``(J, dJ/dU)`` by forward simulation and the costate recursion of eq. (3) (the
    arguments of :func:`total_cost`)."""
    _check_dims(plant, x0.shape[0], U.shape[1], wts.q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    G = np.empty((N, nu))
    c = _cost_and_gradient(
        plant, x0, U, D, model, ref, wts, np.empty(plant.work_size),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu)), np.empty(ny),
        np.empty((ny, nx)), np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)),
        np.empty(nx), np.empty(nx), G,
    )
    return c, G


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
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


class GNSystemWork(NamedTuple):
    """Work arrays of :func:`gauss_newton_system` (called once per evaluation, so a
    record: see the module docstring); ``m = ny + nx + n_penalty``, ``n = N nu``."""

    cw: np.ndarray
    """The plant's work array (``work_size``)."""
    ud: np.ndarray
    """Input plus disturbance (nu,)."""
    f: np.ndarray
    """Dynamics (nx,)."""
    Fx: np.ndarray
    """Their state Jacobian (nx, nx)."""
    Fu: np.ndarray
    """Their input Jacobian (nx, nu)."""
    X: np.ndarray
    """States (N + 1, nx)."""
    A: np.ndarray
    """The Euler step's state Jacobian (nx, nx)."""
    B: np.ndarray
    """The Euler step's input Jacobian (nx, nu)."""
    y: np.ndarray
    """Tracked outputs (ny,)."""
    C: np.ndarray
    """Their Jacobian (ny, nx)."""
    rp: np.ndarray
    """Penalty residuals (n_penalty,)."""
    Jp: np.ndarray
    """Their Jacobian (n_penalty, nx)."""
    Sx: np.ndarray
    """State sensitivities, transposed (n, nx)."""
    Jr: np.ndarray
    """Stage curvature (m, nx)."""
    res: np.ndarray
    """Stage gradient (m,)."""
    JU: np.ndarray
    """``(W Sx)^T`` (n, nx)."""
    col: np.ndarray
    """A column (nx,)."""


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
def _gauss_newton_system(plant, x0, U, D, model, ref, wts, work, g, H):
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    Yd, Xd, Ur = ref.Yd, ref.Xd, ref.Ur
    q, s, r, qN, sN, pen = wts.q, wts.s, wts.r, wts.qN, wts.sN, wts.pen
    cw, ud, f, Fx, Fu, X = work.cw, work.ud, work.f, work.Fx, work.Fu, work.X
    A, B, y, C, rp, Jp = work.A, work.B, work.y, work.C, work.rp, work.Jp
    Sx, Jr, res, JU, col = work.Sx, work.Jr, work.res, work.JU, work.col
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


@njit(cache=True, no_cfunc_wrapper=True)
def gauss_newton_system(plant, x0, U, D, model, ref, wts):
    """``(J, g, H)``: cost, gradient and Gauss-Newton Hessian of the condensed problem in
    the flattened variables ``U.ravel()``, from forward sensitivities ``dx_i/dU`` (the
    arguments of :func:`total_cost`)."""
    _check_dims(plant, x0.shape[0], U.shape[1], wts.q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    n = N * nu
    m = ny + nx + plant.n_penalty
    g = np.empty(n)
    H = np.empty((n, n))
    work = GNSystemWork(
        np.empty(plant.work_size), np.empty(nu), np.empty(nx), np.empty((nx, nx)),
        np.empty((nx, nu)), np.empty((N + 1, nx)), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty(ny), np.empty((ny, nx)), np.empty(plant.n_penalty),
        np.empty((plant.n_penalty, nx)), np.empty((n, nx)), np.empty((m, nx)), np.empty(m),
        np.empty((n, nx)), np.empty(nx))
    c = _gauss_newton_system(plant, x0, U, D, model, ref, wts, work, g, H)
    return c, g, H


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
def _gauss_newton_stages(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As, Bs, y, C,
                         rp, Jp, Ws, vs, lam, tmp, G):
    """The Gauss-Newton model of the problem stage by stage, for a Riccati recursion
    (:func:`nmpc_gym.agents.solver.solve_ocp`): returns the cost; fills the states ``X``,
    the Euler Jacobians ``As[i], Bs[i]`` of stage ``i`` (0..N-1), the state curvatures
    ``Ws[i]`` and gradients ``vs[i]`` of stages 1..N (row 0 unused: ``x_0`` is fixed) and
    the gradient ``G`` by the adjoint recursion. The condensed Hessian is
    ``Sx^T blockdiag(Ws) Sx + R`` (:func:`gauss_newton_system`), never formed here."""
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    Yd, Xd, Ur = ref.Yd, ref.Xd, ref.Ur
    q, s, r, qN, sN, pen = wts.q, wts.s, wts.r, wts.qN, wts.sN, wts.pen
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


@njit(cache=True, no_cfunc_wrapper=True)
def gauss_newton_stages(plant, x0, U, D, model, ref, wts):
    """``(J, G, X, As, Bs, Ws, vs)``: cost, gradient, states and the stage-wise
    Gauss-Newton model (Euler Jacobians ``As``, ``Bs``; state curvatures ``Ws`` and
    gradients ``vs`` of stages 1..N, row 0 zero) (the arguments of :func:`total_cost`)."""
    _check_dims(plant, x0.shape[0], U.shape[1], wts.q.shape[0])
    N, nu = U.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    G = np.empty((N, nu))
    X = np.empty((N + 1, nx))
    As, Bs = np.empty((N, nx, nx)), np.empty((N, nx, nu))
    Ws, vs = np.zeros((N + 1, nx, nx)), np.zeros((N + 1, nx))
    c = _gauss_newton_stages(
        plant, x0, U, D, model, ref, wts, np.empty(plant.work_size),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)), X, As, Bs,
        np.empty(ny), np.empty((ny, nx)), np.empty(plant.n_penalty),
        np.empty((plant.n_penalty, nx)), Ws, vs, np.empty(nx), np.empty(nx), G,
    )
    return c, G, X, As, Bs, Ws, vs

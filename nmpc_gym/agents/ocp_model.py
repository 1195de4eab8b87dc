"""The prediction model of the NMPC's optimal control problem (see
:mod:`nmpc_gym.agents.solver` for the problem), compiled: what the solver takes of a plant
(:class:`OCPPlant`: its kernels and dimensions), the explicit Euler step of eq. (4) and its
exact Jacobians, the tracked outputs, the state-constraint penalties and the rollout
(:func:`simulate`). The cost, its gradient and the Gauss-Newton system built on them are
in :mod:`nmpc_gym.agents.ocp_eval`.

The ``_*_into`` / ``_*_store`` helpers write into work arrays the caller allocates once
per solve (``cw`` plant scratch, ``ud`` input plus disturbance, ``f``/``Fx``/``Fu``
dynamics and Jacobians), so that the inner loops run without heap allocation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit

__all__ = [
    "OCPPlant",
    "euler_step",
    "euler_step_jacobians",
    "make_ocp_plant",
    "ocp_plant",
    "output_map",
    "penalty_residuals",
    "simulate",
]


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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _copy1(src, dst):
    """``dst[:] = src`` for 1-D arrays of equal length, as a loop: numba's broadcasting
    assignment checks shapes with an error message whose formatting code takes seconds to
    compile at every such site."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _copy2(src, dst):
    """``dst[:, :] = src`` for 2-D arrays of equal shape (see :func:`_copy1`)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _euler_into(plant, x, u, d, p, fk, fp, T, cw, ud, f, out):
    """``out = x + T f(x, u + d)`` (eq. 4)."""
    for k in range(len(plant.u_slots)):
        ud[k] = u[k] + d[k]
    plant.rhs(x, ud, p, fk, fp, cw, f)
    for i in range(len(plant.x_slots)):
        out[i] = x[i] + T * f[i]


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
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
@njit(cache=True, no_cfunc_wrapper=True)
def _ud_into(plant, U, D, i, ud):
    """``ud = u_i + d_i``: the input the plant's kernels see at stage ``i``."""
    for k in range(len(plant.u_slots)):
        ud[k] = U[i, k] + D[i, k]


@njit(cache=True, no_cfunc_wrapper=True)
def _euler_store(plant, X, i, T, x, f):
    """After ``f = f(x_i, ..)``: ``x <- x_i + T f`` (eq. 4), also written into ``X[i + 1]``."""
    for j in range(len(plant.x_slots)):
        v = x[j] + T * f[j]
        x[j] = v
        X[i + 1, j] = v


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
def _row_into(X, i, x):
    """``x[:] = X[i]`` (a copy, not a view)."""
    for j in range(x.shape[0]):
        x[j] = X[i, j]


@njit(cache=True, no_cfunc_wrapper=True)
def euler_step(plant, x, u, d, model):
    """Prediction model of eq. (4): ``x + T f_c(x, w(x, u + d))`` (``model``: a
    :class:`~nmpc_gym.agents.records.PredictionModel`)."""
    _check_dims(plant, x.shape[0], u.shape[0], -1)
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    out = np.empty(x.shape[0])
    _euler_into(plant, x, u, d, p, fk, fp, T, np.empty(plant.work_size), np.empty(u.shape[0]),
                np.empty(x.shape[0]), out)
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def euler_step_jacobians(plant, x, u, d, model):
    """``(x_next, A, B)`` with ``A = d x_next / dx``, ``B = d x_next / du`` (exact)."""
    _check_dims(plant, x.shape[0], u.shape[0], -1)
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    nx, nu = len(plant.x_slots), len(plant.u_slots)
    out = np.empty(nx)
    A = np.empty((nx, nx))
    B = np.empty((nx, nu))
    _euler_jac_into(plant, x, u, d, p, fk, fp, T, np.empty(plant.work_size), np.empty(nu),
                    np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)), out, A, B)
    return out, A, B


@njit(cache=True, no_cfunc_wrapper=True)
def output_map(plant, x, p, ny):
    """Tracked output ``g(x)`` and its Jacobian ``C = dg/dx``: arm ``q``, crane the load
    position (eq. 13), robot ``(x, y)``, linear the first ``ny`` states."""
    _check_dims(plant, x.shape[0], -1, ny)
    y = np.empty(ny)
    C = np.empty((ny, x.shape[0]))
    plant.track(x, p, np.empty(plant.work_size), y, C)
    return y, C


@njit(cache=True, no_cfunc_wrapper=True)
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



@njit(cache=True, no_cfunc_wrapper=True)
def simulate(plant, x0, U, D, model):
    """States ``X`` (N+1, nx) of the prediction model ``model`` (a
    :class:`~nmpc_gym.agents.records.PredictionModel`) under ``U`` (N, nu) and the
    disturbance ``D`` (N, nu)."""
    _check_dims(plant, x0.shape[0], U.shape[1], -1)
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    X = np.empty((U.shape[0] + 1, x0.shape[0]))
    _copy1(x0, X[0])
    cw, ud, f = np.empty(plant.work_size), np.empty(U.shape[1]), np.empty(x0.shape[0])
    x = x0.copy()
    for i in range(U.shape[0]):
        _ud_into(plant, U, D, i, ud)
        plant.rhs(x, ud, p, fk, fp, cw, f)
        _euler_store(plant, X, i, T, x, f)
    return X

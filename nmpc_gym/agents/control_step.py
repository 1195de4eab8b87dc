"""The NMPC's per-sample set-up in one compiled call (the hot path of ``predict()``).

Between two solves the controller (:class:`~nmpc_gym.agents.nmpc.NMPCPolicy`) runs the
EKF's predict and update, forms the disturbance over the horizon, the initial
approximation, the shifted and clipped warm start and the solver's reference matrices.
In Python these are some forty small numpy operations, more time than the solve itself;
:func:`control_setup` does all of them in one call, with the same kernels and the same
arithmetic, so the same numbers (a test runs whole episodes both ways and compares every
action and statistic bit for bit). The EKF's bookkeeping after the update (outlier count,
the adapted noise, the status) stays in Python
(:meth:`~nmpc_gym.agents.estimation.PlantEstimator.take_step`). Copies are loops: numba's
slice assignments check shapes with an error message whose code takes a noticeable part
of the first call's compilation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from nmpc_gym.agents.augmented import _fused_step
from nmpc_gym.agents.ekf_kernels import estimate_unchanged, filter_continues
from nmpc_gym.agents.status import SetupOutcome

__all__ = ["control_setup"]


@njit(cache=True, no_cfunc_wrapper=True)
def _setup(step, outcome, x0, D, Ur, U0, Yd, Xd, Urc):
    """The fields of a :class:`~nmpc_gym.agents.records.ControlSetup` as plain tuples
    (the EKF's step too), the outcome as an int: what :func:`control_setup` hands to
    Python (each NamedTuple or enum member boxed from compiled code costs about 1 us per
    call; ``ControlSetup(FusedStep(*r[0]), *r[1:])`` names the fields)."""
    plain_step = (step.finite, step.code, step.nis, step.z_pred, step.P_pred, step.z_new,
                  step.P_new, step.innovation, step.H)
    return plain_step, outcome.value, x0, D, Ur, U0, Yd, Xd, Urc


@njit(cache=True, no_cfunc_wrapper=True)
def control_setup(init_kernel, fmodel, fstate, u, y, fsettings, fwork, inputs, model,
                  bounds):
    """EKF step and OCP set-up of one sample.

    ``fmodel, fstate, u, y, fsettings, fwork`` are the arguments of the EKF's fused step
    (:func:`~nmpc_gym.agents.augmented._fused_step`: the filter's model, with its own
    params and friction, its estimate, the input applied last, the measurement, its
    settings and work arrays); ``init_kernel`` is the plant's compiled initial
    approximation, ``inputs`` a :class:`~nmpc_gym.agents.records.SetupInputs` (reference
    rows, column positions, the previous solution, the time ahead of each horizon step,
    whether ``R`` weighs ``u - u_r`` and whether the disturbance estimate enters the
    model), ``model`` the prediction model
    (:class:`~nmpc_gym.agents.records.PredictionModel`) and ``bounds`` the input limits
    (:class:`~nmpc_gym.agents.records.InputBounds`).

    Returns the fields of a :class:`~nmpc_gym.agents.records.ControlSetup` as plain
    tuples (see :func:`_setup`): the EKF's step, the
    :class:`~nmpc_gym.agents.status.SetupOutcome` and the solver's ``x0, D, Ur, U0, Yd,
    Xd, Ur_cost`` (``Ur``: the initial approximation minus the disturbance; ``Ur_cost``:
    ``Ur``, or zeros where ``R`` weighs ``u`` itself).
    """
    step = _fused_step(fmodel, fstate, u, y, fsettings, fwork)
    finite, code, zp, zn = step.finite, step.code, step.z_pred, step.z_new
    nx, zlo, zhi = fmodel.nx, fsettings.lo, fsettings.hi
    order = fmodel.order
    rows, init_idx, ty, sx, tx = inputs.rows, inputs.init_idx, inputs.ty, inputs.sx, inputs.tx
    U_prev, has_prev, ramp = inputs.U_prev, inputs.has_prev, inputs.ramp
    deviation, compensate = inputs.deviation, inputs.compensate
    p, fk, fp = model.p, model.fk, model.fp
    lo, hi = bounds.lo, bounds.hi
    N = ramp.shape[0]
    nu = u.shape[0]
    x0 = np.empty(nx)
    D = np.zeros((N, nu))
    Ur = np.empty((N, nu))
    U0 = np.empty((N, nu))
    Yd = np.empty((N + 1, ty.shape[0]))
    Xd = np.zeros((N + 1, nx))
    Urc = np.zeros((N, nu))
    if not finite or not filter_continues(code):
        # the filter raises for these (and the caller restarts it): nothing to set up
        return _setup(step, SetupOutcome.FILTER_FAILED, x0, D, Ur, U0, Yd, Xd, Urc)
    # the estimate the filter keeps: the projected update, or the prediction where the
    # measurement was rejected
    if estimate_unchanged(code):
        zk = zp
    else:
        zk = np.minimum(np.maximum(zn, zlo), zhi)
    for i in range(zk.shape[0]):
        if not np.isfinite(zk[i]):
            return _setup(step, SetupOutcome.NONFINITE_ESTIMATE, x0, D, Ur, U0, Yd, Xd,
                                Urc)
    for i in range(nx):
        x0[i] = zk[i]
    if compensate:
        d = np.zeros(nu)
        rate = np.zeros(nu)
        for k in range(nu):  # (loops, not slice assignments: see the module docstring)
            if order >= 1:
                d[k] = zk[nx + k]
            if order == 2:
                rate[k] = zk[nx + nu + k]
        for i in range(N):
            for k in range(nu):
                D[i, k] = d[k] + ramp[i, 0] * rate[k]
    init_kernel(x0, rows[:N], init_idx, p, fk, fp, Ur)
    for i in range(N):
        for k in range(nu):
            Ur[i, k] = Ur[i, k] - D[i, k]
    for i in range(N):  # the previous solution shifted by one sample, the last row from u_r
        for k in range(nu):
            U0[i, k] = U_prev[i + 1, k] if has_prev and i < N - 1 else Ur[i, k]
    for i in range(N):
        for k in range(nu):  # np.minimum(np.maximum(U0, lo), hi), NaN kept
            val = U0[i, k]
            if val < lo[k]:
                val = lo[k]
            if val > hi[k]:
                val = hi[k]
            U0[i, k] = val
    for i in range(N + 1):
        for j in range(ty.shape[0]):
            Yd[i, j] = rows[i, ty[j]]
        for j in range(sx.shape[0]):
            Xd[i, sx[j]] = rows[i, tx[j]]
    if deviation:
        for i in range(N):
            for k in range(nu):
                Urc[i, k] = Ur[i, k]
    return _setup(step, SetupOutcome.READY, x0, D, Ur, U0, Yd, Xd, Urc)

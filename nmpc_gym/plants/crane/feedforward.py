"""The crane's flatness feedforward (:mod:`nmpc_gym.plants.crane.model`): the
frictionless torques (eq. 8, 11) of a planned move's reference rows, and the controller's
initial approximation built on them (minus the winch friction at the planned speeds)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym._numba import bind
from nmpc_gym.plants.crane._generated import gen_kinematics
from nmpc_gym.plants.crane.kinematics import crane_has_rope_geometry
from nmpc_gym.plants.crane.params import J1, J2, RHO1, RHO2, CraneParams, G, M

__all__ = ["CRANE_FEEDFORWARD_COLUMNS", "crane_feedforward"]


#: Reference columns the crane's feedforward reads (geometry-only quantities of a planned
#: move: the flat output's acceleration and the planned rope lengths, rates, accelerations).
CRANE_FEEDFORWARD_COLUMNS = ("L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2", "ddL3",
                             "ddx", "ddz")


def crane_feedforward(params: CraneParams, rows, columns) -> np.ndarray:
    """Frictionless flatness torques (eq. 8, 11) of planned reference rows, from ``params``.

    With the rope angles ``theta`` and ``gamma`` of the planned lengths (eq. 12), the
    load's planned acceleration ``(x'', z'')`` and the planned rope accelerations::

        T3 = m ((z'' + g) cos(theta) - x'' sin(theta)),   T1 = 2 cos(gamma) T3
        u1 = T1 rho1 - J1 / rho1 ddL1,    u2 = T3 rho2 - J2 / rho2 (ddL2 + ddL3)

    The reference rows carry only what the planner knows from the geometry; the load mass
    and the winch inertias are the caller's own (nominal) values. A row whose planned
    ``L1``, ``L2`` admit no rope triangle A-P-B (:func:`crane_has_rope_geometry`: e.g. a
    zero rope length, as in an all-zero reference) has no rope angles and gets NaN torques.

    :param rows: reference rows, shape (N, n_ref).
    :param columns: their column names (must include :data:`CRANE_FEEDFORWARD_COLUMNS`).
    :returns: torques (N, 2) [N*m].
    """
    idx = _feedforward_index(columns)
    rows = np.ascontiguousarray(np.atleast_2d(np.asarray(rows, dtype=np.float64)))
    return _feedforward_rows(rows, idx, params.as_array())


@njit(cache=True, no_cfunc_wrapper=True)
def _feedforward_rows(rows, idx, p):
    """:func:`crane_feedforward` over rows; ``idx`` the columns of
    :data:`CRANE_FEEDFORWARD_COLUMNS`."""
    out = np.empty((rows.shape[0], 2))
    x = np.zeros(6)
    for i in range(rows.shape[0]):
        x[0], x[1], x[2] = rows[i, idx[0]], rows[i, idx[1]], rows[i, idx[2]]
        if not crane_has_rope_geometry(x[0], x[1], p):  # no rope angles: no torques
            out[i, 0] = out[i, 1] = np.nan
            continue
        ang = gen_kinematics(x, p)[3]
        ddx, ddz = rows[i, idx[9]], rows[i, idx[10]]
        t3 = p[M] * ((ddz + p[G]) * math.cos(ang[0]) - ddx * math.sin(ang[0]))
        t1 = 2.0 * ang[3] * t3
        out[i, 0] = t1 * p[RHO1] - p[J1] / p[RHO1] * rows[i, idx[6]]
        out[i, 1] = t3 * p[RHO2] - p[J2] / p[RHO2] * (rows[i, idx[7]] + rows[i, idx[8]])
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def _initial_input_rows(rows, idx, p, fk, fp):
    """:func:`_crane_initial_input` in one compiled pass: the flatness torques minus the
    friction at the planned winch speeds."""
    u = _feedforward_rows(rows, idx, p)
    for i in range(rows.shape[0]):
        w1 = rows[i, idx[3]] / p[RHO1]
        w2 = (rows[i, idx[4]] + rows[i, idx[5]]) / p[RHO2]
        u[i, 0] -= fk(w1, fp, 0)[0]
        u[i, 1] -= fk(w2, fp, 1)[0]
    return u


@njit(cache=True, no_cfunc_wrapper=True)
def _crane_initial_input_kernel(x0, rows, idx, p, fk, fp, out):
    """:func:`_crane_initial_input` as the spec's ``initial_input_kernel`` (``idx``: the
    positions of :data:`CRANE_FEEDFORWARD_COLUMNS`)."""
    u = _initial_input_rows(rows, idx, p, fk, fp)
    for i in range(u.shape[0]):  # (loops: a slice assignment compiles numba's shape-error
        for j in range(u.shape[1]):  # message, a noticeable part of the first use)
            out[i, j] = u[i, j]


#: ``columns -> idx`` of :data:`CRANE_FEEDFORWARD_COLUMNS` and ``fk -> bound kernel``:
#: the controller calls the initial approximation every sample with the same columns and
#: friction kernel.
_COLUMN_INDEX: dict[tuple, np.ndarray] = {}
_BOUND_INITIAL_INPUT: dict[object, object] = {}


def _feedforward_index(columns) -> np.ndarray:
    key = tuple(columns)
    idx = _COLUMN_INDEX.get(key)
    if idx is None:
        c = {name: i for i, name in enumerate(key)}
        missing = [n for n in CRANE_FEEDFORWARD_COLUMNS if n not in c]
        if missing:
            raise ValueError(f"the crane's feedforward needs the reference columns {missing}")
        idx = np.array([c[n] for n in CRANE_FEEDFORWARD_COLUMNS], dtype=np.int64)
        if len(_COLUMN_INDEX) < 64:
            _COLUMN_INDEX[key] = idx
    return idx


def _crane_initial_input(params: CraneParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """Flatness torques of the planned move from ``params``, minus the friction torques at
    the planned winch speeds (friction acts with the motor torque)."""
    idx = _feedforward_index(columns)
    # fresh, writable, C-ordered float64 copies: the bound kernel does not check its
    # argument types (a read-only view would be another type)
    rows = np.array(np.atleast_2d(rows), dtype=np.float64, order="C")
    fp = np.array(fp, dtype=np.float64, order="C")
    args = (rows, idx, params.as_array(), fk, fp)
    fn = _BOUND_INITIAL_INPUT.get(fk)
    if fn is None:  # specialised to the friction kernel, without per-call dispatch
        fn = _BOUND_INITIAL_INPUT[fk] = bind(_initial_input_rows, *args, label="crane")
    return fn(*args)

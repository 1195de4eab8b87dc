"""The reference-relative feature block of the observations (``observation="relative"``).

A standard MLP policy learns poorly from absolute quantities: world-frame robot poses
with an unwrapped heading, absolute joint angles without velocities, rope lengths in
metres next to rates. Each env therefore appends to its observation ``[y | preview]`` a
block of features computed, in the compiled env step, from **nothing but** the noisy
measurement ``y``, the reference preview and the previous action (the information the
NMPC + EKF gets through the same observation), scaled to O(1) and bounded:

- the errors from the measured outputs to the reference at ``P`` preview points (spaced
  by the env's ``control_steps``, so they cover the same time span whatever the control
  period), in the robot's body frame for the mobile robot;
- velocity information: a low-pass filtered finite difference of the measurements where
  velocities are not measured (arm, robot), the measured rates' errors where they are
  (crane);
- the reference's feedforward-relevant quantities at the current step (velocities and
  accelerations);
- the previous normalised input (the action of the last step, clipped to [-1, 1]; in
  residual mode the feedforward plus the residual, i.e. what the plant got).

Every feature passes through :func:`bound` (``c tanh(v / c)`` with ``c = 10``: the
identity near 0, never beyond +-10), so a large error keeps its sign and a slope without
blowing up the scale the policy's normaliser learns.

A feature kernel has the signature ``feat(y, table, r0, mem, a, fstat, obs, j0)`` (see
:mod:`nmpc_gym.envs._kernels`); ``fstat = (P, stride, dt, beta)`` with ``beta`` the
velocity filter's gain per sample, and ``mem`` the env's feature memory: ``mem[0] = 0``
marks a new episode (the filter starts from the measurement with zero velocity). The
names of the features are given by the matching ``*_feature_names(P, nu)`` function.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "BOUND",
    "FEATURE_MEMORY",
    "bound",
    "feature_constants",
    "filter_rates",
    "previous_action",
]

#: Features are bounded to +-BOUND (:func:`bound`).
BOUND = 10.0
#: Floats of feature memory every env keeps (started flag, previous y, filtered rates).
FEATURE_MEMORY = 8


def feature_constants(preview: int, stride: int, dt: float, tau: float) -> np.ndarray:
    """``fstat`` of a feature kernel: ``P`` preview points ``stride`` samples apart and
    the gain ``beta = dt / (tau + dt)`` of the velocity filter (time constant ``tau``)."""
    return np.array([preview, stride, dt, dt / (tau + dt)], dtype=np.float64)


@njit(cache=True)
def bound(v):
    """``BOUND * tanh(v / BOUND)``: the identity near 0, within +-BOUND."""
    return BOUND * math.tanh(v / BOUND)


@njit(cache=True)
def filter_rates(y, mem, n, dt, beta):
    """Update the low-pass filtered finite-difference rates of ``y[:n]`` in ``mem``
    (``mem[1:1+n]`` the previous ``y``, ``mem[1+n:1+2n]`` the rates)."""
    if mem[0] == 0.0:
        mem[0] = 1.0
        for i in range(n):
            mem[1 + i] = y[i]
            mem[1 + n + i] = 0.0
        return
    for i in range(n):
        d = (y[i] - mem[1 + i]) / dt
        mem[1 + n + i] += beta * (d - mem[1 + n + i])
        mem[1 + i] = y[i]


@njit(cache=True)
def previous_action(a, obs, j):
    for i in range(a.shape[0]):
        obs[j] = min(max(float(a[i]), -1.0), 1.0)
        j += 1
    return j



def _stable() -> None:
    from nmpc_gym._numba import stable_keys
    from nmpc_gym.envs._kernels import no_features

    stable_keys(no_features)


_stable()

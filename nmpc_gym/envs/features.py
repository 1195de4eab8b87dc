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
    "arm_feature_names",
    "arm_features",
    "bound",
    "crane_feature_names",
    "crane_features",
    "feature_constants",
    "mobile_robot_feature_names",
    "mobile_robot_features",
]

#: Features are bounded to +-BOUND (:func:`bound`).
BOUND = 10.0
#: Floats of feature memory every env keeps (started flag, previous y, filtered rates).
FEATURE_MEMORY = 8

# scales (the value that maps to 1): errors as the envs' error scales, rates, accelerations
ARM_ERR, ARM_VEL, ARM_ACC = 0.05, 1.0, 10.0
ROBOT_ERR, ROBOT_V, ROBOT_W = 0.05, 1.0, 2.0
CRANE_ERR, CRANE_RATE, CRANE_ACC = 0.005, 0.02, 0.5
CRANE_X0, CRANE_Z0, CRANE_L0, CRANE_SPAN = 0.15, -0.3, 0.45, 0.1


def feature_constants(preview: int, stride: int, dt: float, tau: float) -> np.ndarray:
    """``fstat`` of a feature kernel: ``P`` preview points ``stride`` samples apart and
    the gain ``beta = dt / (tau + dt)`` of the velocity filter (time constant ``tau``)."""
    return np.array([preview, stride, dt, dt / (tau + dt)], dtype=np.float64)


@njit(cache=True)
def bound(v):
    """``BOUND * tanh(v / BOUND)``: the identity near 0, within +-BOUND."""
    return BOUND * math.tanh(v / BOUND)


@njit(cache=True)
def _filter_rates(y, mem, n, dt, beta):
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
def _previous_action(a, obs, j):
    for i in range(a.shape[0]):
        obs[j] = min(max(float(a[i]), -1.0), 1.0)
        j += 1
    return j


@njit(cache=True)
def arm_features(y, table, r0, mem, a, fstat, obs, j0):
    """Arm: ``(q_d - q) / 0.05 rad`` at the P preview points, ``dq_d``, ``ddq_d``, the
    filtered velocity estimate and its error to ``dq_d``, ``sin q``, ``cos q``, the
    previous action."""
    P, stride, dt, beta = int(fstat[0]), int(fstat[1]), fstat[2], fstat[3]
    _filter_rates(y, mem, 2, dt, beta)
    j = j0
    for r in range(P):
        row = table[r0 + r * stride]
        for i in range(2):
            obs[j] = bound((row[i] - y[i]) / ARM_ERR)
            j += 1
    row = table[r0]
    for i in range(2):
        obs[j] = bound(row[2 + i] / ARM_VEL)
        obs[j + 2] = bound(row[4 + i] / ARM_ACC)
        obs[j + 4] = bound(mem[3 + i] / ARM_VEL)
        obs[j + 6] = bound((row[2 + i] - mem[3 + i]) / ARM_VEL)
        obs[j + 8] = math.sin(y[i])
        obs[j + 10] = math.cos(y[i])
        j += 1
    _previous_action(a, obs, j0 + 2 * P + 12)


def arm_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`arm_features`."""
    names = [f"e_q{i + 1}[{r}]" for r in range(preview) for i in range(2)]
    for kind in ("dq_d", "ddq_d", "dq_est", "e_dq", "sin_q", "cos_q"):
        names += [f"{kind}{i + 1}" for i in range(2)]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


@njit(cache=True)
def mobile_robot_features(y, table, r0, mem, a, fstat, obs, j0):
    """Mobile robot: at the P preview points the position error in the body frame
    ``R(-theta) (p_r - p) / 0.05 m`` and ``sin``, ``cos`` of the heading error; the
    reference's ``(v_r, omega_r)``; the filtered body-frame velocity estimate (forward,
    lateral, yaw rate); the previous action."""
    P, stride, dt, beta = int(fstat[0]), int(fstat[1]), fstat[2], fstat[3]
    _filter_rates(y, mem, 3, dt, beta)
    th = y[2]
    c, s = math.cos(th), math.sin(th)
    j = j0
    for r in range(P):
        row = table[r0 + r * stride]
        dx, dy = row[0] - y[0], row[1] - y[1]
        obs[j] = bound((c * dx + s * dy) / ROBOT_ERR)
        obs[j + 1] = bound((-s * dx + c * dy) / ROBOT_ERR)
        obs[j + 2] = math.sin(row[2] - th)
        obs[j + 3] = math.cos(row[2] - th)
        j += 4
    row = table[r0]
    obs[j] = bound(row[3] / ROBOT_V)
    obs[j + 1] = bound(row[4] / ROBOT_W)
    vx, vy = mem[4], mem[5]
    obs[j + 2] = bound((c * vx + s * vy) / ROBOT_V)
    obs[j + 3] = bound((-s * vx + c * vy) / ROBOT_V)
    obs[j + 4] = bound(mem[6] / ROBOT_W)
    _previous_action(a, obs, j + 5)


def mobile_robot_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`mobile_robot_features`."""
    names = []
    for r in range(preview):
        names += [f"e_fwd[{r}]", f"e_lat[{r}]", f"sin_e_theta[{r}]", f"cos_e_theta[{r}]"]
    names += ["v_r", "omega_r", "v_fwd_est", "v_lat_est", "omega_est"]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


@njit(cache=True)
def crane_features(y, table, r0, mem, a, fstat, obs, j0):
    """Crane (``y = (L1, L2+L3, dL1, dL2+dL3)``): the rope-length errors to the plan
    ``(L1_d - L1, L2_d + L3_d - (L2 + L3)) / 5 mm`` at the P preview points, the rate
    errors ``/ 20 mm/s``, the planned rope and load accelerations ``/ 0.5 m/s^2``, the
    planned load position and the measured lengths relative to the workspace's middle
    ``/ 0.1 m``, the previous action."""
    P, stride = int(fstat[0]), int(fstat[1])
    mem[0] = 1.0
    j = j0
    for r in range(P):
        row = table[r0 + r * stride]
        obs[j] = bound((row[2] - y[0]) / CRANE_ERR)
        obs[j + 1] = bound((row[3] + row[4] - y[1]) / CRANE_ERR)
        j += 2
    row = table[r0]
    obs[j] = bound((row[5] - y[2]) / CRANE_RATE)
    obs[j + 1] = bound((row[6] + row[7] - y[3]) / CRANE_RATE)
    obs[j + 2] = bound(row[8] / CRANE_ACC)
    obs[j + 3] = bound((row[9] + row[10]) / CRANE_ACC)
    obs[j + 4] = bound(row[11] / CRANE_ACC)
    obs[j + 5] = bound(row[12] / CRANE_ACC)
    obs[j + 6] = bound((row[0] - CRANE_X0) / CRANE_SPAN)
    obs[j + 7] = bound((row[1] - CRANE_Z0) / CRANE_SPAN)
    obs[j + 8] = bound((y[0] - CRANE_L0) / CRANE_SPAN)
    obs[j + 9] = bound((y[1] - 2.0 * CRANE_L0) / CRANE_SPAN)
    _previous_action(a, obs, j + 10)


def crane_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`crane_features`."""
    names = []
    for r in range(preview):
        names += [f"e_L1[{r}]", f"e_L23[{r}]"]
    names += ["e_dL1", "e_dL23", "ddL1_d", "ddL23_d", "ddx_d", "ddz_d", "x_d", "z_d",
              "L1", "L23"]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


def _stable() -> None:
    from nmpc_gym._numba import stable_keys
    from nmpc_gym.envs._kernels import no_features

    stable_keys(no_features, arm_features, mobile_robot_features, crane_features)


_stable()

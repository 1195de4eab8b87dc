"""The reference-relative features of the mobile robot's observation (``observation="relative"``;
what a feature kernel is: :mod:`nmpc_gym.envs.features`)."""

from __future__ import annotations

import math

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.envs.features import bound, filter_rates, previous_action

__all__ = ["mobile_robot_feature_names", "mobile_robot_features"]

# scales (the value that maps to 1)
ROBOT_ERR, ROBOT_V, ROBOT_W = 0.05, 1.0, 2.0


@njit(cache=True)
def mobile_robot_features(y, table, r0, mem, a, fstat, obs, j0):
    """Mobile robot: at the P preview points the position error in the body frame
    ``R(-theta) (p_r - p) / 0.05 m`` and ``sin``, ``cos`` of the heading error; the
    reference's ``(v_r, omega_r)``; the filtered body-frame velocity estimate (forward,
    lateral, yaw rate); the previous action."""
    P, stride, dt, beta = int(fstat[0]), int(fstat[1]), fstat[2], fstat[3]
    filter_rates(y, mem, 3, dt, beta)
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
    previous_action(a, obs, j + 5)


def mobile_robot_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`mobile_robot_features`."""
    names = []
    for r in range(preview):
        names += [f"e_fwd[{r}]", f"e_lat[{r}]", f"sin_e_theta[{r}]", f"cos_e_theta[{r}]"]
    names += ["v_r", "omega_r", "v_fwd_est", "v_lat_est", "omega_est"]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


stable_keys(mobile_robot_features)

"""The reference-relative features of the crane's observation (``observation="relative"``;
what a feature kernel is: :mod:`nmpc_gym.envs.features`)."""

from __future__ import annotations

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.envs.features import bound, previous_action

__all__ = ["crane_feature_names", "crane_features"]

# scales (the value that maps to 1)
CRANE_ERR, CRANE_RATE, CRANE_ACC = 0.005, 0.02, 0.5
CRANE_X0, CRANE_Z0, CRANE_L0, CRANE_SPAN = 0.15, -0.3, 0.45, 0.1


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
    previous_action(a, obs, j + 10)


def crane_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`crane_features`."""
    names = []
    for r in range(preview):
        names += [f"e_L1[{r}]", f"e_L23[{r}]"]
    names += ["e_dL1", "e_dL23", "ddL1_d", "ddL23_d", "ddx_d", "ddz_d", "x_d", "z_d",
              "L1", "L23"]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


stable_keys(crane_features)

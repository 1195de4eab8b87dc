"""The reference-relative features of the arm's observation (``observation="relative"``;
what a feature kernel is: :mod:`nmpc_gym.envs.features`)."""

from __future__ import annotations

import math

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.envs.features import bound, filter_rates, previous_action

__all__ = ["arm_feature_names", "arm_features"]

# scales (the value that maps to 1)
ARM_ERR, ARM_VEL, ARM_ACC = 0.05, 1.0, 10.0


@njit(cache=True)
def arm_features(y, table, r0, mem, a, fstat, obs, j0):
    """Arm: ``(q_d - q) / 0.05 rad`` at the P preview points, ``dq_d``, ``ddq_d``, the
    filtered velocity estimate and its error to ``dq_d``, ``sin q``, ``cos q``, the
    previous action."""
    P, stride, dt, beta = int(fstat[0]), int(fstat[1]), fstat[2], fstat[3]
    filter_rates(y, mem, 2, dt, beta)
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
    previous_action(a, obs, j0 + 2 * P + 12)


def arm_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`arm_features`."""
    names = [f"e_q{i + 1}[{r}]" for r in range(preview) for i in range(2)]
    for kind in ("dq_d", "ddq_d", "dq_est", "e_dq", "sin_q", "cos_q"):
        names += [f"{kind}{i + 1}" for i in range(2)]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


stable_keys(arm_features)

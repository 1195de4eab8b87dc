"""What keeps the crane safe (:mod:`nmpc_gym.plants.crane.model`): the holding input of
the plant description's safe action, and the excess of the pushing-rope constraint that
the reports count."""

from __future__ import annotations

import numpy as np

from nmpc_gym.plants.crane.kinematics import crane_has_rope_geometry
from nmpc_gym.plants.crane.params import CRANE_LIMITS, CraneParams

__all__ = ["CRANE_HOLD_GAINS"]


#: Gains of the crane's holding safe action on the winch coordinates ``l = (L1, L2 + L3)``:
#: stiffness [N*m/m] and damping [N*m*s/m] (those of the ``flatness-pd`` baseline).
CRANE_HOLD_GAINS = (2.5, 0.25)


def _crane_safe_input(params: CraneParams, x, x_hold=None) -> np.ndarray:
    """Hold the ropes where holding began: the winch torques of the static rope tensions
    of the current configuration plus PD feedback of the winch coordinates
    ``l = (L1, L2 + L3)`` towards ``x_hold``'s (a positive torque reels in, so a rope
    longer than held gets more torque), within the torque limits. Against a constant
    input disturbance ``d`` the ropes settle ``d / K_p`` from the held lengths (0.6 mm
    for the largest default offset)."""
    from nmpc_gym.plants.crane.model import CraneModel  # the facade, which imports this module

    x = np.asarray(x, dtype=np.float64)
    xh = x if x_hold is None else np.asarray(x_hold, dtype=np.float64)
    if not (np.isfinite(x).all() and np.isfinite(xh).all()
            and crane_has_rope_geometry(float(x[0]), float(x[1]), params.as_array())):
        raise ValueError(f"no crane holding input without a rope geometry: x = {x!r}, "
                         f"x_hold = {xh!r} (need 0 < L1, L2 spanning the triangle A-P-B)")
    kp, kd = CRANE_HOLD_GAINS
    u = np.asarray(CraneModel(params).static_input(x), dtype=np.float64)
    u[0] += kp * (x[0] - xh[0]) + kd * x[3]
    u[1] += kp * ((x[1] + x[2]) - (xh[1] + xh[2])) + kd * (x[4] + x[5])
    return np.clip(u, CRANE_LIMITS[0], CRANE_LIMITS[1])


def _crane_constraint_excess(params: CraneParams, states, errors) -> np.ndarray:
    """Per-step excess of the pushing-rope margin over 0.98 (<= 0: satisfied)."""
    states = np.atleast_2d(states)
    return (states[:, 0] ** 2 + states[:, 1] ** 2) / params.l**2 - 0.98

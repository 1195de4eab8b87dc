"""The one mapping between normalised actions in [-1, 1] and physical inputs.

Every environment and every policy of nmpc_gym converts with these two functions, so a
policy that computes a physical input ``u`` (NMPC, the classical baselines) and an RL
agent that outputs an action ``a`` meet the plant through the same affine map::

    u = u_low + (a + 1) / 2 * (u_high - u_low)

``a = -1`` is the lower input limit, ``a = +1`` the upper one, ``a = 0`` their midpoint.
Both functions broadcast over leading (batch) dimensions and return float64.
"""

from __future__ import annotations

import numpy as np

__all__ = ["action_to_input", "input_to_action"]


#: Limit pairs already checked (their bytes), so a policy that converts every step pays the
#: checks once; bounded, cleared when full.
_CHECKED: set[bytes] = set()
_CHECKED_MAX = 256


def _limits(u_low, u_high) -> tuple[np.ndarray, np.ndarray]:
    low = np.asarray(u_low, dtype=np.float64)
    high = np.asarray(u_high, dtype=np.float64)
    key = low.tobytes() + b"|" + high.tobytes() + repr(low.shape).encode()
    if key in _CHECKED and low.shape == high.shape:
        return low, high
    if low.shape != high.shape:
        raise ValueError(f"u_low has shape {low.shape} but u_high has shape {high.shape}")
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError("input limits must be finite")
    if np.any(high <= low):
        raise ValueError(f"every u_high must exceed u_low, got u_low={low}, u_high={high}")
    if len(_CHECKED) >= _CHECKED_MAX:
        _CHECKED.clear()
    _CHECKED.add(key)
    return low, high


def action_to_input(action, u_low, u_high) -> np.ndarray:
    """Map a normalised action in [-1, 1] to the physical input (no clipping)."""
    low, high = _limits(u_low, u_high)
    a = np.asarray(action, dtype=np.float64)
    return low + 0.5 * (a + 1.0) * (high - low)


def input_to_action(u, u_low, u_high) -> np.ndarray:
    """Map a physical input to the normalised action (inverse of :func:`action_to_input`)."""
    low, high = _limits(u_low, u_high)
    return 2.0 * (np.asarray(u, dtype=np.float64) - low) / (high - low) - 1.0

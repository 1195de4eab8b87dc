"""Random draws of the env resets and the random references."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["uniform"]


def uniform(rng: np.random.Generator, low: Sequence[float], high: Sequence[float]) -> np.ndarray:
    """``rng.uniform(low, high)`` for bounds given per entry, as one draw of
    ``rng.random(n)``: numpy's uniform is ``low + (high - low) * u`` of the same
    ``u = rng.random()``, in that order, so the values are the ones of one scalar-bound
    ``rng.uniform(lo, hi)`` call per entry (``tests/envs/test_disturbance.py`` compares
    them); numpy's broadcasting of array bounds costs about 35 us a call, a large part of
    an env reset."""
    lo = np.asarray(low, dtype=np.float64)
    return lo + (np.asarray(high, dtype=np.float64) - lo) * rng.random(lo.shape[0])

"""Random draws of the env resets."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["uniform"]


def uniform(rng: np.random.Generator, low: Sequence[float], high: Sequence[float]) -> np.ndarray:
    """``rng.uniform(low, high)`` for bounds given per entry: the same values, drawn in the
    same order by the same C code, as one scalar-bound call per entry (numpy's broadcasting
    of array bounds costs about 35 us a call, a large part of an env reset)."""
    return np.array([rng.uniform(lo, hi) for lo, hi in zip(low, high)])

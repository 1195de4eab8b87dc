"""Small figures shared by the real-time processes."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["percentiles_ms"]


def percentiles_ms(values_s: Iterable[float]) -> dict[str, float | None]:
    """``p50``, ``p99`` and ``max`` of durations given in seconds, in milliseconds.

    Parameters
    ----------
    values_s : iterable of float
        Durations [s]; non-finite ones are ignored.

    Returns
    -------
    dict
        ``{"n": count, "p50": ..., "p99": ..., "max": ...}`` [ms]; the figures are
        ``None`` when there is no value.
    """
    v = np.asarray([x for x in values_s if x is not None and math.isfinite(x)],
                   dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50) * 1e3),
        "p99": float(np.percentile(v, 99) * 1e3),
        "max": float(v.max() * 1e3),
    }

"""Input checks shared by the model classes and the environments."""

from __future__ import annotations

import numpy as np


def as_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector of length ``size``, else a clear error."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged or exotic input
        raise TypeError(f"{name} must be array-like of {size} numbers: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real, got complex dtype {arr.dtype}")
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def check_positive(obj, *names: str) -> None:
    """Raise ``ValueError`` unless every named attribute of ``obj`` is finite and > 0."""
    for name in names:
        v = getattr(obj, name)
        if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool):
            raise TypeError(f"{type(obj).__name__}.{name} must be a number, got {v!r}")
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be finite and > 0, got {v}")

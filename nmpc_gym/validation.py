"""The one way nmpc_gym checks arguments at its public boundary.

Every check raises ``TypeError`` when a value has the wrong kind (a string, a bool where a
number is meant, a float where an int is meant, a ragged array) and ``ValueError`` when it
has the right kind but a forbidden value (out of range, not finite, wrong shape), with a
message that names the argument, what was given and what is allowed. They return the
value in its canonical type (``float``, ``int``, ``bool``, float64 array), so a checked
value is checked once and then used.

``bool`` is never accepted as a number and numbers are never accepted as ``bool``
(``horizon=True`` and ``friction=1`` are mistakes); numpy scalars are accepted as numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from numbers import Integral, Real

import numpy as np

__all__ = [
    "check_bool",
    "check_choice",
    "check_int",
    "check_number",
    "check_numbers",
    "check_vector",
]


def _is_number(value) -> bool:
    return isinstance(value, Real) and not isinstance(value, (bool, np.bool_))


def check_bool(name: str, value) -> bool:
    """``value`` as a ``bool``; only ``True``/``False`` (numpy's too) are accepted."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def check_number(
    name: str,
    value,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: bool = False,
    finite: bool = True,
    why: str = "",
) -> float:
    """``value`` as a finite ``float`` in ``[minimum, maximum]`` (``(minimum, ...`` with
    ``exclusive_minimum``); ``why`` (e.g. ``" (the episode's 400 samples)"``) follows the
    bound in the message of a value out of range."""
    if not _is_number(value):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:  # an int beyond the float range
        bound = "finite" if maximum is None else f"<= {maximum:g}{why}"
        raise ValueError(f"{name} must be {bound}, got an int of "
                         f"{len(str(abs(int(value))))} digits") from None
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise ValueError(f"{name} must be {'finite' if finite else 'a number'}, got {v}")
    if minimum is not None:
        if exclusive_minimum and not v > minimum:
            raise ValueError(f"{name} must be > {minimum:g}{why}, got {v:g}")
        if not exclusive_minimum and not v >= minimum:
            raise ValueError(f"{name} must be >= {minimum:g}{why}, got {v:g}")
    if maximum is not None and not v <= maximum:
        raise ValueError(f"{name} must be <= {maximum:g}{why}, got {v:g}")
    return v


def check_int(name: str, value, *, minimum: int | None = None,
              maximum: int | None = None, why: str = "") -> int:
    """``value`` as an ``int`` in ``[minimum, maximum]`` (floats, even integral ones, and
    bools are rejected); ``why`` follows the bound in the message of a value out of
    range."""
    if not isinstance(value, Integral) or isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be an int, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be >= {minimum}{why}, got {_int_text(v)}")
    if maximum is not None and v > maximum:
        raise ValueError(f"{name} must be <= {maximum}{why}, got {_int_text(v)}")
    return v


def _int_text(v: int) -> str:
    """``v`` for a message (an int of hundreds of digits by its length)."""
    digits = len(str(abs(v)))
    return str(v) if digits <= 30 else f"an int of {digits} digits"


def check_choice(name: str, value, choices: Iterable[str]) -> str:
    """``value`` if it is one of the strings ``choices``."""
    choices = tuple(choices)
    if not isinstance(value, str):
        raise TypeError(f"{name} must be one of {list(choices)}, got {value!r}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def check_vector(name: str, value, size: int | None = None, *, minimum: float | None = None,
                 exclusive_minimum: bool = False, finite: bool = True) -> np.ndarray:
    """``value`` as a finite (``finite=False``: not NaN), C-contiguous float64 vector (of
    length ``size``)."""
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a sequence of numbers, got {value!r}")
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged or exotic input
        raise TypeError(f"{name} must be a sequence of numbers: {exc}") from None
    if arr.dtype == object or arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.number):
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real, got dtype {arr.dtype}")
    if arr.ndim != 1 or (size is not None and arr.shape != (size,)):
        want = f"({size},)" if size is not None else "(n,)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr) if finite else ~np.isnan(arr)):
        raise ValueError(f"{name} must be {'finite' if finite else 'numbers'}, got {arr}")
    if minimum is not None:
        bad = arr <= minimum if exclusive_minimum else arr < minimum
        if np.any(bad):
            op = ">" if exclusive_minimum else ">="
            raise ValueError(f"{name} must be {op} {minimum:g} everywhere, got {arr}")
    return arr


def check_numbers(name: str, value, size: int | None = None, *,
                  minimum: float | None = None, exclusive_minimum: bool = False,
                  finite: bool = True) -> tuple[float, ...]:
    """:func:`check_vector` as a tuple of floats (for frozen dataclass fields); a single
    number is taken as a vector of one."""
    if _is_number(value):
        value = (value,)
    if type(value) in (tuple, list) and all(isinstance(v, float) or type(v) is int
                                            for v in value):
        # the common case (dataclass fields given as Python numbers), checked cheaply
        try:
            vals = tuple(float(v) for v in value)
        except OverflowError:  # an int beyond the float range
            raise ValueError(f"{name} must be finite, got an int beyond the float range")\
                from None
        if size is not None and len(vals) != size:
            raise ValueError(f"{name} must have shape ({size},), got ({len(vals)},)")
        for v in vals:
            if math.isnan(v) or (finite and not math.isfinite(v)):
                raise ValueError(f"{name} must be {'finite' if finite else 'numbers'}, "
                                 f"got {vals}")
            if minimum is not None and (v <= minimum if exclusive_minimum else v < minimum):
                op = ">" if exclusive_minimum else ">="
                raise ValueError(f"{name} must be {op} {minimum:g} everywhere, got {vals}")
        return vals
    return tuple(float(v) for v in check_vector(
        name, value, size, minimum=minimum, exclusive_minimum=exclusive_minimum,
        finite=finite))

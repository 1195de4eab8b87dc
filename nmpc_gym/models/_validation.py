"""Input checks of the model classes (thin names over :mod:`nmpc_gym.validation`)."""

from __future__ import annotations

import numpy as np

from nmpc_gym.validation import check_number, check_vector


def as_vector(name: str, value, size: int) -> np.ndarray:
    """``value`` as a finite float64 vector of length ``size``, else a clear error."""
    return check_vector(name, value, size)


def check_positive(obj, *names: str) -> None:
    """Every named field of the frozen dataclass ``obj`` as a finite float > 0 (stored
    back as ``float``); ``TypeError`` for non-numbers (strings, bools), ``ValueError``
    for values <= 0 or not finite."""
    for name in names:
        v = check_number(f"{type(obj).__name__}.{name}", getattr(obj, name), minimum=0.0,
                         exclusive_minimum=True)
        object.__setattr__(obj, name, v)


def astuple_fast(obj) -> tuple:
    """The field values of a flat frozen dataclass, in field order (``dataclasses.astuple``
    without its recursive deep copy, for the params' ``as_array`` on hot paths such as
    env resets), computed once per instance: a frozen instance's fields do not change
    after its ``__post_init__``."""
    cached = obj.__dict__.get("_astuple")
    if cached is not None:
        return cached
    names = type(obj).__dict__.get("_field_names")
    if names is None:
        from dataclasses import fields

        names = tuple(f.name for f in fields(obj))
        type.__setattr__(type(obj), "_field_names", names)
    values = tuple(getattr(obj, n) for n in names)
    object.__setattr__(obj, "_astuple", values)
    return values

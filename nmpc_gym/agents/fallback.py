"""What a policy applies where its own control law gives no input.

Every shipped policy gives a finite action inside the action space for every finite
observation of the right shape. Where its law cannot be evaluated there (a crane
measurement or reference without a rope geometry, an overflow, a failed solve), it applies
a fallback and records why in ``last_fallback`` (one entry per env of the batch: ``None``
where the law's own input was applied, else ``"<what was applied>: <why>"``). The
fallback of last resort is :func:`safe_fallback`: the plant description's safe input
(:attr:`~nmpc_gym.plants.parts.Safety.safe_input`, the input that holds the plant) at
the first candidate state where it is defined, else the middle of the input range.

Only the numerical errors of :data:`NUMERICAL_ERRORS` lead to a fallback: any other
exception is a bug and propagates.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = ["NUMERICAL_ERRORS", "RAISE", "planned_state", "safe_fallback",
           "state_from_measurement"]

#: Errors of a control law's arithmetic on finite but meaningless numbers (a division by a
#: zero rope length in compiled code, an overflow under ``np.errstate(**RAISE)``)
NUMERICAL_ERRORS = (ZeroDivisionError, FloatingPointError, OverflowError)
#: ``np.errstate`` arguments under which numpy's overflow, division by zero and invalid
#: operations raise ``FloatingPointError`` (underflow stays silent: it is harmless)
RAISE = {"over": "raise", "divide": "raise", "invalid": "raise"}


def planned_state(spec, columns: Sequence[str], row: np.ndarray) -> np.ndarray:
    """The state the reference ``row`` (one preview row, its ``columns``) plans: the
    states that have a column, zeros for the others."""
    x = np.zeros(spec.nx)
    for i, name in enumerate(spec.state_names):
        if name in columns:
            x[i] = row[columns.index(name)]
    return x


def state_from_measurement(spec, params, columns: Sequence[str], y: np.ndarray,
                           row: np.ndarray) -> np.ndarray | None:
    """A state consistent with the measurement ``y`` (the spec's ``estimate_state``, the
    unmeasured parts from the planned state of ``row``), or ``None`` where ``y`` admits
    none."""
    guess = (np.array([row[columns.index(c)] for c in spec.estimation.guess_columns])
             if spec.estimation.guess_columns else None)
    try:
        with np.errstate(**RAISE):
            x = np.asarray(spec.estimation.estimate_state(params, y, guess), dtype=np.float64)
    except (ValueError, *NUMERICAL_ERRORS):
        return None
    return x if x.shape == (spec.nx,) and np.isfinite(x).all() else None


def safe_fallback(spec, params, states: Iterable[np.ndarray | None], u_low: np.ndarray,
                  u_high: np.ndarray) -> tuple[np.ndarray, str]:
    """``(input, what)``: the spec's safe input at the first of ``states`` where it is
    defined and finite (``what = "safe_input"``), clipped to ``[u_low, u_high]``; else the
    middle of the input range (``what = "input_range_middle"``)."""
    for x in states:
        if x is None or not np.isfinite(x).all():
            continue
        try:
            with np.errstate(**RAISE):
                u = np.asarray(spec.safety.safe_input(params, np.asarray(x, dtype=np.float64)),
                               dtype=np.float64)
        except (ValueError, *NUMERICAL_ERRORS):
            continue
        if u.shape == (spec.nu,) and np.isfinite(u).all():
            return np.clip(u, u_low, u_high), "safe_input"
    return 0.5 * (np.asarray(u_low, np.float64) + np.asarray(u_high, np.float64)), \
        "input_range_middle"

"""Predefined periodic joint path of the arm (Section 2: "the robot repeats a predefined
path", so q_d, dq_d and ddq_d are known over any prediction horizon).

Each joint follows two harmonics of the base period ``T_p``::

    q_dj(t) = c_j + a_j sin(w t + phi_j) + b_j sin(2 w t + psi_j),   w = 2 pi / T_p

which is smooth (C-infinity), periodic, and gives its derivatives exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nmpc_gym._numba import bind
from nmpc_gym.validation import check_numbers

__all__ = ["ArmPath"]


@njit(cache=True)
def _path_rows(t, coef, w, w2):
    """Rows (q_d, dq_d, ddq_d) at the times ``t``; ``coef`` holds (c, a, b, phi, psi) per
    joint as rows, ``w2 = w**2`` (Python's ``pow``, not always ``w * w``). The operations
    of the numpy formulas in the same order, so the rows are the ones numpy computes (env
    resets sample a table per episode; numpy's dozen array operations on it cost more than
    the episode's first steps)."""
    n = t.shape[0]
    out = np.empty((n, 6))
    for k in range(n):
        for j in range(2):
            c, a, b, phi, psi = coef[0, j], coef[1, j], coef[2, j], coef[3, j], coef[4, j]
            ph1 = w * t[k] + phi
            ph2 = 2.0 * w * t[k] + psi
            s1, s2 = np.sin(ph1), np.sin(ph2)
            out[k, j] = c + a * s1 + b * s2
            out[k, 2 + j] = a * w * np.cos(ph1) + 2.0 * b * w * np.cos(ph2)
            out[k, 4 + j] = -a * w2 * s1 - 4.0 * b * w2 * s2
    return out


#: :func:`_path_rows` bound to its one signature (on first use, see ``ArmPath.sample``).
_rows = None


def _pair(name: str, value) -> tuple[float, float]:
    a, b = check_numbers(f"{name} (one per joint)", value, 2)
    return (a, b)


@dataclass(frozen=True)
class ArmPath:
    """Periodic joint-space reference; defaults give a swing of about +-0.8 rad."""

    center: tuple[float, float] = (-0.6, 0.9)
    """c: mean joint angles [rad]."""
    amplitude: tuple[float, float] = (0.5, 0.6)
    """a: amplitudes of the first harmonic [rad]."""
    amplitude2: tuple[float, float] = (0.15, 0.2)
    """b: amplitudes of the second harmonic [rad]."""
    phase: tuple[float, float] = (0.0, 1.5707963267948966)
    """phi: phases of the first harmonic [rad]."""
    phase2: tuple[float, float] = (0.0, 0.0)
    """psi: phases of the second harmonic [rad]."""
    period: float = 4.0
    """T_p: period of the path [s]."""

    columns = ("q1", "q2", "dq1", "dq2", "ddq1", "ddq2")
    tracking_columns = (0, 1)

    def __post_init__(self):
        for name in ("center", "amplitude", "amplitude2", "phase", "phase2"):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        if not (np.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be finite and > 0, got {self.period}")
        self._cache_arrays()

    def _cache_arrays(self, coef: np.ndarray | None = None) -> None:
        """The coefficients as one (5, 2) array (``coef`` when given), ``w`` and
        ``w**2``, once (``sample`` runs at every env reset)."""
        if coef is None:
            coef = np.array([self.center, self.amplitude, self.amplitude2, self.phase,
                             self.phase2], dtype=np.float64)
        w = 2.0 * np.pi / self.period
        object.__setattr__(self, "_coef", coef)
        object.__setattr__(self, "_w", w)
        object.__setattr__(self, "_w2", w**2)

    def sample(self, t) -> np.ndarray:
        """Reference rows (q_d, dq_d, ddq_d) at times ``t``, shape (len(t), 6)."""
        if not (type(t) is np.ndarray and t.dtype == np.float64 and t.ndim == 1
                and t.flags.c_contiguous):  # else the times as such an array
            t = np.atleast_1d(np.asarray(t, dtype=np.float64))
            if t.ndim != 1:
                raise ValueError(
                    f"t must be a number or a 1-D array of times, got shape {t.shape}")
            t = np.ascontiguousarray(t)
        global _rows
        if _rows is None:  # the compiled rows without numba's per-call dispatch
            _rows = bind(_path_rows, t, self._coef, self._w, self._w2, label="arm")
        return _rows(t, self._coef, self._w, self._w2)

    @classmethod
    def random(cls, rng: np.random.Generator) -> ArmPath:
        """A path with random phases and amplitudes scaled in [0.7, 1.3] (same centre)."""
        base = _DEFAULT_PATH
        # the draws of rng.uniform(0.7, 1.3, size=2), then twice rng.uniform(-pi, pi,
        # size=2), in one call
        # (numpy's uniform: low + (high - low) * u, the span computed once)
        u = _RANDOM_LOW + _RANDOM_SPAN * rng.random(6)
        coef = np.empty((5, 2))
        coef[0] = base._coef[0]
        coef[1:3] = base._coef[1:3] * u[0:2]
        coef[3:5] = u[2:6].reshape(2, 2)
        c = coef.tolist()
        # finite by construction: the checks of __init__ are not needed (env resets); the
        # period is the default path's, and so are w and w**2
        path = object.__new__(cls)
        path.__dict__.update(
            center=base.center, amplitude=tuple(c[1]), amplitude2=tuple(c[2]),
            phase=tuple(c[3]), phase2=tuple(c[4]), period=base.period, _coef=coef,
            _w=base._w, _w2=base._w2)
        return path


#: Bounds of :meth:`ArmPath.random`'s draws: the amplitude scale (2), the phases (2, 2).
_RANDOM_LOW = np.array([0.7, 0.7, -np.pi, -np.pi, -np.pi, -np.pi])
_RANDOM_HIGH = np.array([1.3, 1.3, np.pi, np.pi, np.pi, np.pi])
_RANDOM_SPAN = _RANDOM_HIGH - _RANDOM_LOW
_RANDOM_LOW.setflags(write=False)
_RANDOM_SPAN.setflags(write=False)
_RANDOM_HIGH.setflags(write=False)
#: The default path (the base of :meth:`ArmPath.random`).
_DEFAULT_PATH = ArmPath()

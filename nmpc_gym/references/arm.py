"""Predefined periodic joint path of the arm (Section 2: "the robot repeats a predefined
path", so q_d, dq_d and ddq_d are known over any prediction horizon).

Each joint follows two harmonics of the base period ``T_p``::

    q_dj(t) = c_j + a_j sin(w t + phi_j) + b_j sin(2 w t + psi_j),   w = 2 pi / T_p

which is smooth (C-infinity), periodic, and gives its derivatives exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmpc_gym.validation import check_numbers

__all__ = ["ArmPath"]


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

    def _cache_arrays(self) -> None:
        """The coefficients as arrays, once (``sample`` runs at every env reset)."""
        object.__setattr__(self, "_arrays", tuple(
            np.array(getattr(self, n)) for n in ("center", "amplitude", "amplitude2",
                                                 "phase", "phase2")))

    def sample(self, t) -> np.ndarray:
        """Reference rows (q_d, dq_d, ddq_d) at times ``t``, shape (len(t), 6)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))[:, None]
        w = 2.0 * np.pi / self.period
        c, a, b, phase, phase2 = self._arrays
        ph1 = w * t + phase
        ph2 = 2.0 * w * t + phase2
        s1, s2 = np.sin(ph1), np.sin(ph2)  # each once (the same values twice)
        q = c + a * s1 + b * s2
        dq = a * w * np.cos(ph1) + 2.0 * b * w * np.cos(ph2)
        ddq = -a * w**2 * s1 - 4.0 * b * w**2 * s2
        return np.concatenate([q, dq, ddq], axis=1)

    @classmethod
    def random(cls, rng: np.random.Generator) -> ArmPath:
        """A path with random phases and amplitudes scaled in [0.7, 1.3] (same centre)."""
        base = _DEFAULT_PATH
        scale = rng.uniform(0.7, 1.3, size=2)
        values = {
            "center": base.center,
            "amplitude": tuple(float(v) for v in scale * np.array(base.amplitude)),
            "amplitude2": tuple(float(v) for v in scale * np.array(base.amplitude2)),
            "phase": tuple(float(v) for v in rng.uniform(-np.pi, np.pi, size=2)),
            "phase2": tuple(float(v) for v in rng.uniform(-np.pi, np.pi, size=2)),
            "period": base.period,
        }
        # finite by construction: the checks of __init__ are not needed (env resets)
        path = object.__new__(cls)
        for name, value in values.items():
            object.__setattr__(path, name, value)
        path._cache_arrays()
        return path


#: The default path (the base of :meth:`ArmPath.random`).
_DEFAULT_PATH = ArmPath()

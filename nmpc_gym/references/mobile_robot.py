"""Reference mobile robot (Section 4): the high-level controller drives a virtual robot

    dx_r = v_r cos(theta_r),  dy_r = v_r sin(theta_r),  dtheta_r = omega_r

with a smooth speed profile, and the real robot has to follow it::

    v_r(t)     = v0 + a_v sin(w_v t + phi_v)
    omega_r(t) = a_w sin(w_w t + phi_w)

theta_r has a closed form; (x_r, y_r) are integrals of functions of time only, computed
by 8-point Gauss-Legendre quadrature on 0.1 s panels (error far below 1e-9 m), so the
reference is exact for any practical purpose and cheap to sample at any time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ReferenceRobot"]

_PANEL = 0.1
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class ReferenceRobot:
    """The reference robot's start pose and (v_r, omega_r) profile (SI units)."""

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(x_r, y_r, theta_r) at t = 0 [m, m, rad]."""
    v0: float = 0.5
    """Mean speed [m/s] (the paper: speed in the order of 0.5 m/s)."""
    a_v: float = 0.15
    """Speed amplitude [m/s]."""
    w_v: float = 0.6
    """Speed modulation frequency [rad/s]."""
    phi_v: float = 0.0
    """Speed modulation phase [rad]."""
    a_w: float = 0.6
    """Turn-rate amplitude [rad/s]."""
    w_w: float = 0.35
    """Turn-rate frequency [rad/s]."""
    phi_w: float = 0.0
    """Turn-rate phase [rad]."""
    _knots: list = field(default_factory=list, init=False, repr=False, compare=False)

    columns = ("x", "y", "theta", "v", "omega")
    tracking_columns = (0, 1)

    def __post_init__(self):
        start = np.asarray(self.start, dtype=np.float64)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start must be a finite pose (x, y, theta), got {self.start!r}")
        object.__setattr__(self, "start", tuple(float(s) for s in start))
        for name in ("v0", "a_v", "w_v", "phi_v", "a_w", "w_w", "phi_w"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if self.w_v <= 0 or self.w_w <= 0:
            raise ValueError("w_v and w_w must be > 0")
        self._knots.append(np.array([start[:2]]))

    def speeds(self, t) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        v = self.v0 + self.a_v * np.sin(self.w_v * t + self.phi_v)
        w = self.a_w * np.sin(self.w_w * t + self.phi_w)
        return v, w

    def heading(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return self.start[2] - self.a_w / self.w_w * (
            np.cos(self.w_w * t + self.phi_w) - np.cos(self.phi_w)
        )

    def _velocity(self, t: np.ndarray) -> np.ndarray:
        v, _ = self.speeds(t)
        th = self.heading(t)
        return np.stack([v * np.cos(th), v * np.sin(th)], axis=-1)

    def _integral(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """Integral of the velocity from t0 to t1 (elementwise), Gauss-Legendre."""
        half = 0.5 * (t1 - t0)[:, None]
        mid = 0.5 * (t1 + t0)[:, None]
        nodes = mid + half * _GL_NODES
        return (self._velocity(nodes) * _GL_WEIGHTS[None, :, None]).sum(axis=1) * half

    def _positions_at_knots(self, n: int) -> np.ndarray:
        knots = np.concatenate(self._knots)
        if knots.shape[0] < n:
            m = max(n, 2 * knots.shape[0]) - knots.shape[0]
            k0 = knots.shape[0] - 1
            t0 = (k0 + np.arange(m)) * _PANEL
            steps = np.cumsum(self._integral(t0, t0 + _PANEL), axis=0)
            self._knots[:] = [knots, knots[-1] + steps]
            knots = np.concatenate(self._knots)
        return knots

    def sample(self, t) -> np.ndarray:
        """Rows (x_r, y_r, theta_r, v_r, omega_r) at times ``t``, shape (len(t), 5)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.size and (t.min() < 0 or not np.all(np.isfinite(t))):
            raise ValueError("the reference robot is defined for finite t >= 0 only")
        k = np.floor(t / _PANEL).astype(np.int64)
        knots = self._positions_at_knots(int(k.max()) + 1 if t.size else 1)
        xy = knots[k] + self._integral(k * _PANEL, t)
        v, w = self.speeds(t)
        return np.column_stack([xy, self.heading(t), v, w])

    @classmethod
    def random(cls, rng: np.random.Generator) -> ReferenceRobot:
        """Random phases, frequencies and amplitudes within +-30 % of the defaults."""
        base = cls.__dataclass_fields__
        s = rng.uniform(0.7, 1.3, size=4)
        return cls(
            start=(0.0, 0.0, float(rng.uniform(-np.pi, np.pi))),
            v0=base["v0"].default,
            a_v=base["a_v"].default * s[0],
            w_v=base["w_v"].default * s[1],
            phi_v=float(rng.uniform(-np.pi, np.pi)),
            a_w=base["a_w"].default * s[2],
            w_w=base["w_w"].default * s[3],
            phi_w=float(rng.uniform(-np.pi, np.pi)),
        )

"""Reference mobile robot (Section 4): the high-level controller drives a virtual robot

    dx_r = v_r cos(theta_r),  dy_r = v_r sin(theta_r),  dtheta_r = omega_r

with a smooth speed profile, and the real robot has to follow it::

    v_r(t)     = v0 + a_v sin(w_v t + phi_v)
    omega_r(t) = a_w sin(w_w t + phi_w)

theta_r has a closed form; (x_r, y_r) are integrals of functions of time only, computed
by 8-point Gauss-Legendre quadrature on 0.1 s panels (error far below 1e-9 m), so the
reference is exact for any practical purpose and cheap to sample at any time (compiled:
:func:`sample_rows` and :func:`panel_steps`; the positions at the panel knots are kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

__all__ = ["ReferenceRobot", "panel_steps", "sample_rows"]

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
        self._knots.append(np.array([start[:2]]))  # positions at t = 0, 0.1 s, ...

    @property
    def _profile(self) -> tuple:
        """The compiled kernels' constants: (x0, y0, theta0, v0, a_v, w_v, phi_v, a_w,
        w_w, phi_w)."""
        return (*self.start, self.v0, self.a_v, self.w_v, self.phi_v, self.a_w, self.w_w,
                self.phi_w)

    def _positions_at_knots(self, n: int) -> np.ndarray:
        knots = self._knots[0]
        if knots.shape[0] < n:
            m = max(n, 2 * knots.shape[0]) - knots.shape[0]
            grown = np.empty((knots.shape[0] + m, 2))
            grown[: knots.shape[0]] = knots
            panel_steps(self._profile, knots.shape[0] - 1, grown)
            self._knots[0] = knots = grown
        return knots

    def sample(self, t) -> np.ndarray:
        """Rows (x_r, y_r, theta_r, v_r, omega_r) at times ``t``, shape (len(t), 5)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if t.ndim != 1:
            t = t.ravel()
        if t.size and (t.min() < 0 or not np.all(np.isfinite(t))):
            raise ValueError("the reference robot is defined for finite t >= 0 only")
        t = np.ascontiguousarray(t)
        n_knots = int(math.floor(t.max() / _PANEL)) + 1 if t.size else 1
        out = np.empty((t.shape[0], 5))
        sample_rows(self._profile, self._positions_at_knots(n_knots), t, out)
        return out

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


@njit(cache=True)
def _speed_heading(prof, t):
    """``(v_r, theta_r)`` at time ``t`` (the module docstring's profile and closed-form
    heading; ``prof`` as ``ReferenceRobot._profile``)."""
    theta0, v0, a_v, w_v, phi_v = prof[2], prof[3], prof[4], prof[5], prof[6]
    a_w, w_w, phi_w = prof[7], prof[8], prof[9]
    v = v0 + a_v * math.sin(w_v * t + phi_v)
    th = theta0 - a_w / w_w * (math.cos(w_w * t + phi_w) - math.cos(phi_w))
    return v, th


@njit(cache=True)
def _velocity_integral(prof, t0, t1, out):
    """``out[:] = `` the integral of the reference robot's velocity (dx_r, dy_r) from
    ``t0`` to ``t1``, 8-point Gauss-Legendre (the weighted sum in node order, then times
    the half width)."""
    half = 0.5 * (t1 - t0)
    mid = 0.5 * (t1 + t0)
    sx = 0.0
    sy = 0.0
    for j in range(8):
        v, th = _speed_heading(prof, mid + half * _GL_NODES[j])
        if j == 0:
            sx = v * math.cos(th) * _GL_WEIGHTS[j]
            sy = v * math.sin(th) * _GL_WEIGHTS[j]
        else:
            sx += v * math.cos(th) * _GL_WEIGHTS[j]
            sy += v * math.sin(th) * _GL_WEIGHTS[j]
    out[0] = sx * half
    out[1] = sy * half


@njit(cache=True)
def panel_steps(prof, k0, knots):
    """Fill ``knots[k0 + 1:]`` (positions at t = k * 0.1 s) from ``knots[k0]`` panel by
    panel (the running sum of the panels' integrals, added to ``knots[k0]``)."""
    step = np.empty(2)
    cx = 0.0
    cy = 0.0
    for i in range(knots.shape[0] - k0 - 1):
        t0 = (k0 + i) * _PANEL
        _velocity_integral(prof, t0, t0 + _PANEL, step)
        if i == 0:
            cx, cy = step[0], step[1]
        else:
            cx += step[0]
            cy += step[1]
        knots[k0 + 1 + i, 0] = knots[k0, 0] + cx
        knots[k0 + 1 + i, 1] = knots[k0, 1] + cy


@njit(cache=True)
def sample_rows(prof, knots, t, out):
    """``out[i] = (x_r, y_r, theta_r, v_r, omega_r)`` at ``t[i]`` (``knots`` must reach
    the panel of every ``t[i]``)."""
    a_w, w_w, phi_w = prof[7], prof[8], prof[9]
    step = np.empty(2)
    for i in range(t.shape[0]):
        ti = t[i]
        k = int(math.floor(ti / _PANEL))
        _velocity_integral(prof, k * _PANEL, ti, step)
        v, th = _speed_heading(prof, ti)
        out[i, 0] = knots[k, 0] + step[0]
        out[i, 1] = knots[k, 1] + step[1]
        out[i, 2] = th
        out[i, 3] = v
        out[i, 4] = a_w * math.sin(w_w * ti + phi_w)

"""Linear-in-parameters friction of eq. (17)-(18) of the paper.

For one joint (or winch, or drive) with velocity ``v`` the friction torque is::

    h(v) = mu(v) * theta_P . xi_P(v) + (1 - mu(v)) * theta_N . xi_N(v)         (17)
         = theta_F . xi_F(v)                                                    (18)

with ``mu(v) = 1`` for ``v >= 0`` and 0 otherwise, and Coulomb + viscous + Stribeck
regressors for the two velocity regimes::

    xi_P(v) = ( 1, v,  s(v))     theta_P = (F_c+, F_v+, F_s+)
    xi_N(v) = (-1, v, -s(v))     theta_N = (F_c-, F_v-, F_s-)
    s(v)    = exp(-|v / v_s| ** delta)

so that with positive parameters the friction always opposes the motion. The compact
vectors of eq. (18) are ``theta_F = (theta_N, theta_P)`` and
``xi_F = ((1 - mu) xi_N, mu xi_P)`` (six entries per joint, see :func:`regressor`).

``delta = 2`` (Gaussian Stribeck curve) is the form the linear fit of the paper assumes;
another exponent gives a Stribeck shape outside that form (used to test identification
methods on a friction law the regressors cannot represent exactly).

A simulator cannot integrate the jump of ``mu`` at ``v = 0`` with a fixed-step method
without chattering, so the plants replace the switch by the smooth blend
``mu_eps(v) = (1 + tanh(v / eps)) / 2`` with a small ``smoothing_velocity`` eps; ``eps = 0``
gives the exact switch of eq. (17). Controllers use the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

__all__ = [
    "LinearFrictionParams",
    "joint_friction",
    "friction_torque",
    "friction_torque_and_derivative",
    "regressor",
]

#: Column order of :meth:`LinearFrictionParams.as_array`.
FRICTION_COLUMNS = ("F_c-", "F_v-", "F_s-", "F_c+", "F_v+", "F_s+", "v_s", "delta", "eps")


def _as_tuple(name: str, value) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(
            f"{name} must be a non-empty 1-D sequence of floats, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class LinearFrictionParams:
    """Parameters of eq. (17)-(18) for ``n`` joints (one entry per joint in each field).

    Units are those of the joint: N*m and rad/s for the arm and the crane winches,
    m/s (or rad/s) of lost velocity for the mobile robot's drives.
    """

    coulomb_pos: tuple[float, ...]
    """F_c+: Coulomb level for v >= 0 (>= 0)."""
    coulomb_neg: tuple[float, ...]
    """F_c-: Coulomb level for v < 0 (>= 0; the torque is -F_c-)."""
    viscous_pos: tuple[float, ...]
    """F_v+: viscous coefficient for v >= 0 (>= 0)."""
    viscous_neg: tuple[float, ...]
    """F_v-: viscous coefficient for v < 0 (>= 0)."""
    stribeck_pos: tuple[float, ...]
    """F_s+: Stribeck (breakaway minus Coulomb) level for v >= 0 (>= 0)."""
    stribeck_neg: tuple[float, ...]
    """F_s-: Stribeck level for v < 0 (>= 0)."""
    stribeck_velocity: tuple[float, ...]
    """v_s: Stribeck velocity (> 0)."""
    stribeck_exponent: float = 2.0
    """delta: shape of the Stribeck curve; 2 is the Gaussian form of the linear model."""
    smoothing_velocity: float = 0.0
    """eps: width of the smooth switch at v = 0 (0: the exact switch of eq. 17)."""

    def __post_init__(self):
        n = None
        for fld in fields(self):
            if fld.name in ("stribeck_exponent", "smoothing_velocity"):
                continue
            value = _as_tuple(fld.name, getattr(self, fld.name))
            object.__setattr__(self, fld.name, value)
            if n is None:
                n = len(value)
            elif len(value) != n:
                raise ValueError(
                    f"all friction fields need one entry per joint: {fld.name} has "
                    f"{len(value)} entries, expected {n}"
                )
            if fld.name == "stribeck_velocity":
                if min(value) <= 0:
                    raise ValueError(f"stribeck_velocity must be > 0, got {value}")
            elif min(value) < 0:
                raise ValueError(f"{fld.name} must be >= 0 (friction opposes motion), got {value}")
        if not (np.isfinite(self.stribeck_exponent) and self.stribeck_exponent > 0):
            raise ValueError(f"stribeck_exponent must be > 0, got {self.stribeck_exponent}")
        if not (np.isfinite(self.smoothing_velocity) and self.smoothing_velocity >= 0):
            raise ValueError(f"smoothing_velocity must be >= 0, got {self.smoothing_velocity}")

    @property
    def n_joints(self) -> int:
        return len(self.coulomb_pos)

    def theta(self) -> np.ndarray:
        """The compact parameter vectors theta_F of eq. (18), shape (n_joints, 6)."""
        return np.array(
            [
                self.coulomb_neg,
                self.viscous_neg,
                self.stribeck_neg,
                self.coulomb_pos,
                self.viscous_pos,
                self.stribeck_pos,
            ],
            dtype=np.float64,
        ).T.copy()

    def as_array(self) -> np.ndarray:
        """Parameters packed for the compiled kernels, shape (n_joints, 9), columns
        :data:`FRICTION_COLUMNS`."""
        n = self.n_joints
        out = np.empty((n, 9))
        out[:, :6] = self.theta()
        out[:, 6] = self.stribeck_velocity
        out[:, 7] = self.stribeck_exponent
        out[:, 8] = self.smoothing_velocity
        return out

    @classmethod
    def zero(cls, n_joints: int) -> LinearFrictionParams:
        """No friction on ``n_joints`` joints."""
        z = (0.0,) * n_joints
        return cls(z, z, z, z, z, z, (1.0,) * n_joints)

    def scaled(self, factor: float) -> LinearFrictionParams:
        """A copy with every friction level multiplied by ``factor`` (model mismatch)."""
        if not (np.isfinite(factor) and factor >= 0):
            raise ValueError(f"factor must be finite and >= 0, got {factor}")
        s = lambda v: tuple(factor * x for x in v)  # noqa: E731
        return LinearFrictionParams(
            s(self.coulomb_pos), s(self.coulomb_neg), s(self.viscous_pos),
            s(self.viscous_neg), s(self.stribeck_pos), s(self.stribeck_neg),
            self.stribeck_velocity, self.stribeck_exponent, self.smoothing_velocity,
        )


@njit(cache=True)
def _switch(v, eps):
    """mu(v) and d mu / dv (the exact switch has derivative 0 away from v = 0)."""
    if eps > 0.0:
        t = np.tanh(v / eps)
        return 0.5 * (1.0 + t), 0.5 * (1.0 - t * t) / eps
    return (1.0 if v >= 0.0 else 0.0), 0.0


@njit(cache=True)
def joint_friction(v, fp, j):
    """Friction ``h`` and ``dh/dv`` of joint ``j`` at velocity ``v`` (scalars, no allocation)."""
    vs = fp[j, 6]
    delta = fp[j, 7]
    r = abs(v / vs)
    if delta == 2.0:  # the Gaussian form of eq. (17), without pow()
        s = np.exp(-r * r)
        ds = -2.0 * v / (vs * vs) * s
    else:
        s = np.exp(-(r**delta))
        # d s / dv = -delta r^(delta-1) sign(v) / vs * s  (0 at v = 0 for delta > 1)
        ds = -delta * r ** (delta - 1.0) * np.sign(v) / vs * s if r > 0.0 else 0.0
    hn = -fp[j, 0] + fp[j, 1] * v - fp[j, 2] * s
    hp = fp[j, 3] + fp[j, 4] * v + fp[j, 5] * s
    dhn = fp[j, 1] - fp[j, 2] * ds
    dhp = fp[j, 4] + fp[j, 5] * ds
    mu, dmu = _switch(v, fp[j, 8])
    return mu * hp + (1.0 - mu) * hn, mu * dhp + (1.0 - mu) * dhn + dmu * (hp - hn)


@njit(cache=True)
def friction_torque_and_derivative(v, fp):
    """Friction ``h(v)`` and ``dh/dv`` per joint; ``v`` shape (n,), ``fp`` shape (n, 9)."""
    n = v.shape[0]
    h = np.empty(n)
    dh = np.empty(n)
    for j in range(n):
        h[j], dh[j] = joint_friction(v[j], fp, j)
    return h, dh


@njit(cache=True)
def friction_torque(v, fp):
    """Friction ``h(v)`` per joint; ``v`` shape (n,), ``fp`` shape (n, 9)."""
    return friction_torque_and_derivative(v, fp)[0]


def regressor(v, params: LinearFrictionParams) -> np.ndarray:
    """The regressor xi_F(v) of eq. (18), shape (..., n_joints, 6), so that
    ``h = (regressor(v) * params.theta()).sum(-1)`` (exact switch, or the smooth one
    when ``params.smoothing_velocity > 0``)."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1:] != (params.n_joints,):
        raise ValueError(
            f"velocity must have last dimension {params.n_joints} (one per joint), got {v.shape}"
        )
    vs = np.asarray(params.stribeck_velocity)
    s = np.exp(-np.abs(v / vs) ** params.stribeck_exponent)
    eps = params.smoothing_velocity
    mu = 0.5 * (1.0 + np.tanh(v / eps)) if eps > 0 else (v >= 0).astype(np.float64)
    xi_n = np.stack([-np.ones_like(v), v, -s], axis=-1)
    xi_p = np.stack([np.ones_like(v), v, s], axis=-1)
    return np.concatenate([(1.0 - mu)[..., None] * xi_n, mu[..., None] * xi_p], axis=-1)

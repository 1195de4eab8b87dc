"""Augmented-state estimation models of the paper (Sections 1-4) for the extended Kalman
filter of :mod:`nmpc_gym.agents.ekf`.

Design step 4 of the paper reduces the unknown disturbance on the plant input ("output of
the controller") and estimates it together with the state. With the plant
``dx/dt = f(x, u + d)`` (friction included, see below) and the disturbance models

- ``"constant"``: ``dd/dt = w_d`` (random walk; the paper's arm), ``z = (x, d)``;
- ``"constant_plus_linear"``: ``dd/dt = r + w_d``, ``dr/dt = w_r`` (the paper's "constant
  plus linear" disturbance of the crane and the mobile robot), ``z = (x, d, r)``;
- ``"none"``: no disturbance states (ablation), ``z = x``;

the augmented continuous-time model is ``dz/dt = f_a(z, u)`` with Jacobian::

            | A_x   B_d   0 |          A_x = df/dx (friction derivative included)
    A_a  =  |  0     0    I |          B_d = df/dd
            |  0     0    0 |

(the last block row and column only for ``"constant_plus_linear"``). It is discretised
by explicit Euler over ``n_sub`` substeps of ``h = T / n_sub``, the input held over the
sample (eq. 4 of the paper)::

    z_{j+1} = z_j + h f_a(z_j, u),        F = prod_j (I + h A_a(z_j, u))

(later substeps multiply from the left), so ``F`` is the exact Jacobian of the discrete
map. Process noise ``Q = T diag(q^2)`` from white-noise densities ``q`` (standard
deviations per square-root second), measurement noise ``R = diag(r^2)``.

How friction ``h_f`` (eq. 17-18, with its derivative from
:func:`~nmpc_gym.models.friction.joint_friction`) and the disturbance enter each plant,
exactly as in the environments:

- arm, ``x = (q1, q2, dq1, dq2)``: ``H(q) ddq + h(q, dq) + h_f(dq) = u + d``, i.e.
  ``f = arm_f(x, u + d - h_f(dq))``, ``A_x = A - B diag(h_f'(dq)) [0 I]``, ``B_d = B``
  (``A``, ``B`` from ``arm_jacobians`` at ``u + d - h_f``); output ``y = (q1, q2)``.
- crane, ``x = (L1, L2, L3, dL1, dL2, dL3)``: ``f = crane_f(x, u + d + h_f(omega))`` with
  the winch speeds ``omega = (dL1 / rho1, (dL2 + dL3) / rho2)``,
  ``A_x = A + B diag(h_f'(omega)) d omega / dx``, ``B_d = B``; output
  ``y = (L1, L2 + L3, dL1, dL2 + dL3)``.
- mobile robot, ``x = (x, y, theta)``: ``f = robot_f(x, s(w))``, ``s(w) = w - sat(h_f(w),
  |w|)``, ``w = u + d``; ``B_d = B diag(s'(w))`` with ``s' = 1 - h_f'(w)`` where the
  friction is below ``|w|`` and ``s' = 1 -+ sign(w)`` where it saturates (``s = 0`` for
  speeds inside the friction's dead band: there the disturbance is not observable); output
  ``y = x`` (headings are not wrapped, as in the env).

The models are built from the controller's own parameters and friction model, which may
differ from the plant's (model mismatch).

Use, once per sample (``u_k`` the input applied over the sample that just ended)::

    est = make_estimator("arm", env.dt, params=my_params, friction=my_friction)
    est.reset_from_measurement(y_0)
    ...
    est.predict(u_k)
    est.update(y_k1)                 # -> UpdateResult
    x_hat, d_hat, d_rate_hat = est.split()
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from nmpc_gym.agents.ekf import ExtendedKalmanFilter
from nmpc_gym.models.arm import ArmParams, arm_f, arm_jacobians, default_arm_friction
from nmpc_gym.models.crane import (
    CraneParams,
    crane_f,
    crane_jacobians,
    crane_rope_angle,
    default_winch_friction,
)
from nmpc_gym.models.friction import LinearFrictionParams, joint_friction
from nmpc_gym.models.mobile_robot import (
    MobileRobotParams,
    default_drive_friction,
    robot_f,
    robot_jacobians,
)

__all__ = [
    "DISTURBANCE_MODELS",
    "PLANTS",
    "AugmentedModel",
    "EstimatorSettings",
    "PlantEstimator",
    "crane_rest_split",
    "default_settings",
    "initial_estimate",
    "make_augmented_model",
    "make_estimator",
    "split_estimate",
]

#: Plant names accepted by :func:`make_estimator`.
PLANTS = ("arm", "crane", "mobile_robot")
#: Disturbance models (see the module docstring).
DISTURBANCE_MODELS = ("constant", "constant_plus_linear", "none")

_PLANT_CODE = {"arm": 0, "crane": 1, "mobile_robot": 2}
_ORDER = {"none": 0, "constant": 1, "constant_plus_linear": 2}
_NX = {"arm": 4, "crane": 6, "mobile_robot": 3}
_NY = {"arm": 2, "crane": 4, "mobile_robot": 3}
_NU = 2
_STATE_NAMES = {
    "arm": ("q1", "q2", "dq1", "dq2"),
    "crane": ("L1", "L2", "L3", "dL1", "dL2", "dL3"),
    "mobile_robot": ("x", "y", "theta"),
}
_PARAMS = {"arm": ArmParams, "crane": CraneParams, "mobile_robot": MobileRobotParams}
_DEFAULT_FRICTION = {
    "arm": default_arm_friction,
    "crane": default_winch_friction,
    "mobile_robot": default_drive_friction,
}


# --------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------
def _float_tuple(name: str, value: object, positive: bool) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)):
        raise TypeError(f"EstimatorSettings.{name} must be a sequence of numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(
            f"EstimatorSettings.{name} must be a sequence of numbers, got {value!r}"
        ) from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(
            f"EstimatorSettings.{name} must be a non-empty 1-D sequence, got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"EstimatorSettings.{name} must be finite, got {value!r}")
    if positive and not np.all(arr > 0):
        raise ValueError(f"EstimatorSettings.{name} must be > 0, got {value!r}")
    if not np.all(arr >= 0):
        raise ValueError(f"EstimatorSettings.{name} must be >= 0 (standard deviations), "
                         f"got {value!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and discretisation of an augmented-state EKF (SI units).

    All noise values are standard deviations. The process noise is a white-noise density
    (per square-root second): ``Q = T diag(q^2)`` for the sample time ``T``, with
    ``q = (q_state, q_disturbance, q_disturbance_rate)`` as far as the disturbance model
    has those states. ``R = diag(r^2)``, ``P0 = diag(p0^2)``.

    :func:`default_settings` gives the documented defaults of each plant; change single
    fields with :func:`dataclasses.replace`. Lengths are checked against the plant by
    :func:`make_estimator`.
    """

    q_state: tuple[float, ...]
    """Process noise density of the plant states [state unit / sqrt(s)], one per state."""
    q_disturbance: tuple[float, ...]
    """Density of the disturbance random walk [input unit / sqrt(s)], one per input."""
    q_disturbance_rate: tuple[float, ...]
    """Density of the disturbance-rate random walk [input unit / s / sqrt(s)] (used by
    ``"constant_plus_linear"`` only)."""
    r: tuple[float, ...]
    """Measurement noise std per output [output unit] (> 0)."""
    p0_state: tuple[float, ...]
    """Initial std of the plant states."""
    p0_disturbance: tuple[float, ...]
    """Initial std of the disturbance [input unit]."""
    p0_disturbance_rate: tuple[float, ...]
    """Initial std of the disturbance rate [input unit / s]."""
    n_sub: int = 1
    """Explicit Euler substeps per sample (>= 1)."""
    gate_probability: float | None = 0.9999
    """Probability of the chi-square innovation gate, or None for no gate."""
    max_rejections: int = 10
    """Consecutive outliers after which the next one is accepted (see the EKF)."""
    disturbance_model: str = "constant"
    """``"constant"``, ``"constant_plus_linear"`` or ``"none"``."""

    def __post_init__(self):
        for fld in fields(self):
            if fld.name in ("n_sub", "gate_probability", "max_rejections", "disturbance_model"):
                continue
            object.__setattr__(
                self, fld.name, _float_tuple(fld.name, getattr(self, fld.name), fld.name == "r")
            )
        for name in ("n_sub", "max_rejections"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"EstimatorSettings.{name} must be an int, got {v!r}")
            lo = 1 if name == "n_sub" else 0
            if v < lo:
                raise ValueError(f"EstimatorSettings.{name} must be >= {lo}, got {v}")
            object.__setattr__(self, name, int(v))
        g = self.gate_probability
        if g is not None:
            if isinstance(g, bool) or not isinstance(g, (int, float, np.floating)):
                raise TypeError(f"EstimatorSettings.gate_probability must be a float or None, "
                                f"got {g!r}")
            if not 0.0 < float(g) < 1.0:
                raise ValueError(
                    f"EstimatorSettings.gate_probability must be in (0, 1) or None, got {g}"
                )
            object.__setattr__(self, "gate_probability", float(g))
        if self.disturbance_model not in DISTURBANCE_MODELS:
            raise ValueError(
                f"EstimatorSettings.disturbance_model must be one of {DISTURBANCE_MODELS}, "
                f"got {self.disturbance_model!r}"
            )
        for name in ("q_disturbance", "q_disturbance_rate", "p0_disturbance",
                     "p0_disturbance_rate"):
            if len(getattr(self, name)) != _NU:
                raise ValueError(
                    f"EstimatorSettings.{name} needs {_NU} entries (one per input), "
                    f"got {len(getattr(self, name))}"
                )
        if len(self.q_state) != len(self.p0_state):
            raise ValueError(
                f"EstimatorSettings.q_state and p0_state need one entry per state, got "
                f"{len(self.q_state)} and {len(self.p0_state)}"
            )


def _check_plant(plant: object) -> str:
    if not isinstance(plant, str):
        raise TypeError(f"plant must be a string, one of {PLANTS}, got {plant!r}")
    if plant not in PLANTS:
        raise ValueError(f"unknown plant {plant!r}; expected one of {PLANTS}")
    return plant


def default_settings(plant: str) -> EstimatorSettings:
    """The documented default settings of ``plant`` (for the env's sample time).

    ``r`` is the env's measurement noise std and ``p0_disturbance`` /
    ``p0_disturbance_rate`` the env's bounds of the constant part and the slope. The
    densities were tuned on the envs under their classical baselines (everything on):
    small disturbance densities give the best estimates; a constant disturbance is still
    picked up from the initial covariance within about 0.3-0.8 s (to 20 %), with an
    estimate noise of 2-4 % of the env's disturbance range. The state densities cover the
    white part of the env's disturbance (it acts like velocity noise) and the Euler
    discretisation error. Euler's error shows up as a bias of the disturbance estimate
    during fast motion: on the arm about 3 % of d0 with ``n_sub = 5``, under 2 % with 10
    (the default) and under 1 % with 20; ``n_sub = 1`` is clearly worse. Values (SI
    units):

    ``arm`` (T = 0.025 s, ``n_sub = 10``, ``"constant"``)
        q_state = (1e-4, 1e-4, 0.05, 0.05), q_disturbance = (1, 0.5),
        q_disturbance_rate = (0.5, 0.2), r = (5e-4, 5e-4),
        p0_state = (0.01, 0.01, 0.5, 0.5), p0_disturbance = (5, 2),
        p0_disturbance_rate = (0.5, 0.2).
    ``crane`` (T = 0.002 s, ``n_sub = 1``, ``"constant_plus_linear"``)
        q_state = (1e-5, 1e-4, 1e-4, 1e-3, 3e-4, 3e-4),
        q_disturbance = (1e-4, 1e-4), q_disturbance_rate = (3e-4, 3e-4),
        r = (1e-4, 1e-4, 2e-3, 2e-3), p0_state = (1e-3, 5e-3, 5e-3, 0.01, 0.01, 0.01),
        p0_disturbance = (1e-3, 1.5e-3), p0_disturbance_rate = (2e-4, 3e-4).
    ``mobile_robot`` (T = 0.02 s, ``n_sub = 1``, ``"constant_plus_linear"``)
        q_state = (2e-3, 2e-3, 3e-3), q_disturbance = (0.005, 0.01),
        q_disturbance_rate = (0.002, 0.004), r = (5e-3, 5e-3, 5e-3),
        p0_state = (0.05, 0.05, 0.1), p0_disturbance = (0.05, 0.1),
        p0_disturbance_rate = (0.005, 0.01).

    Raises
    ------
    ValueError
        For an unknown plant.
    """
    plant = _check_plant(plant)
    if plant == "arm":
        return EstimatorSettings(
            q_state=(1e-4, 1e-4, 0.05, 0.05),
            q_disturbance=(1.0, 0.5),
            q_disturbance_rate=(0.5, 0.2),
            r=(5e-4, 5e-4),
            p0_state=(0.01, 0.01, 0.5, 0.5),
            p0_disturbance=(5.0, 2.0),
            p0_disturbance_rate=(0.5, 0.2),
            n_sub=10,
            disturbance_model="constant",
        )
    if plant == "crane":
        return EstimatorSettings(
            q_state=(1e-5, 1e-4, 1e-4, 1e-3, 3e-4, 3e-4),
            q_disturbance=(1e-4, 1e-4),
            q_disturbance_rate=(3e-4, 3e-4),
            r=(1e-4, 1e-4, 2e-3, 2e-3),
            p0_state=(1e-3, 5e-3, 5e-3, 0.01, 0.01, 0.01),
            p0_disturbance=(1e-3, 1.5e-3),
            p0_disturbance_rate=(2e-4, 3e-4),
            n_sub=1,
            disturbance_model="constant_plus_linear",
        )
    return EstimatorSettings(
        q_state=(2e-3, 2e-3, 3e-3),
        q_disturbance=(0.005, 0.01),
        q_disturbance_rate=(0.002, 0.004),
        r=(5e-3, 5e-3, 5e-3),
        p0_state=(0.05, 0.05, 0.1),
        p0_disturbance=(0.05, 0.1),
        p0_disturbance_rate=(0.005, 0.01),
        n_sub=1,
        disturbance_model="constant_plus_linear",
    )


# --------------------------------------------------------------------------------------
# compiled models
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _arm_rhs(x, u, d, p, fp):
    """Arm: f = arm_f(x, u + d - h_f(dq)), A_x, B_d."""
    h0, dh0 = joint_friction(x[2], fp, 0)
    h1, dh1 = joint_friction(x[3], fp, 1)
    ue = np.empty(2)
    ue[0] = u[0] + d[0] - h0
    ue[1] = u[1] + d[1] - h1
    f = arm_f(x, ue, p)
    A, B = arm_jacobians(x, ue, p)
    for i in range(4):
        A[i, 2] -= B[i, 0] * dh0
        A[i, 3] -= B[i, 1] * dh1
    return f, A, B


@njit(cache=True)
def _crane_rhs(x, u, d, p, fp):
    """Crane: f = crane_f(x, u + d + h_f(omega)), A_x, B_d."""
    h0, dh0 = joint_friction(x[3] / p[5], fp, 0)
    h1, dh1 = joint_friction((x[4] + x[5]) / p[6], fp, 1)
    ue = np.empty(2)
    ue[0] = u[0] + d[0] + h0
    ue[1] = u[1] + d[1] + h1
    f = crane_f(x, ue, p)
    A, B = crane_jacobians(x, ue, p)
    g0 = dh0 / p[5]
    g1 = dh1 / p[6]
    for i in range(6):
        A[i, 3] += B[i, 0] * g0
        A[i, 4] += B[i, 1] * g1
        A[i, 5] += B[i, 1] * g1
    return f, A, B


@njit(cache=True)
def _robot_rhs(x, u, d, p, fp):
    """Robot: f = robot_f(x, w - sat(h_f(w), |w|)), w = u + d; A_x, B_d."""
    r = np.empty(2)
    dr = np.empty(2)
    for j in range(2):
        w = u[j] + d[j]
        h, dh = joint_friction(w, fp, j)
        lim = abs(w)
        if h > lim:  # friction saturated: r = w - |w|
            r[j] = w - lim
            dr[j] = 1.0 - np.sign(w)
        elif h < -lim:  # r = w + |w|
            r[j] = w + lim
            dr[j] = 1.0 + np.sign(w)
        else:
            r[j] = w - h
            dr[j] = 1.0 - dh
    f = robot_f(x, r, p)
    A, B = robot_jacobians(x, r, p)
    for i in range(3):
        B[i, 0] *= dr[0]
        B[i, 1] *= dr[1]
    return f, A, B


@njit(cache=True)
def _plant_rhs(plant, x, u, d, p, fp):
    if plant == 0:
        return _arm_rhs(x, u, d, p, fp)
    if plant == 1:
        return _crane_rhs(x, u, d, p, fp)
    return _robot_rhs(x, u, d, p, fp)


@njit(cache=True)
def _augmented_rhs(plant, z, u, p, fp, nx, order):
    """Continuous-time ``(dz/dt, A_a)`` of the augmented model."""
    n = z.shape[0]
    x = z[:nx].copy()
    d = np.zeros(2)
    if order >= 1:
        d[0] = z[nx]
        d[1] = z[nx + 1]
    f, A, Bd = _plant_rhs(plant, x, u, d, p, fp)
    dz = np.zeros(n)
    Aa = np.zeros((n, n))
    dz[:nx] = f
    Aa[:nx, :nx] = A
    if order >= 1:
        Aa[:nx, nx : nx + 2] = Bd
    if order == 2:
        dz[nx] = z[nx + 2]
        dz[nx + 1] = z[nx + 3]
        Aa[nx, nx + 2] = 1.0
        Aa[nx + 1, nx + 3] = 1.0
    return dz, Aa


@njit(cache=True)
def _augmented_step(plant, z, u, p, fp, dt, n_sub, nx, order):
    """Explicit Euler over ``n_sub`` substeps and the exact Jacobian of the map."""
    n = z.shape[0]
    h = dt / n_sub
    zc = z.copy()
    F = np.eye(n)
    Fn = np.empty((n, n))
    for _ in range(n_sub):
        dz, Aa = _augmented_rhs(plant, zc, u, p, fp, nx, order)
        # F <- (I + h A_a) F, written out (small matrices: cheaper than a BLAS call)
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Aa[i, k] * F[k, j]
                Fn[i, j] = F[i, j] + h * acc
        F, Fn = Fn, F
        for i in range(n):
            zc[i] += h * dz[i]
    return zc, F


# --------------------------------------------------------------------------------------
# the augmented model
# --------------------------------------------------------------------------------------
def _params_for(plant: str, params: object) -> ArmParams | CraneParams | MobileRobotParams:
    cls = _PARAMS[plant]
    if params is None:
        return cls()
    if not isinstance(params, cls):
        raise TypeError(
            f"params for plant {plant!r} must be a {cls.__name__} or None, "
            f"got {type(params).__name__}"
        )
    return params


def _friction_for(plant: str, friction: object):
    """The controller's friction model: linear (eq. 17-18) or Takagi-Sugeno."""
    from nmpc_gym.models.friction import TakagiSugenoFriction

    if friction is None or friction is True:
        return _DEFAULT_FRICTION[plant]()
    if friction is False:
        return LinearFrictionParams.zero(_NU)
    if not isinstance(friction, (LinearFrictionParams, TakagiSugenoFriction)):
        raise TypeError(
            "friction must be LinearFrictionParams, TakagiSugenoFriction, a bool or None, "
            f"got {type(friction).__name__}"
        )
    if friction.n_joints != _NU:
        raise ValueError(f"friction must have {_NU} joints, got {friction.n_joints}")
    return friction


def _check_dt(dt: object) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
        raise TypeError(f"dt must be a number of seconds, got {dt!r}")
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt}")
    return dt


class AugmentedModel:
    """The discrete-time augmented model of one plant (see the module docstring).

    Build it with :func:`make_augmented_model`. ``transition`` and ``measurement`` have
    the signatures :class:`~nmpc_gym.agents.ekf.ExtendedKalmanFilter` expects.

    Attributes
    ----------
    plant, dt, n_sub, disturbance_model:
        As given.
    nx, nd, nz, ny:
        Plant states, disturbance-related states (0, 2 or 4), augmented states, outputs.
    state_names:
        Names of the entries of ``z``.
    params, friction:
        The controller's model parameters and friction model.
    """

    def __init__(
        self,
        plant: str,
        dt: float,
        params: ArmParams | CraneParams | MobileRobotParams,
        friction: LinearFrictionParams,
        n_sub: int,
        disturbance_model: str,
    ):
        self.plant = plant
        self.dt = dt
        self.n_sub = n_sub
        self.disturbance_model = disturbance_model
        self.params = params
        self.friction = friction
        self._code = _PLANT_CODE[plant]
        self._order = _ORDER[disturbance_model]
        self.nx = _NX[plant]
        self.ny = _NY[plant]
        self.nd = 2 * self._order
        self.nz = self.nx + self.nd
        names = _STATE_NAMES[plant]
        if self._order >= 1:
            names = names + ("d1", "d2")
        if self._order == 2:
            names = names + ("dd1", "dd2")
        self.state_names = names
        self._p = params.as_array()
        self._fp = friction.as_array()
        C = np.zeros((self.ny, self.nz))
        if plant == "crane":
            C[0, 0] = 1.0
            C[1, 1] = C[1, 2] = 1.0
            C[2, 3] = 1.0
            C[3, 4] = C[3, 5] = 1.0
        else:
            for i in range(self.ny):
                C[i, i] = 1.0
        C.setflags(write=False)
        self._C = C

    def _z(self, z: ArrayLike) -> np.ndarray:
        if type(z) is not np.ndarray or z.dtype != np.float64 or z.shape != (self.nz,):
            z = np.asarray(z, dtype=np.float64)
            if z.shape != (self.nz,):
                raise ValueError(f"z must have shape ({self.nz},), got {z.shape}")
        return z

    def _u(self, u: ArrayLike) -> np.ndarray:
        if type(u) is not np.ndarray or u.dtype != np.float64:
            u = np.asarray(u, dtype=np.float64)
        if u.shape != (_NU,):
            raise ValueError(f"u must have shape ({_NU},), got {u.shape}")
        return u

    def transition(self, z: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(z_next, F)``: Euler map over one sample and its exact Jacobian."""
        return _augmented_step(
            self._code, self._z(z), self._u(u), self._p, self._fp, self.dt, self.n_sub,
            self.nx, self._order,
        )

    def measurement(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)`` with the constant output matrix ``H`` (read-only)."""
        return self._C @ z, self._C

    def rhs(self, z: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time ``(dz/dt, A_a)`` of the augmented model."""
        return _augmented_rhs(
            self._code, self._z(z), self._u(u), self._p, self._fp, self.nx, self._order
        )

    def split(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_hat, d_hat, d_rate_hat)`` of an augmented vector (zeros for the parts the
        disturbance model does not have)."""
        z = self._z(z)
        nx = self.nx
        d = z[nx : nx + 2].copy() if self._order >= 1 else np.zeros(2)
        r = z[nx + 2 : nx + 4].copy() if self._order == 2 else np.zeros(2)
        return z[:nx].copy(), d, r

    def initial_state(self, y: ArrayLike, x_guess: ArrayLike | None = None) -> np.ndarray:
        """``z0`` from a first measurement (disturbance states zero), see
        :func:`initial_estimate`."""
        x0 = _initial_plant_state(self.plant, y, self.params, x_guess)
        z0 = np.zeros(self.nz)
        z0[: self.nx] = x0
        return z0


def make_augmented_model(
    plant: str,
    dt: float,
    params: ArmParams | CraneParams | MobileRobotParams | None = None,
    friction: LinearFrictionParams | bool | None = None,
    settings: EstimatorSettings | None = None,
) -> AugmentedModel:
    """The augmented model of ``plant`` with the controller's ``params`` and ``friction``.

    Parameters
    ----------
    plant:
        ``"arm"``, ``"crane"`` or ``"mobile_robot"``.
    dt:
        Sample time T [s].
    params:
        The controller's :class:`ArmParams`, :class:`CraneParams` or
        :class:`MobileRobotParams` (defaults when None).
    friction:
        The controller's friction model; ``None`` or ``True``: the plant's default friction
        (smooth switch, as simulated); ``False``: no friction.
    settings:
        Only ``n_sub`` and ``disturbance_model`` are used; :func:`default_settings` when
        None.
    """
    plant = _check_plant(plant)
    dt = _check_dt(dt)
    params = _params_for(plant, params)
    fr = _friction_for(plant, friction)
    if settings is None:
        settings = default_settings(plant)
    if not isinstance(settings, EstimatorSettings):
        raise TypeError(f"settings must be EstimatorSettings or None, got {type(settings)}")
    return AugmentedModel(plant, dt, params, fr, settings.n_sub, settings.disturbance_model)


# --------------------------------------------------------------------------------------
# initial estimates
# --------------------------------------------------------------------------------------
def _measurement_vector(plant: str, y: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"y must be array-like of numbers, got {y!r}") from None
    ny = _NY[plant]
    if arr.shape != (ny,):
        raise ValueError(f"y for plant {plant!r} must have shape ({ny},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"y must be finite to initialise the estimate, got {arr}")
    return arr


def crane_rest_split(L1: float, total: float, params: CraneParams | None = None) -> float:
    """Rope length ``L2`` of the rest geometry for a given ``L1`` (``L3 = total - L2``).

    At rest the rope BC hangs vertically, ``theta(L1, L2) = 0`` (theta from the cosine
    theorem (12), ``theta = pi - (2 gamma + alpha - beta)``), which fixes ``L2`` for a
    given ``L1`` whatever the load. Solved by Brent's method on
    ``l - L1 < L2 < sqrt(l^2 - L1^2)`` (triangle A-P-B exists, rope L1 pulls).

    Raises
    ------
    ValueError
        If no rest geometry exists for ``L1`` or the resulting ``L3 = total - L2 <= 0``.
    """
    params = CraneParams() if params is None else params
    p = params.as_array()
    ll = params.l
    lo = ll - L1 if L1 < ll else 0.0
    hi_sq = ll * ll - L1 * L1
    if not (L1 > 0 and hi_sq > 0):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m (need 0 < L1 < l = {ll})")
    hi = math.sqrt(hi_sq)
    eps = 1e-9 * ll
    x = np.zeros(6)
    x[0] = L1

    def theta(L2: float) -> float:
        x[1] = L2
        x[2] = 1.0
        return float(crane_rope_angle(x, p))

    a, b = lo + eps, hi - eps
    if not (a < b) or not (theta(a) > 0.0 > theta(b)):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m")
    L2 = brentq(theta, a, b, xtol=1e-13, rtol=1e-12)
    if not total - L2 > 0:
        raise ValueError(
            f"measured L2 + L3 = {total:g} m is shorter than the rest L2 = {L2:g} m"
        )
    return float(L2)


def _initial_plant_state(
    plant: str, y: ArrayLike, params: object, x_guess: ArrayLike | None
) -> np.ndarray:
    y = _measurement_vector(plant, y)
    nx = _NX[plant]
    guess = None
    if x_guess is not None:
        guess = np.asarray(x_guess, dtype=np.float64)
        if guess.shape != (nx,) or not np.all(np.isfinite(guess)):
            raise ValueError(
                f"x_guess for plant {plant!r} must be {nx} finite numbers "
                f"{_STATE_NAMES[plant]}, got {x_guess!r}"
            )
    if plant == "arm":
        x = np.zeros(4)
        x[:2] = y
        if guess is not None:
            x[2:] = guess[2:]
        return x
    if plant == "mobile_robot":
        return y.copy()
    x = np.zeros(6)
    x[0] = y[0]
    x[3] = y[2]
    if guess is not None:
        x[1] = guess[1]
        x[4] = guess[4]
    else:
        x[1] = crane_rest_split(y[0], y[1], _params_for("crane", params))
    x[2] = y[1] - x[1]
    x[5] = y[3] - x[4]
    if not x[2] > 0:
        raise ValueError(f"x_guess gives L3 = {x[2]:g} m <= 0 for the measured L2 + L3")
    return x


def initial_estimate(
    plant: str,
    y: ArrayLike,
    params: ArmParams | CraneParams | MobileRobotParams | None = None,
    disturbance_model: str = "constant",
    x_guess: ArrayLike | None = None,
) -> np.ndarray:
    """The augmented ``z0`` from a first measurement ``y``, disturbance states zero.

    - arm: ``q = y``, ``dq = 0`` (or the rates of ``x_guess``);
    - crane: ``L1``, ``dL1`` from ``y``; ``L2`` and ``dL2`` are not measured separately:
      taken from ``x_guess`` (e.g. the reference's planned lengths) when given, else
      ``L2`` from the rest geometry (:func:`crane_rest_split`) and ``dL2 = 0``;
      ``L3 = (L2 + L3)_meas - L2``, ``dL3 = (dL2 + dL3)_meas - dL2``;
    - mobile robot: the pose ``y``.

    Raises
    ------
    ValueError
        For an unknown plant or disturbance model, a measurement or guess of the wrong
        shape or non-finite, or a crane measurement without a rest geometry.
    """
    plant = _check_plant(plant)
    if disturbance_model not in DISTURBANCE_MODELS:
        raise ValueError(
            f"disturbance_model must be one of {DISTURBANCE_MODELS}, got {disturbance_model!r}"
        )
    x0 = _initial_plant_state(plant, y, params, x_guess)
    nz = _NX[plant] + 2 * _ORDER[disturbance_model]
    z0 = np.zeros(nz)
    z0[: x0.shape[0]] = x0
    return z0


def split_estimate(
    plant: str, z: ArrayLike, disturbance_model: str = "constant"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x_hat, d_hat, d_rate_hat)`` of the augmented vector ``z`` (zeros for absent
    parts).

    Raises
    ------
    ValueError
        For an unknown plant or disturbance model, or ``z`` of the wrong length.
    """
    plant = _check_plant(plant)
    if disturbance_model not in DISTURBANCE_MODELS:
        raise ValueError(
            f"disturbance_model must be one of {DISTURBANCE_MODELS}, got {disturbance_model!r}"
        )
    z = np.asarray(z, dtype=np.float64)
    nx = _NX[plant]
    order = _ORDER[disturbance_model]
    if z.shape != (nx + 2 * order,):
        raise ValueError(
            f"z for plant {plant!r} with disturbance model {disturbance_model!r} must have "
            f"shape ({nx + 2 * order},), got {z.shape}"
        )
    d = z[nx : nx + 2].copy() if order >= 1 else np.zeros(2)
    r = z[nx + 2 : nx + 4].copy() if order == 2 else np.zeros(2)
    return z[:nx].copy(), d, r


# --------------------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------------------
class PlantEstimator(ExtendedKalmanFilter):
    """:class:`ExtendedKalmanFilter` on an :class:`AugmentedModel`, with the plant-level
    views of the estimate. Build it with :func:`make_estimator`.

    Attributes
    ----------
    model:
        The augmented model.
    settings:
        The settings it was built with.
    """

    def __init__(
        self,
        model: AugmentedModel,
        settings: EstimatorSettings,
        z0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
    ):
        super().__init__(
            model.transition, model.measurement, z0, P0, Q, R,
            gate=settings.gate_probability, max_rejections=settings.max_rejections,
        )
        self.model = model
        self.settings = settings
        self._P0 = np.asarray(P0, dtype=np.float64).copy()

    @property
    def P0(self) -> np.ndarray:
        """The settings' initial covariance ``diag(p0^2)`` (a copy)."""
        return self._P0.copy()

    @property
    def plant(self) -> str:
        return self.model.plant

    @property
    def x_hat(self) -> np.ndarray:
        """Estimated plant state."""
        return self._x[: self.model.nx].copy()

    @property
    def d_hat(self) -> np.ndarray:
        """Estimated input disturbance (zeros for ``"none"``)."""
        return self.model.split(self._x)[1]

    @property
    def d_rate_hat(self) -> np.ndarray:
        """Estimated disturbance rate (zeros unless ``"constant_plus_linear"``)."""
        return self.model.split(self._x)[2]

    def split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_hat, d_hat, d_rate_hat)``."""
        return self.model.split(self._x)

    def reset_from_measurement(
        self, y: ArrayLike, x_guess: ArrayLike | None = None, P0: ArrayLike | None = None
    ) -> None:
        """Restart from :meth:`AugmentedModel.initial_state` of ``y`` with ``P0`` (the
        settings' initial covariance when None)."""
        z0 = self.model.initial_state(y, x_guess)
        self.reset(z0, self._P0 if P0 is None else P0)


def _diag(values: list[tuple[float, ...]]) -> np.ndarray:
    return np.diag(np.concatenate([np.asarray(v, dtype=np.float64) for v in values]) ** 2)


def make_estimator(
    plant: str,
    dt: float,
    params: ArmParams | CraneParams | MobileRobotParams | None = None,
    friction: LinearFrictionParams | bool | None = None,
    settings: EstimatorSettings | None = None,
    z0: ArrayLike | None = None,
) -> PlantEstimator:
    """An augmented-state EKF for ``plant`` (see the module docstring).

    Parameters
    ----------
    plant:
        ``"arm"``, ``"crane"`` or ``"mobile_robot"``.
    dt:
        Sample time T [s] (the env's ``dt``).
    params:
        The controller's plant parameters (defaults when None).
    friction:
        The controller's friction model; ``None``/``True``: the plant's default model,
        ``False``: none.
    settings:
        Noise model and discretisation (:func:`default_settings` of the plant when None).
    z0:
        Initial augmented estimate (zeros when None; usually set with
        :meth:`PlantEstimator.reset_from_measurement` at the first measurement).

    Returns
    -------
    PlantEstimator
        The filter, with ``Q = T diag(q^2)``, ``R = diag(r^2)``, ``P0 = diag(p0^2)``.

    Raises
    ------
    ValueError
        For an unknown plant, a bad ``dt``, or settings whose lengths do not fit the plant.
    TypeError
        For params or friction of the wrong type.
    """
    plant = _check_plant(plant)
    if settings is None:
        settings = default_settings(plant)
    if not isinstance(settings, EstimatorSettings):
        raise TypeError(
            f"settings must be EstimatorSettings or None, got {type(settings).__name__}"
        )
    nx, ny = _NX[plant], _NY[plant]
    for name, n in (("q_state", nx), ("p0_state", nx), ("r", ny)):
        if len(getattr(settings, name)) != n:
            raise ValueError(
                f"settings.{name} for plant {plant!r} needs {n} entries, "
                f"got {len(getattr(settings, name))}"
            )
    model = make_augmented_model(plant, dt, params, friction, settings)
    order = _ORDER[settings.disturbance_model]
    q = [settings.q_state, settings.q_disturbance, settings.q_disturbance_rate][: 1 + order]
    p0 = [settings.p0_state, settings.p0_disturbance, settings.p0_disturbance_rate][
        : 1 + order
    ]
    Q = model.dt * _diag(q)
    R = _diag([settings.r])
    P0 = _diag(p0)
    if z0 is None:
        z0 = np.zeros(model.nz)
    return PlantEstimator(model, settings, z0, P0, Q, R)


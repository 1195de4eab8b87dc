"""A plant added from outside the package: a damped pendulum tracking a swing.

This file uses only nmpc_gym's public API. Importing it

1. registers the plant description ``"pendulum"`` (:class:`~nmpc_gym.plants.PlantSpec`),
   which the NMPC, the EKF, the evaluation and the reports read, and
2. registers the Gymnasium id ``pendulum_example/Pendulum-v0``.

So, with nothing else written::

    import gymnasium as gym
    import examples.pendulum  # noqa: F401  (registers the plant and the env)
    from nmpc_gym.agents import NMPCPolicy

    env = gym.make("pendulum_example/Pendulum-v0")
    policy = NMPCPolicy.for_env(env)          # NMPC + EKF on the new plant

and ``nmpc-gym evaluate --import examples.pendulum --env
pendulum_example/Pendulum-v0 --policy nmpc`` evaluates it.

The plant: a rigid pendulum on a pivot with a motor, angle ``theta`` from the downward
vertical, pivot friction of the Coulomb + viscous form of eq. (17) and an input
disturbance ``d`` on the motor torque::

    J ddtheta = u + d - h_f(dtheta) - m g l sin(theta),      J = m l^2 + J0

State ``x = (theta, omega)``, input ``u = tau`` (one motor), measured ``y = theta`` (an
encoder), tracked output ``theta``.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields
from typing import Any, ClassVar

import numpy as np
from gymnasium.envs.registration import register, registry
from numba import njit

from nmpc_gym.envs import DisturbanceSpec, TrackingEnv
from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.plants.spec import (
    PlantKernels,
    PlantSpec,
    measure_first_states,
    register_plant,
    track_first_states,
)

__all__ = ["PENDULUM_SPEC", "PendulumEnv", "PendulumParams", "SwingReference"]

ENV_ID = "pendulum_example/Pendulum-v0"


# --------------------------------------------------------------------------------------
# 1. Parameters: one frozen dataclass, read by the kernels by named index
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PendulumParams:
    """Pendulum parameters (SI units)."""

    m: float = 1.0
    """Mass [kg]."""
    l: float = 0.5  # noqa: E741
    """Distance from the pivot to the centre of mass [m]."""
    J0: float = 0.01
    """Inertia about the centre of mass (and the motor's) [kg*m^2]."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2]."""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"PendulumParams.{f.name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"PendulumParams.{f.name} must be finite and > 0, got {v}")

    def as_array(self) -> np.ndarray:
        """Packed for the kernels in field order."""
        return np.array(astuple(self), dtype=np.float64)


_P = {f.name: i for i, f in enumerate(fields(PendulumParams))}
M, L, J0, G = _P["m"], _P["l"], _P["J0"], _P["g"]
SPEED_LIMIT = 12.0  # rad/s: the env ends the episode beyond it


def pivot_friction(smoothing_velocity: float = 0.01) -> LinearFrictionParams:
    """Coulomb 0.1 N*m and viscous 0.05 N*m*s/rad pivot friction (no Stribeck part)."""
    return LinearFrictionParams(
        coulomb_pos=(0.1,), coulomb_neg=(0.1,), viscous_pos=(0.05,), viscous_neg=(0.05,),
        stribeck_pos=(0.0,), stribeck_neg=(0.0,), stribeck_velocity=(1.0,),
        smoothing_velocity=smoothing_velocity,
    )


# --------------------------------------------------------------------------------------
# 2. Compiled kernels with the signatures of nmpc_gym.plants.spec
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _accel(th, om, u, p, fk, fp):
    h = fk(om, fp, 0)[0]
    return (u - h - p[M] * p[G] * p[L] * math.sin(th)) / (p[M] * p[L] * p[L] + p[J0])


@njit(cache=True)
def pendulum_rhs(x, ud, p, fk, fp, w, f):
    f[0] = x[1]
    f[1] = _accel(x[0], x[1], ud[0], p, fk, fp)


@njit(cache=True)
def pendulum_rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu):
    J = p[M] * p[L] * p[L] + p[J0]
    h, dh = fk(x[1], fp, 0)
    f[0] = x[1]
    f[1] = (ud[0] - h - p[M] * p[G] * p[L] * math.sin(x[0])) / J
    Fx[0, 0] = 0.0
    Fx[0, 1] = 1.0
    Fx[1, 0] = -p[M] * p[G] * p[L] * math.cos(x[0]) / J
    Fx[1, 1] = -dh / J
    Fu[0, 0] = 0.0
    Fu[1, 0] = 1.0 / J


@njit(cache=True)
def pendulum_step(x, ud, p, fk, fp, dt, n_sub):
    """RK4 with ``n_sub`` substeps over ``dt``, ``ud`` held."""
    th, om = x[0], x[1]
    h = dt / n_sub
    u = ud[0]
    for _ in range(n_sub):
        k1t, k1o = om, _accel(th, om, u, p, fk, fp)
        k2t, k2o = om + 0.5 * h * k1o, _accel(th + 0.5 * h * k1t, om + 0.5 * h * k1o, u, p, fk, fp)
        k3t, k3o = om + 0.5 * h * k2o, _accel(th + 0.5 * h * k2t, om + 0.5 * h * k2o, u, p, fk, fp)
        k4t, k4o = om + h * k3o, _accel(th + h * k3t, om + h * k3o, u, p, fk, fp)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        om += h / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
    out = np.empty(2)
    out[0], out[1] = th, om
    return out


@njit(cache=True)
def pendulum_penalty(x, p, pen, w, r, J):
    """Speed beyond ``pen[1]`` rad/s."""
    r[0] = 0.0
    J[0, 0] = 0.0
    J[0, 1] = 0.0
    if pen[0] > 0.0 and abs(x[1]) > pen[1]:
        sw = math.sqrt(pen[0])
        r[0] = sw * (x[1] - math.copysign(pen[1], x[1]))
        J[0, 1] = sw


@njit(cache=True)
def pendulum_friction_acting(x, ud, p, fk, fp, out):
    out[0] = fk(x[1], fp, 0)[0]


@njit(cache=True)
def pendulum_status(x, ud, p, fk, fp, limits):
    return 1 if abs(x[1]) > limits[0] else 0


# --------------------------------------------------------------------------------------
# 3. The Python pieces of the description: safe action, feedforward, state estimate
# --------------------------------------------------------------------------------------
def _safe_input(params: PendulumParams, x, x_hold=None) -> np.ndarray:
    """Hold against gravity and brake: ``u = m g l sin(theta) - 0.5 omega``."""
    u = params.m * params.g * params.l * math.sin(x[0]) - 0.5 * x[1]
    return np.clip(np.array([u]), -10.0, 10.0)


def _initial_input(params: PendulumParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """Inverse dynamics of the reference with the controller's own params and friction."""
    c = {n: i for i, n in enumerate(columns)}
    th, om, al = rows[:, c["theta"]], rows[:, c["omega"]], rows[:, c["alpha"]]
    J = params.m * params.l**2 + params.J0
    h = np.array([fk(v, fp, 0)[0] for v in om])
    u = J * al + params.m * params.g * params.l * np.sin(th) + h
    return u[:, None]


def _estimate_state(params: PendulumParams, y, x_guess=None) -> np.ndarray:
    om = 0.0 if x_guess is None else float(x_guess[1])
    return np.array([float(y[0]), om])


PENDULUM_SPEC = register_plant(PlantSpec(
    name="pendulum",
    description="damped pendulum with Coulomb-viscous pivot friction (example plant)",
    params_cls=PendulumParams,
    state_names=("theta", "omega"),
    state_units=("rad", "rad/s"),
    input_names=("tau",),
    input_units=("N*m",),
    output_names=("theta",),
    output_units=("rad",),
    tracked_names=("theta",),
    tracked_units=("rad",),
    u_low=(-10.0,),
    u_high=(10.0,),
    kernels=PlantKernels(
        rhs=pendulum_rhs, rhs_jac=pendulum_rhs_jac, step=pendulum_step, track=track_first_states,
        measure=measure_first_states, penalty=pendulum_penalty,
        friction_acting=pendulum_friction_acting, status=pendulum_status,
    ),
    work_size=1,
    n_penalty=1,
    termination_reasons=("overspeed",),
    plant_friction=pivot_friction,
    controller_friction=lambda: pivot_friction(0.05),
    safe_input=_safe_input,
    initial_input=_initial_input,
    estimate_state=_estimate_state,
    state_guess_columns=("theta", "omega"),
    penalty_limit_description="speed beyond which the NMPC pays [rad/s]",
    constraint=("speed", "rad/s", "|omega| > 10 rad/s (the env ends at 12)"),
    constraint_excess=lambda params, states, errors: np.abs(np.atleast_2d(states)[:, 1]) - 10.0,
    nmpc_defaults=dict(
        horizon=10, output_weight=(1e4,), terminal_output_weight=(1e4,),
        state_weight=(0.0, 1.0), terminal_state_weight=(0.0, 1.0), input_weight=(1e-2,),
        penalty_weight=1e2, penalty_limit=10.0,
    ),
    estimator_defaults=dict(
        q_state=(1e-4, 0.05), q_disturbance=(0.5,), q_disturbance_rate=(0.1,), r=(1e-3,),
        p0_state=(0.01, 0.5), p0_disturbance=(0.5,), p0_disturbance_rate=(0.1,), n_sub=2,
        disturbance_model="constant",
    ),
))


# --------------------------------------------------------------------------------------
# 4. The reference and the env
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SwingReference:
    """``theta_d(t) = c + a sin(w t + phi)`` with its rate and acceleration."""

    center: float = 0.3
    amplitude: float = 0.6
    frequency: float = 2.0
    phase: float = 0.0

    columns = ("theta", "omega", "alpha")
    tracking_columns = (0,)

    def sample(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        ph = self.frequency * t + self.phase
        a, w = self.amplitude, self.frequency
        return np.column_stack([self.center + a * np.sin(ph), a * w * np.cos(ph),
                                -a * w * w * np.sin(ph)])

    @classmethod
    def random(cls, rng: np.random.Generator) -> SwingReference:
        return cls(center=float(rng.uniform(-0.3, 0.6)), amplitude=float(rng.uniform(0.3, 0.8)),
                   frequency=float(rng.uniform(1.5, 2.5)), phase=float(rng.uniform(-np.pi, np.pi)))


class PendulumEnv(TrackingEnv):
    """Damped pendulum tracking a swing (an example plant, see the module docstring).

    ## Action
    ``Box(-1, 1, (1,))`` mapped to ``tau`` in [-10, 10] N*m.

    ## Observation (float32)
    Measured ``theta`` [rad] (noise std 1 mrad), then the preview rows of
    ``(theta_d, omega_d, alpha_d)``.

    ## Reward
    ``-min(|e / 0.05 rad|^2 + 0.01 a^2, 10)``; a termination (``"overspeed"``, |omega| > 12
    rad/s, or ``"numerical_divergence"``) also pays ``10 * 500``.

    ## Disturbance and friction
    ``|d0| <= 0.5`` N*m, ``|d1| <= 0.05`` N*m/s, ``std(w) = 0.05`` N*m; pivot friction
    :func:`pivot_friction`.

    ## Episode
    500 steps of 20 ms (10 s); starts at rest near the reference.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    plant = "pendulum"
    dt = 0.02
    default_episode_steps = 500
    default_substeps = 4
    measurement_std = np.array([1e-3])
    disturbance_spec = DisturbanceSpec((0.5,), (0.05,), (0.05,))
    error_scale = np.array([0.05])

    def _status_limits(self):
        return (SPEED_LIMIT,)

    def _reference_class(self):
        return SwingReference

    def _new_reference(self, options):
        if "reference" in options:
            if not isinstance(options["reference"], SwingReference):
                raise ValueError("reset option 'reference' must be a SwingReference")
            return options["reference"]
        if self.reference_randomization:
            return SwingReference.random(self.np_random)
        return SwingReference()

    def _initial_state(self, reference, row0):
        th0 = row0[0] + self.np_random.uniform(-0.05, 0.05)
        return np.array([th0, 0.0])

    def _draw(self):
        from nmpc_gym.envs.rendering import BLACK, GREY, LINK_COLOR

        length = self.params.l
        r = self._get_renderer((-1.5 * length, 1.5 * length, -1.5 * length, 1.5 * length),
                               "Pendulum")
        th = self.state[0]
        th_ref = self._reference_rows(self._k, 1)[0, 0]
        r.begin()
        tip_ref = 2 * length * np.array([math.sin(th_ref), -math.cos(th_ref)])
        tip = 2 * length * np.array([math.sin(th), -math.cos(th)])
        r.line((0.0, 0.0), tip_ref, GREY, 2)
        r.line((0.0, 0.0), tip, LINK_COLOR, 8)
        r.circle((0.0, 0.0), radius_px=6, color=BLACK)
        return r.finish()


if ENV_ID not in registry:
    register(id=ENV_ID, entry_point=PendulumEnv,
             max_episode_steps=PendulumEnv.default_episode_steps)

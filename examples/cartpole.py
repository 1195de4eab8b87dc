"""A plant written as equations, outside the package: a cart with a hanging pole.

This file uses only nmpc_gym's public API and writes no derivative by hand: the plant's
equations are sympy expressions (:func:`cartpole_equations`), from which
:func:`nmpc_gym.plants.symbolic.generate_plant` generates the compiled kernels (dynamics
with exact Jacobians, RK4 step, outputs, penalty, friction, status) and the CasADi form of
the reference solver, once (then they come from the cache). Importing it

1. declares the plant ``"cartpole"`` (its :class:`~nmpc_gym.plants.PlantSpec` and its NMPC
   + EKF defaults), which the NMPC, the EKF, the evaluation and the leaderboard read, and
2. registers the Gymnasium id ``cartpole_example/CartPole-v0``.

So, with nothing else written::

    import gymnasium as gym
    import examples.cartpole  # noqa: F401  (declares the plant and the env)
    from nmpc_gym.agents import NMPCPolicy

    env = gym.make("cartpole_example/CartPole-v0")
    policy = NMPCPolicy.for_env(env)          # NMPC + EKF on the new plant

and ``nmpc-gym evaluate --import examples.cartpole --env cartpole_example/CartPole-v0
--policy nmpc --policy zero`` evaluates it.

**The plant.** A cart of mass ``M`` on a horizontal rail, driven by a force ``F``, carries a
pole (mass ``m``, centre of mass at ``l`` from the pivot, inertia ``J`` about it) that
hangs from a pivot with viscous damping ``b``; ``theta`` is the pole's angle from the
downward vertical. The rail's friction ``h_f(v)`` is Coulomb + viscous (eq. 17 without the
Stribeck part), the input disturbance ``d`` adds to the force. From the Lagrangian::

    (M + m) a      + m l cos(theta) alpha = F + d - h_f(v) + m l sin(theta) omega^2
    m l cos(theta) a + (J + m l^2) alpha  = -m g l sin(theta) - b omega

State ``x = (x, theta, v, omega)`` [m, rad, m/s, rad/s], input ``F`` [N] in [-20, 20],
measured ``(x, theta)`` (two encoders), tracked output the cart position ``x``.

**The task.** A rest-to-rest move of the cart between two random positions on the rail
(:class:`RestToRest`: a quintic profile, 1.5 to 3 s long, after 0.5 s at rest), with the
pole's sway kept small (its reference is hanging at rest); the episode ends when the cart
leaves the rail (``|x| > 1.2 m``) or the pole spins (``|omega| > 20 rad/s``).
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields
from typing import Any, ClassVar

import numpy as np

from nmpc_gym.agents.estimator_settings import EstimatorSettings
from nmpc_gym.agents.ocp import NMPCSettings
from nmpc_gym.agents.tuning import PlantTuning
from nmpc_gym.envs import DisturbanceSpec, TrackingEnv
from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.plants.offers import PlantEnv
from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety
from nmpc_gym.plants.registry import register_plant
from nmpc_gym.plants.spec import PlantSpec
from nmpc_gym.plants.symbolic import Bound, PlantEquations, generate_plant

__all__ = ["CARTPOLE_SPEC", "CartPoleEnv", "CartPoleParams", "RestToRest",
           "cartpole_equations", "rail_friction"]

ENV_ID = "cartpole_example/CartPole-v0"
#: Half length of the rail [m]: the env ends the episode beyond it.
RAIL = 1.2
#: Pole speed [rad/s] beyond which the env ends the episode.
POLE_SPEED_LIMIT = 20.0
#: Where the NMPC's penalty starts [m] (and the reports' constraint).
PENALTY_LIMIT = 1.0
#: Input limits [N].
F_MAX = 20.0


# --------------------------------------------------------------------------------------
# 1. Parameters: one frozen dataclass (the equations name its fields)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CartPoleParams:
    """Cart and pole (SI units; a lab-sized rig)."""

    M: float = 1.0
    """Cart mass (with the drive's moving parts) [kg]."""
    m: float = 0.25
    """Pole mass [kg]."""
    l: float = 0.4  # noqa: E741
    """Distance from the pivot to the pole's centre of mass [m]."""
    J: float = 0.0133
    """Pole inertia about its centre of mass [kg*m^2] (a 0.8 m rod: m (2 l)^2 / 12)."""
    b: float = 0.005
    """Viscous damping of the pivot [N*m*s/rad]."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2]."""

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"CartPoleParams.{f.name} must be a number, got {v!r}")
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CartPoleParams.{f.name} must be finite and > 0, got {v}")

    def as_array(self) -> np.ndarray:
        """Packed for the kernels in field order."""
        return np.array(astuple(self), dtype=np.float64)


def rail_friction(smoothing_velocity: float = 0.01) -> LinearFrictionParams:
    """Rail friction of the cart: Coulomb 0.6 N (moving right) / 0.5 N (left), viscous
    1.5 N*s/m, no Stribeck part; ``smoothing_velocity`` [m/s] of the switch."""
    return LinearFrictionParams(
        coulomb_pos=(0.6,), coulomb_neg=(0.5,), viscous_pos=(1.5,), viscous_neg=(1.5,),
        stribeck_pos=(0.0,), stribeck_neg=(0.0,), stribeck_velocity=(1.0,),
        smoothing_velocity=smoothing_velocity,
    )


# --------------------------------------------------------------------------------------
# 2. The equations (sympy) and the kernels generated from them
# --------------------------------------------------------------------------------------
def cartpole_equations(s) -> PlantEquations:
    """The cart-pole in the symbols ``s`` (:class:`~nmpc_gym.plants.symbolic.PlantSymbols`):
    the mass-matrix form of the module docstring, rail friction at the cart speed."""
    import sympy as sp

    ct, st = sp.cos(s.theta), sp.sin(s.theta)
    mass = [[s.M + s.m, s.m * s.l * ct],
            [s.m * s.l * ct, s.J + s.m * s.l**2]]
    forces = [s.F - s.friction(0, s.v) + s.m * s.l * st * s.omega**2,
              -s.m * s.g * s.l * st - s.b * s.omega]
    return PlantEquations(
        rhs=[s.v, s.omega], mass_matrix=mass, forces=forces,
        measured={"x": s.x, "theta": s.theta}, tracked={"x": s.x},
        penalty=[Bound(s.x, lower=-s.limit, upper=s.limit)],
        status=[("rail_end", sp.Abs(s.x)), ("pole_overspeed", sp.Abs(s.omega))],
    )


GENERATED = generate_plant(cartpole_equations, name="cartpole",
                           states=("x", "theta", "v", "omega"), inputs=("F",),
                           params_cls=CartPoleParams)


# --------------------------------------------------------------------------------------
# 3. The Python pieces of the description: safe action, feedforward, state estimate
# --------------------------------------------------------------------------------------
def _safe_input(params: CartPoleParams, x, x_hold=None) -> np.ndarray:
    """A position hold: ``F = -20 N/m (x - x_hold) - 10 N*s/m v`` within the limits."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (4,) or not np.isfinite(x).all():
        raise ValueError(f"x must be 4 finite numbers (x, theta, v, omega), got {x!r}")
    hold = x[0] if x_hold is None else float(np.asarray(x_hold, dtype=np.float64)[0])
    return np.clip(np.array([-20.0 * (x[0] - hold) - 10.0 * x[2]]), -F_MAX, F_MAX)


def _initial_input(params: CartPoleParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """The force of the reference's acceleration with the pole hanging at rest, plus the
    rail friction at the reference speed (the controller's own params and friction)."""
    c = {n: i for i, n in enumerate(columns)}
    v, a = rows[:, c["v"]], rows[:, c["a"]]
    h = np.array([fk(float(vi), fp, 0)[0] for vi in v])
    return ((params.M + params.m) * a + h)[:, None]


def _estimate_state(params: CartPoleParams, y, x_guess=None) -> np.ndarray:
    """Positions from the encoders; speeds from ``x_guess`` (the reference's), else 0."""
    x = np.zeros(4)
    x[:2] = np.asarray(y, dtype=np.float64)[:2]
    if x_guess is not None:
        x[2:] = np.asarray(x_guess, dtype=np.float64)[2:]
    return x


_UNITS = {"x": ("m", "cart position on the rail"), "theta": ("rad", "pole angle from the "
          "downward vertical"), "v": ("m/s", "cart speed"), "omega": ("rad/s", "pole speed"),
          "F": ("N", "drive force on the cart")}

CARTPOLE_SPEC = PlantSpec(
    **GENERATED.spec_fields(_UNITS),
    description="cart with a hanging pole, Coulomb-viscous rail friction (example plant "
                "from equations)",
    u_low=(-F_MAX,),
    u_high=(F_MAX,),
    plant_friction=rail_friction,
    controller_friction=lambda: rail_friction(0.05),
    feedforward=Feedforward(_initial_input),
    estimation=Estimation(_estimate_state, guess_columns=("x", "theta", "v", "omega")),
    safety=Safety(_safe_input, termination_reasons=GENERATED.termination_reasons,
                  state_bounds=(1e3, 1e4, 1e3, 1e4)),
    report=ReportMetric(
        "rail", "m", f"|x| > {PENALTY_LIMIT} m (the env ends at {RAIL} m)",
        lambda params, states, errors: np.abs(np.atleast_2d(states)[:, 0]) - PENALTY_LIMIT,
        penalty_limit_description="cart position beyond which the NMPC pays [m]",
    ),
)

#: The NMPC + EKF defaults: N = 10 samples (0.5 s, about a third of the pole's period),
#: the cart position weighted 1e4 m^-2, the pole's angle and the speeds against the
#: reference (hanging at rest), the force's deviation from the feedforward 1e-3 N^-2;
#: the EKF estimates a constant force disturbance.
TUNING = PlantTuning(
    nmpc=NMPCSettings(
        ny=1, nx=4, nu=1, horizon=10,
        output_weight=(1e4,), terminal_output_weight=(1e4,),
        state_weight=(0.0, 20.0, 1.0, 0.5), terminal_state_weight=(0.0, 20.0, 1.0, 0.5),
        input_weight=(1e-3,), penalty_weight=1e3, penalty_limit=PENALTY_LIMIT,
    ),
    estimator=EstimatorSettings(
        q_state=(1e-3, 1e-3, 0.5, 1.0), q_disturbance=(1.0,), q_disturbance_rate=(0.3,),
        r=(1e-4, 1e-3), p0_state=(0.01, 0.05, 0.1, 0.2), p0_disturbance=(1.0,),
        p0_disturbance_rate=(0.3,), n_sub=5, disturbance_model="constant",
    ),
)


# --------------------------------------------------------------------------------------
# 4. The reference and the env
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RestToRest:
    """A rest-to-rest move of the cart from ``start`` to ``end`` [m], beginning at
    ``delay`` [s] and lasting ``duration`` [s], on the quintic ``s(tau) = 10 tau^3 -
    15 tau^4 + 6 tau^5`` (zero speed and acceleration at both ends); the pole's reference
    is hanging at rest. Columns ``(x, theta, v, omega, a)`` [m, rad, m/s, rad/s, m/s^2]."""

    start: float = -0.4
    end: float = 0.4
    duration: float = 2.0
    delay: float = 0.5

    columns = ("x", "theta", "v", "omega", "a")
    tracking_columns = (0,)

    def __post_init__(self):
        for name in ("start", "end", "duration", "delay"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RestToRest.{name} must be a finite number, got {v!r}")
        if not (abs(self.start) <= PENALTY_LIMIT and abs(self.end) <= PENALTY_LIMIT):
            raise ValueError(f"RestToRest.start and .end must be on the rail's usable part "
                             f"[-{PENALTY_LIMIT}, {PENALTY_LIMIT}] m, got {self.start}, "
                             f"{self.end}")
        if self.duration <= 0 or self.delay < 0:
            raise ValueError(f"RestToRest needs duration > 0 and delay >= 0 [s], got "
                             f"{self.duration}, {self.delay}")

    def sample(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        T, dx = self.duration, self.end - self.start
        tau = np.clip((t - self.delay) / T, 0.0, 1.0)
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / T**2
        zero = np.zeros_like(t)
        return np.column_stack([self.start + dx * s, zero, dx * ds, zero, dx * dds])

    @classmethod
    def random(cls, rng: np.random.Generator) -> RestToRest:
        """Start and end in [-0.7, 0.7] m at least 0.3 m apart, 1.5 to 3 s long."""
        a = float(rng.uniform(-0.7, 0.7))
        b = float(rng.uniform(-0.7, 0.7))
        while abs(b - a) < 0.3:
            b = float(rng.uniform(-0.7, 0.7))
        return cls(start=a, end=b, duration=float(rng.uniform(1.5, 3.0)))


class CartPoleEnv(TrackingEnv):
    """A cart with a hanging pole moving rest to rest (an example plant from equations,
    see the module docstring).

    ## Action
    ``Box(-1, 1, (1,))`` mapped to ``F`` in [-20, 20] N.

    ## Observation (float32)
    Measured ``(x, theta)`` [m, rad] (noise stds 0.1 mm, 1 mrad), then the preview rows of
    ``(x_d, theta_d, v_d, omega_d, a_d)``.

    ## Reward
    The package's dense reward on the cart's position error in scales of 1 cm.

    ## Disturbance and friction
    ``|d0| <= 1`` N, ``|d1| <= 0.3`` N/s, ``std(w) = 0.2`` N on the force; rail friction
    :func:`rail_friction`.

    ## Episode
    120 steps of 50 ms (6 s); starts at rest near the move's start, the pole within
    0.05 rad of hanging; ends when ``|x| > 1.2`` m (``"rail_end"``) or ``|omega| > 20``
    rad/s (``"pole_overspeed"``).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    plant = "cartpole"
    dt = 0.05
    default_episode_steps = 120
    default_substeps = 5
    measurement_std = np.array([1e-4, 1e-3])
    disturbance_spec = DisturbanceSpec((1.0,), (0.3,), (0.2,))
    error_scale = np.array([0.01])

    def _status_limits(self):
        return (RAIL, POLE_SPEED_LIMIT)

    def _reference_class(self):
        return RestToRest

    def _new_reference(self, options):
        if "reference" in options:
            if not isinstance(options["reference"], RestToRest):
                raise ValueError("reset option 'reference' must be a RestToRest")
            return options["reference"]
        if self.reference_randomization:
            return RestToRest.random(self.np_random)
        return RestToRest()

    def _initial_state(self, reference, row0):
        x0 = row0[0] + self.np_random.uniform(-0.02, 0.02)
        th0 = self.np_random.uniform(-0.05, 0.05)
        return np.array([x0, th0, 0.0, 0.0])

    def _draw(self):
        from nmpc_gym.envs.rendering import BLACK, GREY, LINK_COLOR

        length = 2.0 * self.params.l
        r = self._get_renderer((-RAIL - 0.3, RAIL + 0.3, -1.3 * length, 0.6 * length),
                               "CartPole")
        x, th = self.state[0], self.state[1]
        x_ref = self._reference_rows(self._k, 1)[0, 0]
        r.begin()
        r.line((-RAIL, 0.0), (RAIL, 0.0), GREY, 2)
        r.line((x_ref, -0.05), (x_ref, 0.05), GREY, 2)
        w, h = 0.15, 0.06
        r.polygon([(x - w, -h), (x + w, -h), (x + w, h), (x - w, h)], BLACK)
        tip = (x + length * math.sin(th), -length * math.cos(th))
        r.line((x, 0.0), tip, LINK_COLOR, 6)
        r.circle((x, 0.0), radius_px=5, color=GREY)
        return r.finish()


register_plant(
    CARTPOLE_SPEC, name="cartpole",
    env=PlantEnv(ENV_ID, CartPoleEnv, max_episode_steps=CartPoleEnv.default_episode_steps),
    tuning=TUNING,
)

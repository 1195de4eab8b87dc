"""A plant added from outside the package: a damped pendulum tracking a swing.

This file uses only nmpc_gym's public API. Importing it declares, in one
:func:`~nmpc_gym.plants.registry.register_plant` call at its end, the plant ``"pendulum"``
and everything it offers, at parity with the shipped plants:

1. its description (:class:`~nmpc_gym.plants.PlantSpec`), which the NMPC, the EKF, the
   evaluation and the reports read;
2. its Gymnasium env ``pendulum_example/Pendulum-v0`` (registered on declaration), with
   the native vector env (``gym.make_vec(id, n, vectorization_mode="vector_entry_point")``)
   and reference-relative features (``observation="relative"``: :func:`pendulum_features`);
3. its NMPC + EKF defaults (:data:`TUNING`, checked against the spec's sizes), its
   classical baseline (:class:`PendulumPD`: PD + gravity compensation, policy
   ``baseline``), its episode figure (:func:`plot_pendulum`), its ``mismatch`` scenario
   (the bob 30 % heavier) and its robustness sweep ``bob_mass@<kg>``.

So, with nothing else written::

    import gymnasium as gym
    import examples.pendulum  # noqa: F401  (registers the plant and the env)
    from nmpc_gym.agents import NMPCPolicy

    env = gym.make("pendulum_example/Pendulum-v0")
    policy = NMPCPolicy.for_env(env)          # NMPC + EKF on the new plant

and ``nmpc-gym evaluate --import examples.pendulum --env pendulum_example/Pendulum-v0
--policy nmpc --policy baseline --scenario mismatch`` evaluates it; ``nmpc-gym robustness
--import examples.pendulum --env pendulum --sweep bob_mass`` sweeps it.

The plant: a rigid pendulum on a pivot with a motor, angle ``theta`` from the downward
vertical, pivot friction of the Coulomb + viscous form of eq. (17) and an input
disturbance ``d`` on the motor torque::

    J ddtheta = u + d - h_f(dtheta) - m g l sin(theta),      J = m l^2 + J0

State ``x = (theta, omega)``, input ``u = tau`` (one motor), measured ``y = theta`` (an
encoder), tracked output ``theta``.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields, replace
from typing import Any, ClassVar

import numpy as np
from numba import njit

from nmpc_gym.agents.baselines import BaselinePolicy
from nmpc_gym.agents.estimator_settings import EstimatorSettings
from nmpc_gym.agents.ocp import NMPCSettings
from nmpc_gym.agents.tuning import PlantTuning
from nmpc_gym.envs import DisturbanceSpec, TrackingEnv
from nmpc_gym.envs.features import bound, filter_rates, previous_action
from nmpc_gym.figures import check_arrays, column, new_figure, steps
from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.plants.offers import Baseline, Mismatch, PlantEnv, Sweep, Training
from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety, Signal
from nmpc_gym.plants.registry import register_plant
from nmpc_gym.plants.spec import PlantKernels, PlantSpec, measure_first_states, track_first_states

__all__ = ["PENDULUM_SPEC", "TUNING", "PendulumEnv", "PendulumPD", "PendulumParams",
           "SwingReference", "pendulum_feature_names", "pendulum_features", "plot_pendulum"]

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


PENDULUM_SPEC = PlantSpec(
    name="pendulum",
    description="damped pendulum with Coulomb-viscous pivot friction (example plant)",
    params_cls=PendulumParams,
    states=(Signal("theta", "rad", "angle from the downward vertical"),
            Signal("omega", "rad/s", "angular speed")),
    inputs=(Signal("tau", "N*m", "motor torque"),),
    outputs=(Signal("theta", "rad", "encoder"),),
    tracked=(Signal("theta", "rad"),),
    u_low=(-10.0,),
    u_high=(10.0,),
    # no `step`: the simulator integrates `rhs` with the generic compiled RK4
    kernels=PlantKernels(
        rhs=pendulum_rhs, rhs_jac=pendulum_rhs_jac, track=track_first_states,
        measure=measure_first_states, penalty=pendulum_penalty,
        friction_acting=pendulum_friction_acting, status=pendulum_status,
    ),
    work_size=1,
    n_penalty=1,
    plant_friction=pivot_friction,
    controller_friction=lambda: pivot_friction(0.05),
    feedforward=Feedforward(_initial_input),
    estimation=Estimation(_estimate_state, guess_columns=("theta", "omega")),
    safety=Safety(_safe_input, termination_reasons=("overspeed",)),
    report=ReportMetric(
        "speed", "rad/s", "|omega| > 10 rad/s (the env ends at 12)",
        lambda params, states, errors: np.abs(np.atleast_2d(states)[:, 1]) - 10.0,
        penalty_limit_description="speed beyond which the NMPC pays [rad/s]",
    ),
)


# --------------------------------------------------------------------------------------
# 4. The relative features (observation="relative"), the reference and the env
# --------------------------------------------------------------------------------------
ERR_SCALE, VEL_SCALE, ACC_SCALE = 0.05, 5.0, 50.0  # rad, rad/s, rad/s^2 that map to 1


@njit(cache=True)
def pendulum_features(y, table, r0, mem, a, fstat, obs, j0):
    """``(theta_d - theta) / 0.05 rad`` at the P preview points, ``omega_d``, ``alpha_d``,
    the filtered rate estimate and its error to ``omega_d``, ``sin theta``, ``cos theta``,
    the previous action (the kernel signature of :mod:`nmpc_gym.envs.features`)."""
    P, stride, dt, beta = int(fstat[0]), int(fstat[1]), fstat[2], fstat[3]
    filter_rates(y, mem, 1, dt, beta)
    j = j0
    for r in range(P):
        obs[j] = bound((table[r0 + r * stride][0] - y[0]) / ERR_SCALE)
        j += 1
    row = table[r0]
    obs[j] = bound(row[1] / VEL_SCALE)
    obs[j + 1] = bound(row[2] / ACC_SCALE)
    obs[j + 2] = bound(mem[2] / VEL_SCALE)
    obs[j + 3] = bound((row[1] - mem[2]) / VEL_SCALE)
    obs[j + 4] = math.sin(y[0])
    obs[j + 5] = math.cos(y[0])
    previous_action(a, obs, j + 6)


def pendulum_feature_names(preview: int, nu: int) -> tuple[str, ...]:
    """Names of :func:`pendulum_features`."""
    names = [f"e_theta[{r}]" for r in range(preview)]
    names += ["omega_d", "alpha_d", "omega_est", "e_omega", "sin_theta", "cos_theta"]
    return tuple(names + [f"a_prev{i + 1}" for i in range(nu)])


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
    feature_kernel = staticmethod(pendulum_features)
    feature_names_of = staticmethod(pendulum_feature_names)
    velocity_filter_tau = 0.05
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


# --------------------------------------------------------------------------------------
# 5. Tuning, classical baseline, figure, scenarios: declared with the plant
# --------------------------------------------------------------------------------------
#: The NMPC + EKF defaults (checked against the spec's sizes when registered).
TUNING = PlantTuning(
    nmpc=NMPCSettings(
        ny=1, nx=2, nu=1,
        horizon=10, output_weight=(1e4,), terminal_output_weight=(1e4,),
        state_weight=(0.0, 1.0), terminal_state_weight=(0.0, 1.0), input_weight=(1e-2,),
        penalty_weight=1e2, penalty_limit=10.0,
    ),
    estimator=EstimatorSettings(
        q_state=(1e-4, 0.05), q_disturbance=(0.5,), q_disturbance_rate=(0.1,), r=(1e-3,),
        p0_state=(0.01, 0.5), p0_disturbance=(0.5,), p0_disturbance_rate=(0.1,), n_sub=2,
        disturbance_model="constant",
    ),
)


class PendulumPD(BaselinePolicy):
    """PD plus gravity and inertia feedforward from the controller's own nominal params:
    ``tau = J (alpha_d + kd (omega_d - omega^) + kp (theta_d - theta)) + m g l sin(theta)
    + h_f(omega_d)``, ``omega^`` the backward difference of the measured angle.

    :param params: the controller's nominal :class:`PendulumParams`.
    :param omega_n: closed-loop natural frequency [rad/s] (``kp = omega_n^2``).
    :param zeta: damping ratio (``kd = 2 zeta omega_n``).
    """

    plant = "pendulum"
    required_columns = ("theta", "omega", "alpha")

    def __init__(self, layout, params: PendulumParams | None = None, omega_n: float = 15.0,
                 zeta: float = 1.0):
        super().__init__(layout)
        self.params = PENDULUM_SPEC.check_params(params)
        if not (omega_n > 0 and zeta > 0):
            raise ValueError(f"need omega_n > 0 and zeta > 0, got {omega_n}, {zeta}")
        self.kp, self.kd = omega_n**2, 2.0 * zeta * omega_n
        self.friction = PENDULUM_SPEC.friction_for(PENDULUM_SPEC.controller_friction())
        self._cols = [layout.column(c) for c in self.required_columns]

    def _control(self, i, y, preview, memory):
        th_d, om_d, al_d = preview[0][self._cols]
        th = float(y[0])
        om = om_d if "theta" not in memory else (th - memory["theta"]) / self.layout.dt
        memory["theta"] = th
        P = self.params
        J = P.m * P.l**2 + P.J0
        tau = J * (al_d + self.kd * (om_d - om) + self.kp * (th_d - th))
        tau += P.m * P.g * P.l * math.sin(th) + self.friction.torque(np.array([om_d]))[0]
        return np.array([tau])


def plot_pendulum(time, states, references, inputs, tracking_error, reference_columns,
                  title="", params=None):
    """The pendulum's episode figure: the angle against the swing, the tracking error
    [mrad] and the motor torque (``params`` is not used)."""
    t, x, r, u, e = check_arrays(time, states, references, inputs, tracking_error)
    fig = new_figure(3, 1, (7.0, 7.0), title)
    ax_th, ax_e, ax_u = fig.axes
    ax_th.plot(t, x[:, 0], color="C0", label=r"$\theta$")
    ax_th.plot(t, r[:, column(reference_columns, "theta")], "k--", lw=1.0,
               label=r"$\theta_d$ (reference)")
    ax_th.set_ylabel(r"$\theta$ [rad]")
    ax_th.legend(loc="best", fontsize="small")
    ax_e.plot(t, 1e3 * e[:, 0], color="C1")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_ylabel(r"$\theta - \theta_d$ [mrad]")
    steps(ax_u, t, u[:, 0], color="C2")
    ax_u.set_ylabel(r"$\tau$ [N$\cdot$m]")
    ax_u.set_xlabel("time [s]")
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    return fig


# --------------------------------------------------------------------------------------
# 6. The one declaration: the spec and everything the plant offers
# --------------------------------------------------------------------------------------
register_plant(
    PENDULUM_SPEC,
    env=PlantEnv(ENV_ID, PendulumEnv, max_episode_steps=PendulumEnv.default_episode_steps),
    baseline=Baseline("pd-gravity", PendulumPD.for_env),
    plot=plot_pendulum,
    # the bob 30 % heavier than the controllers' 1 kg
    mismatch=Mismatch(lambda p: replace(p, m=1.3 * p.m), "pendulum mass +30 % (1.3 kg)"),
    sweeps=(Sweep("bob_mass", "pendulum mass [kg]", (0.5, 1.0, 1.5, 2.0), 1.0,
                  lambda spec, v: {"params": replace(spec.params_cls(), m=v)}),),
    tuning=TUNING,
    training=Training(episode_steps=500),
)

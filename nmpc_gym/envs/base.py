"""Machinery shared by every tracking environment.

A :class:`TrackingEnv` holds the true plant (its own params instance), integrates it with
the plant description's RK4 step (:mod:`nmpc_gym.plants.spec`) over each sample ``dt``
with the input held, adds the input disturbance and friction, measures the outputs with
noise, and tracks a reference that it previews in the observation. A subclass names its
plant (``plant = "crane"``, a registered spec) and supplies the episode-specific pieces:
the reference, the initial state, the state limits, the feature kernel, the drawing (see
the methods marked "subclass API"). The simulation itself is the one compiled step of
:mod:`nmpc_gym.envs._kernels`, specialised to the plant.

Observation layout (float32, 1-D)::

    obs = [ y_meas (ny) | reference rows for steps k, k+1, ..., k+P-1 (P x n_ref, row-major)
            | features (n_f; observation="relative" only) ]

``env.unwrapped.plant`` (the plant's registered name), ``dt``, ``u_low``, ``u_high``,
``measurement_slice``, ``preview_slice``, ``preview_shape``, ``reference_columns``,
``feature_slice`` and ``feature_names`` describe it, so a policy can read the layout from
the env. The reference's first columns are the tracked outputs (the spec's
``tracked_names``). The features (:mod:`nmpc_gym.envs.features`) are bounded,
reference-relative functions of the measurement, the preview and the previous action,
for policies that learn; they carry nothing the first two parts do not.

Reward per sample (``reward="dense"``, the default), with ``s = e / reward_scale`` the
tracking error after the step (``info["tracking_error"]``) in reward scales and ``a`` the
normalised input::

    r = 0.5 max(0, 1 - |s| / 20) + 0.5 exp(-|s|^2) - 0.01 |a|^2 / nu     (in [-0.01, 1])

dense at every error (a slope up to 20 reward scales, a peak at 0) and without a
termination penalty: an episode that ends early simply collects no more reward.
``reward_scale`` (per tracked output, in its unit; a number applies to every output) is
the env's ``error_scale`` unless given: a smaller one sharpens the peak for an agent that
tracks within an error scale already (the crane's 5 mm reward is within 6 % of its
maximum at 1.25 mm). It changes the reward only, never ``info["cost"]`` or the tracking
error.
``reward="cost"`` is the capped quadratic cost ``-min(|e / error_scale|^2 + 0.01 |a|^2,
cost_cap)``
with ``termination_penalty = cost_cap * default_episode_steps`` on a termination (the
first releases). Either way ``info["cost"]`` is the uncapped quadratic cost
``|e / error_scale|^2 + 0.01 |a|^2`` of the step (the leaderboard's metrics use the
tracking error).

Actions: ``action="plain"`` maps ``a`` in [-1, 1] to ``[u_low, u_high]``;
``action="residual"`` adds ``a`` (in units of half the input range) to the feedforward
input of the plant's nominal model (``feedforward_params``, the plant's default params
unless given, never the true ones): the spec's ``initial_input`` at the state estimated
from the last measurement (arm: gravity compensation; crane: flatness torques of the
plan; robot: the reference's ``(v_r, omega_r)``; each with its friction compensation).
``control_steps`` holds one action (and input) for that many samples; the step's reward is the mean
of its samples' rewards, ``info["samples"]`` holds per-sample arrays, and the env ends the
episode (``truncated``) after ``default_episode_steps`` samples.

Numeric options are bounded so that every observation stays a finite float32 and a step
stays cheap (a ``ValueError`` names the range): ``disturbance_scale`` and ``noise_scale``
in ``[0, MAX_SCALE]`` (1e6), ``reward_scale`` within a factor ``MAX_REWARD_SCALE_RATIO``
(1e6) of the error scale, ``substeps`` in ``[1, MAX_SUBSTEPS]`` (1000), and
``preview_steps`` and ``control_steps`` at most the episode's ``default_episode_steps``
samples (a longer hold or preview only reaches past the episode's end; a held step stops
at the end of the episode), and the features' preview points ``(preview_steps - 1) *
control_steps`` samples ahead within ``MAX_PREVIEW_EPISODES`` (100) episodes.

An env pickles by value (``pickle``, ``cloudpickle``; e.g. to a process pool): its plant
description travels by its registered name, its compiled entry points (caches) are bound
again on first use, and the copy continues bit for bit like the original.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from nmpc_gym._numba import bind
from nmpc_gym.envs._kernels import (
    EnvConstants,
    episode_block,
    no_features,
    pack_static,
    saved_memory,
    scratch_size,
    tracking_env_reset,
    tracking_env_step,
    tracking_env_steps_held,
)
from nmpc_gym.envs.disturbance import DisturbanceSpec, InputDisturbance
from nmpc_gym.envs.features import FEATURE_MEMORY, feature_constants
from nmpc_gym.envs.seeding import np_random as seeded_np_random
from nmpc_gym.envs.status import StepCode, termination_reason
from nmpc_gym.models.friction import (
    FRICTION_MODELS,
    LinearFrictionParams,
    TakagiSugenoFriction,
    friction_arrays,
    no_friction,
)
from nmpc_gym.plants.spec import DEFAULT, PlantSpec, get_plant
from nmpc_gym.scaling import input_to_action
from nmpc_gym.validation import check_bool, check_choice, check_int, check_number, check_vector

__all__ = ["TrackingEnv"]

COMMON_RESET_OPTIONS = ("state", "reference", "disturbance")
OBSERVATION_MODES = ("relative", "raw")
ACTION_MODES = ("plain", "residual")
REWARD_MODES = ("dense", "cost")
#: Error scales over which the dense reward's linear part falls from 0.5 to 0.
DENSE_REWARD_RANGE = 20.0
_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
#: Largest ``disturbance_scale`` and ``noise_scale``: a multiple of the documented
#: disturbance and noise whose measurements stay far inside the float32 range.
MAX_SCALE = 1e6
#: ``reward_scale`` lies within this factor of the env's error scale.
MAX_REWARD_SCALE_RATIO = 1e6
#: Largest ``substeps`` (RK4 steps per sample).
MAX_SUBSTEPS = 1000
#: The features' preview points (``control_steps`` samples apart) reach at most this many
#: episodes ahead (the reference rows a reset samples).
MAX_PREVIEW_EPISODES = 100
#: Steps of standard-normal draws (disturbance noise, measurement noise) taken from
#: ``np_random`` at once; each episode starts a new block.
NOISE_BLOCK = 128
_NO_OPTIONS: dict = {}
#: The step codes as the step's ``out[-1]`` holds them (floats: compared without IntEnum).
_RUNNING = float(StepCode.RUNNING)
_REFUSED = float(StepCode.REFUSED_ACTION)
_NO_DISTURBANCE: dict = {}


class TrackingEnv(gym.Env):
    """Base class; see the module docstring and each environment's docstring."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    # set by subclasses
    plant: ClassVar[str]
    """Name of the plant's registered description (``nmpc_gym.plants.get_plant``)."""
    dt: float
    default_episode_steps: int
    default_substeps: int
    measurement_std: np.ndarray
    disturbance_spec: DisturbanceSpec
    error_scale: np.ndarray
    effort_weight: float = 0.01
    cost_cap: float = 10.0
    max_tracking_error: float = math.inf
    """The episode ends with ``"reference_lost"`` when ``|e|`` exceeds it (inf: never)."""
    extra_reset_options: ClassVar[tuple[str, ...]] = ()
    feature_kernel: ClassVar[Any] = None
    """Compiled feature kernel (:mod:`nmpc_gym.envs.features`); ``None``: no features."""
    feature_names_of: ClassVar[Any] = None
    """``f(P, nu)``: the names of the feature kernel's outputs."""
    velocity_filter_tau: ClassVar[float] = 0.05
    """Time constant [s] of the features' velocity filter."""
    reset_cache: ClassVar[bool] = False
    """Whether ``reset(seed=s)`` without options, with the seed of the last such reset,
    restores what that reset set (state, generator state, reference, tables, constants,
    buffers, observation and info) instead of computing it again: the same numbers, for
    an env whose reset is a function of the seed alone (the hooks draw from
    ``np_random`` only and the reference objects never change; the arm's), a replay of
    seeded episodes pays a fraction of a reset."""
    #: Which plant this env is, as a label (not its parameters): ``"default"`` for the
    #: registered plant; the evaluation sets a scenario's name where the scenario changes
    #: the plant's dynamics. Controllers that learned a model from a plant's data (the
    #: ``nmpc-learned`` agent) choose it by this label.
    plant_variant: str = "default"
    reset_rows: ClassVar[int] = 32
    """Rows of the reference a reset samples beyond the preview (the
    table grows on demand; random actions end many episodes within a few steps)."""

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        params=None,
        friction: bool | LinearFrictionParams | TakagiSugenoFriction | None = True,
        disturbance: bool = True,
        measurement_noise: bool = True,
        disturbance_scale: float = 1.0,
        noise_scale: float = 1.0,
        preview_steps: int = 11,
        reference_randomization: bool = True,
        substeps: int | None = None,
        observation: str = "relative",
        action: str = "plain",
        control_steps: int = 1,
        reward: str = "dense",
        reward_scale=None,
        feedforward_params=None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        spec: PlantSpec = get_plant(self.plant)
        self.plant_spec = spec
        self.params = spec.check_params(params)
        self.model = self._make_model(self.params)
        self._init_friction(friction)
        self.disturbance_enabled = check_bool("disturbance", disturbance)
        self.measurement_noise_enabled = check_bool("measurement_noise", measurement_noise)
        scale = (" (a multiple of the documented size; larger ones overflow the float32 "
                 "observations)")
        self.disturbance_scale = check_number("disturbance_scale", disturbance_scale,
                                              minimum=0.0, maximum=MAX_SCALE, why=scale)
        self.noise_scale = check_number("noise_scale", noise_scale, minimum=0.0,
                                        maximum=MAX_SCALE, why=scale)
        episode = self.default_episode_steps
        samples = f" (the episode's {episode} samples of {self.dt:g} s)"
        self.preview_steps = check_int("preview_steps", preview_steps, minimum=1,
                                       maximum=episode, why=samples)
        self.reference_randomization = check_bool(
            "reference_randomization", reference_randomization
        )
        self.substeps = check_int(
            "substeps", self.default_substeps if substeps is None else substeps, minimum=1,
            maximum=MAX_SUBSTEPS, why=" (RK4 steps per sample)",
        )
        self.observation_mode = check_choice("observation", observation, OBSERVATION_MODES)
        self.action_mode = check_choice("action", action, ACTION_MODES)
        self.reward_mode = check_choice("reward", reward, REWARD_MODES)
        if reward_scale is not None and self.reward_mode != "dense":
            raise ValueError("reward_scale applies to reward='dense' only (the capped "
                             f"cost of reward={self.reward_mode!r} uses error_scale)")
        self.reward_scale = np.array(self._check_reward_scale(reward_scale, spec.n_tracked))
        self.reward_scale.setflags(write=False)  # packed into the step's constants
        self.control_steps = check_int("control_steps", control_steps, minimum=1,
                                       maximum=episode, why=samples)
        ahead = (self.preview_steps - 1) * self.control_steps
        if ahead > MAX_PREVIEW_EPISODES * episode:
            raise ValueError(
                f"preview_steps={self.preview_steps} with control_steps={self.control_steps}: "
                f"the features' preview points, control_steps samples apart, reach {ahead} "
                f"samples ahead, more than {MAX_PREVIEW_EPISODES} episodes "
                f"({MAX_PREVIEW_EPISODES * episode} samples); use fewer preview steps or a "
                "shorter hold"
            )
        self.control_period = self.control_steps * self.dt
        self.feedforward_params = (spec.params_cls() if feedforward_params is None
                                   else spec.check_params(feedforward_params))
        if self.action_mode == "residual":
            ff = spec.controller_friction()
            self._ff_fk, self._ff_fp = (no_friction(spec.nu) if ff is None
                                        else friction_arrays(ff))
        self._disturbance = InputDisturbance(
            self.disturbance_spec.scaled(self.disturbance_scale), self.disturbance_enabled
        )
        self._noise_std = (
            self.noise_scale * np.asarray(self.measurement_std, dtype=np.float64)
            if self.measurement_noise_enabled
            else np.zeros(spec.ny)
        )
        self.u_low = np.array(spec.u_low, dtype=np.float64)
        self.u_high = np.array(spec.u_high, dtype=np.float64)
        self._p = self.params.as_array()

        self._init_layout()
        self._init_kernel_constants()
        self.state: np.ndarray | None = None
        self.reference = None
        self._ref_table: np.ndarray | None = None
        self._k = 0
        self._terminated = False
        self._renderer = None

    def _check_reward_scale(self, reward_scale, n_tracked: int) -> np.ndarray:
        """``reward_scale`` as a positive vector per tracked output (``None``: the error
        scale)."""
        if reward_scale is None:
            return np.asarray(self.error_scale, dtype=np.float64)
        what = (f"reward_scale (the dense reward's error scale per tracked output, a positive "
                f"number or {n_tracked} of them)")
        if np.ndim(reward_scale) == 0 and not isinstance(reward_scale, (str, bytes)):
            scale = np.full(n_tracked, check_number(what, reward_scale, minimum=0.0,
                                                    exclusive_minimum=True))
        else:
            scale = check_vector(what, reward_scale, n_tracked, minimum=0.0,
                                 exclusive_minimum=True)
        error_scale = np.broadcast_to(np.asarray(self.error_scale, dtype=np.float64),
                                      (n_tracked,))
        lo, hi = error_scale / MAX_REWARD_SCALE_RATIO, error_scale * MAX_REWARD_SCALE_RATIO
        if np.any(scale < lo) or np.any(scale > hi):
            raise ValueError(
                f"{what} must be within a factor {MAX_REWARD_SCALE_RATIO:g} of the error "
                f"scale {error_scale.tolist()}: in [{lo.tolist()}, {hi.tolist()}], got "
                f"{scale.tolist()}"
            )
        return scale

    def _init_friction(self, friction) -> None:
        spec = self.plant_spec
        if isinstance(friction, FRICTION_MODELS):
            if friction.n_joints != spec.nu:
                raise ValueError(
                    f"friction params must have {spec.nu} joints, got {friction.n_joints}"
                )
            self.friction_params = friction
        elif friction is DEFAULT:  # the plant's documented friction (as True)
            self.friction_params = spec.plant_friction()
        elif friction is not None and check_bool("friction", friction):
            self.friction_params = spec.plant_friction()
        else:  # False or None: no friction
            self.friction_params = None
        self.friction_enabled = self.friction_params is not None
        self._fk, self._fp = (no_friction(spec.nu) if self.friction_params is None
                              else friction_arrays(self.friction_params))

    def _init_layout(self) -> None:
        """Observation and action spaces and the public layout attributes."""
        spec = self.plant_spec
        ref_cls = self._reference_class()
        self.reference_columns = tuple(ref_cls.columns)
        self.tracking_columns = tuple(range(spec.n_tracked))
        if self.reference_columns[: spec.n_tracked] != spec.tracked_names:
            raise TypeError(
                f"the reference's first columns {self.reference_columns[:spec.n_tracked]} "
                f"must be the tracked outputs {spec.tracked_names}"
            )
        n_ref = len(self.reference_columns)
        ny = spec.ny
        self.measurement_slice = slice(0, ny)
        self.preview_slice = slice(ny, ny + self.preview_steps * n_ref)
        self.preview_shape = (self.preview_steps, n_ref)
        raw_dim = ny + self.preview_steps * n_ref
        relative = self.observation_mode == "relative" and self.feature_kernel is not None
        self._feat = self.feature_kernel if relative else no_features
        self.feature_names = (tuple(self.feature_names_of(self.preview_steps, spec.nu))
                              if relative else ())
        self.feature_slice = slice(raw_dim, raw_dim + len(self.feature_names))
        # the features' preview points are control_steps samples apart
        self._fstat = feature_constants(self.preview_steps, self.control_steps, self.dt,
                                        self.velocity_filter_tau)
        self._lookahead = 1 + max(self.preview_steps,
                                  (self.preview_steps - 1) * self.control_steps + 1)
        self._mem = np.zeros(FEATURE_MEMORY)
        obs_dim = raw_dim + len(self.feature_names)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(spec.nu,), dtype=np.float32)
        self.termination_penalty = self.cost_cap * self.default_episode_steps

    def _init_kernel_constants(self) -> None:
        """Termination codes, output slices and the packed constants of the step kernel."""
        spec = self.plant_spec
        n_ref = len(self.reference_columns)
        ny = spec.ny
        reasons = spec.safety.termination_reasons
        lost = math.isfinite(self.max_tracking_error)
        code_lost = len(reasons) + 1 if lost else 0
        if lost:
            reasons = reasons + ("reference_lost",)
        self.termination_reasons = reasons + ("numerical_divergence",)
        code_div = len(self.termination_reasons)
        nx, nu, nt = spec.nx, spec.nu, spec.n_tracked
        o = nx + 3 * nu
        self._slices = (
            slice(0, nx), slice(nx, nx + nu), slice(nx + nu, nx + 2 * nu),
            slice(nx + 2 * nu, o), slice(o, o + nt), slice(o + nt, o + nt + n_ref),
        )
        self._y_slice = slice(o + nt + n_ref, o + nt + n_ref + ny)
        self._guess_idx = [self.reference_columns.index(c) for c in spec.estimation.guess_columns]
        self._y = np.zeros(ny)
        self._nz = nu + ny
        self._random_step = self.disturbance_enabled or self.measurement_noise_enabled
        self._z_block = np.zeros((NOISE_BLOCK, self._nz))
        self._z_i = NOISE_BLOCK
        self._limits = np.asarray(self._status_limits(), dtype=np.float64)
        self._static = pack_static(EnvConstants(
            nu=nu, ny=ny, n_track=nt, limits=self._limits, work_size=spec.work_size,
            code_lost=code_lost, code_diverged=code_div, dt=self.dt, n_sub=self.substeps,
            preview=self.preview_steps, effort_weight=self.effort_weight,
            cost_cap=DENSE_REWARD_RANGE if self.reward_mode == "dense" else self.cost_cap,
            termination_penalty=self.termination_penalty,
            max_tracking_error=self.max_tracking_error if lost else 0.0,
            u_low=self.u_low, u_high=self.u_high, noise_std=self._noise_std,
            error_scale=np.asarray(self.error_scale, float), reward_scale=self.reward_scale,
            state_bounds=np.asarray(spec.safety.state_bounds, dtype=np.float64), p=self._p,
            reward_mode=REWARD_MODES.index(self.reward_mode),
            n_features=len(self.feature_names),
        ))
        self._episode_block = episode_block(nu)
        self._kern = spec.kernels
        self._step_kernels: dict = {}  # bound per action dtype on first use
        self._bound: dict = {}
        self._reset_kernel = None  # bound on first use
        self._reset_snapshot = None  # the last seeded reset (reset_cache)
        self._reset_times = np.arange(self.preview_steps + self.reset_rows) * self.dt
        self._no_draws = np.zeros(0)
        self._scratch = np.zeros(scratch_size(nx, nu, ny, nt, spec.work_size, FEATURE_MEMORY))
        self._nx = nx
        self._w = np.zeros(max(spec.work_size, 1))

    # ------------------------------------------------------------------ subclass API
    def _make_model(self, params):
        """A model object for rendering and the docs (``None`` if the plant has none)."""
        return None

    def _status_limits(self) -> tuple[float, ...]:
        """The ``limits`` the plant's ``status`` kernel checks (e.g. a speed limit)."""
        return (0.0,)

    def _reference_class(self):
        raise NotImplementedError

    def _new_reference(self, options: dict):
        """The episode's reference (from options, random, or the default)."""
        raise NotImplementedError

    def _initial_state(self, reference, row0: np.ndarray) -> np.ndarray:
        """The episode's initial state (random draws from ``np_random``); ``row0`` is the
        reference's row at t = 0."""
        raise NotImplementedError

    def _check_extra_options(self, options: dict) -> None:
        """Validate plant-specific reset options (raise ValueError)."""

    def _hold_input(self, x0: np.ndarray, options: dict) -> np.ndarray:
        """The input that holds the plant at the episode's initial state ``x0`` (float64,
        C-contiguous; the plant's ``safe_input``): the reset checks ``x0`` with it. A
        ``ValueError`` says that no input holds the plant there."""
        return np.ascontiguousarray(self.plant_spec.safety.safe_input(self.params, x0),
                                    dtype=np.float64)

    def _draw(self):
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers
    @property
    def time(self) -> float:
        """Time since the start of the episode [s]."""
        return self._k * self.dt

    def _table_growth(self, rows: int, needed: int) -> int:
        """Rows to add to a reference table of ``rows`` rows that lacks ``needed``: at
        least 256 at a time (the rows are computed once; the table's buffer doubles)."""
        return max(needed, 256)

    def _reference_rows(self, k: int, n: int) -> np.ndarray:
        """Rows ``k .. k + n - 1`` of the episode's reference table, sampled on demand
        into a buffer that doubles when full (``_ref_table`` is its leading rows)."""
        if k + n > self._ref_table.shape[0]:
            self._ref_table, self._ref_buf = self._grown_table(
                self.reference, self._ref_table, self._ref_buf, k + n)
        return self._ref_table[k : k + n]

    def _grown_table(self, reference, table, buf, rows_needed: int):
        """``(table, buf)`` with at least ``rows_needed`` rows of ``reference`` sampled."""
        rows = table.shape[0]
        extra = self._table_growth(rows, rows_needed - rows)
        if rows + extra > buf.shape[0]:
            grown = np.empty((max(2 * buf.shape[0], rows + extra), buf.shape[1]))
            grown[:rows] = table
            buf = grown
        buf[rows : rows + extra] = reference.sample((rows + np.arange(extra)) * self.dt)
        return buf[: rows + extra], buf

    def _call(self, name: str, *args):
        """The plant kernel ``name`` called without numba's per-call dispatch (bound on
        first use; every caller passes float64 C-contiguous arrays)."""
        fn = self._bound.get(name)
        if fn is None:
            fn = self._bound[name] = bind(getattr(self.plant_spec.kernels, name), *args,
                                             label=self.plant_spec.name)
        return fn(*args)

    def _measure(self, x: np.ndarray) -> np.ndarray:
        spec = self.plant_spec
        y = np.empty(spec.ny)
        self._call("measure", x, self._p, y, np.empty((spec.ny, spec.nx)))
        if self.measurement_noise_enabled:
            y = y + self._noise_std * self.np_random.standard_normal(y.shape[0])
        return y

    def _observation(self, y: np.ndarray, a: np.ndarray | None = None) -> np.ndarray:
        """The observation at step ``k`` for the measurement ``y`` (``a``: the action of
        the step that led here, zeros at a reset); updates the feature memory."""
        rows = self._reference_rows(self._k, self._lookahead)
        raw = self.feature_slice.start
        obs = np.zeros(self.observation_space.shape[0], dtype=np.float32)
        obs[: self.plant_spec.ny] = y
        obs[self.plant_spec.ny : raw] = rows[: self.preview_steps].ravel()
        if self.feature_names:
            a = np.zeros(self.plant_spec.nu) if a is None else np.asarray(a, dtype=np.float64)
            self._call_feat(np.ascontiguousarray(y, dtype=np.float64), self._ref_table,
                            self._k, self._mem, a, self._fstat, obs, raw)
        return obs

    def _call_feat(self, *args):
        fn = self._bound.get("_feat")
        if fn is None:
            fn = self._bound["_feat"] = bind(self._feat, *args, label=self.plant_spec.name)
        return fn(*args)

    def _tracked(self, x: np.ndarray) -> np.ndarray:
        """The plant's value of the tracked outputs at ``x``."""
        spec = self.plant_spec
        y = np.empty(spec.n_tracked)
        self._call("track", np.ascontiguousarray(x, dtype=np.float64), self._p, self._w, y,
                   np.empty((spec.n_tracked, spec.nx)))
        return y

    def _tracking_error(self, x: np.ndarray, row: np.ndarray) -> np.ndarray:
        return self._tracked(x) - row[: self.plant_spec.n_tracked]

    def _friction_acting(self, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        out = np.empty(self.plant_spec.nu)
        self._call("friction_acting", np.ascontiguousarray(x, dtype=np.float64),
                   np.ascontiguousarray(u_applied, dtype=np.float64), self._p, self._fk,
                   self._fp, out)
        return out

    def _fast_action(self, action):
        """The action itself when it is a C-contiguous float32 or float64 array of the
        right shape (the hot path: the compiled step, bound per dtype, refuses non-finite
        entries and clips), else the result of the full check (float64)."""
        if (
            type(action) is np.ndarray
            and action.dtype in _FAST_DTYPES
            and action.shape == self.action_space.shape
            and action.flags.c_contiguous
        ):
            return action  # finiteness is checked in the compiled step (code -1)
        return self._check_action(action)

    def _check_action(self, action) -> np.ndarray:
        try:
            a = np.asarray(action)
        except Exception as exc:
            raise TypeError(f"action must be array-like: {exc}") from None
        if a.dtype == object or a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number):
            raise TypeError(f"action must hold real numbers, got dtype {a.dtype}")
        if np.iscomplexobj(a):
            raise TypeError(f"action must be real, got dtype {a.dtype}")
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {a.shape}"
            )
        a = np.ascontiguousarray(a, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        return np.clip(a, -1.0, 1.0)

    def _parse_options(self, options) -> dict:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
        allowed = COMMON_RESET_OPTIONS + self.extra_reset_options
        unknown = sorted(set(options) - set(allowed), key=repr)
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: {list(allowed)}")
        if "disturbance" in options:
            if not self.disturbance_enabled:
                raise ValueError(
                    "reset option 'disturbance' needs an env made with disturbance=True "
                    "(use disturbance_scale=0 for a disturbance that is only the given "
                    "offset and slope)"
                )
            d = options["disturbance"]
            if not isinstance(d, dict) or set(d) - {"offset", "slope"}:
                raise ValueError(
                    "reset option 'disturbance' must be a dict with keys 'offset' and/or "
                    f"'slope' (vectors of {self.plant_spec.nu} input-unit values), got {d!r}"
                )
            for key in ("offset", "slope"):
                if key in d:
                    check_vector(f"reset option 'disturbance' {key} ({self.plant_spec.nu} "
                                 "input-unit values)", d[key], self.plant_spec.nu)
        if "state" in options:
            check_vector(f"reset option 'state' {self.plant_spec.state_names}",
                         options["state"], self.plant_spec.nx)
        self._check_extra_options(options)
        return options

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:  # numpy integers too; floats, strings and bools are refused
            if type(seed) is not int or seed < 0:
                seed = check_int("seed", seed, minimum=0)
            snap = self._reset_snapshot
            if snap is not None and options is None and snap[0] == seed and self.reset_cache:
                return self._restore_reset(snap)
            # what gymnasium.Env.reset(seed=seed) does, the same generator, made cheaper
            self._np_random, self._np_random_seed = seeded_np_random(seed)
        opts = _NO_OPTIONS if options is None else self._parse_options(options)
        # whatever fails below leaves no episode to step (the generator was reseeded)
        self.state = None
        reference = self._new_reference(opts)
        # the first rows of the table (extended on demand: cheap resets), at least the
        # rows the first observation reads
        table = buf = np.ascontiguousarray(reference.sample(self._reset_times),
                                           dtype=np.float64)
        if self._lookahead > table.shape[0]:
            table, buf = self._grown_table(reference, table, buf, self._lookahead)
        if "state" in opts:
            x0 = np.array(opts["state"], dtype=np.float64)
        else:
            x0 = self._initial_state(reference, table[0])
        x0 = np.ascontiguousarray(x0, dtype=np.float64)
        d = opts.get("disturbance", _NO_DISTURBANCE)
        dist = self._disturbance
        rng = self.np_random
        dist.reset(rng, d.get("offset"), d.get("slope"))
        b0, nu = self._episode_block.start, self.plant_spec.nu
        static = self._static
        static[b0 : b0 + nu] = dist.offset
        static[b0 + nu : b0 + 2 * nu] = dist.slope
        static[b0 + 2 * nu : b0 + 3 * nu] = dist.noise_std if dist.enabled else 0.0
        z = (rng.standard_normal(self.plant_spec.ny)
             if self.measurement_noise_enabled else self._no_draws)
        self._mem[:] = 0.0
        try:
            # admissible with the input that holds the plant there
            ud = self._hold_input(x0, opts)
            args = (self._kern, x0, ud, z, table, self._static, self._fk, self._fp,
                    self._scratch, self._feat, self._mem, self._fstat)
            if self._reset_kernel is None:  # specialised to the plant, dispatch-free
                self._reset_kernel = bind(tracking_env_reset, *args,
                                          label=self.plant_spec.name)
            out, obs = self._reset_kernel(*args)
            problem = termination_reason(self.termination_reasons, out[-1])
        except (ZeroDivisionError, FloatingPointError):  # a model singularity, hit exactly
            problem = "outside the model's domain (a singular configuration)"
        except ValueError as exc:  # no input holds the plant there (the spec's safe_input)
            problem = str(exc)
        if problem is not None:
            where = "reset option 'state': " if "state" in opts else ""
            raise ValueError(f"{where}initial state {x0} is not admissible: {problem}")
        self.reference = reference
        self._ref_table, self._ref_buf = table, buf
        self._k = 0
        self.state = x0
        self._terminated = False
        self._z_i = NOISE_BLOCK
        self._y = out[self._y_slice]
        if self.reset_cache and seed is not None and options is None:
            self._take_reset_snapshot(seed, out, obs)
        info = self._step_info(out)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _take_reset_snapshot(self, seed: int, out: np.ndarray, obs: np.ndarray) -> None:
        """Keep what the seeded reset that just ended set (see :attr:`reset_cache`)."""
        dist = self._disturbance
        self._reset_snapshot = (
            seed, self._np_random.bit_generator.state, self.reference, self._ref_buf.copy(),
            self._ref_table.shape[0], self.state.copy(), dist.offset.copy(),
            dist.slope.copy(), self._static[self._episode_block].copy(), self._mem.copy(),
            self._scratch.copy(), out.copy(), obs.copy(),
        )

    def _restore_reset(self, snap):
        """``reset(seed=snap[0])`` from the snapshot of that reset: the same state,
        generator state, tables, constants and buffers, the same observation and info."""
        (seed, rng_state, reference, buf, rows, x0, offset, slope, block, mem, scratch, out,
         obs) = snap
        rng, _ = seeded_np_random(seed)
        rng.bit_generator.state = rng_state
        self._np_random, self._np_random_seed = rng, seed
        dist = self._disturbance
        dist.offset, dist.slope = offset.copy(), slope.copy()
        self._static[self._episode_block] = block
        self._mem[:] = mem
        self._scratch[:] = scratch
        self.reference = reference
        buf = buf.copy()
        self._ref_table, self._ref_buf = buf[:rows], buf
        self._k = 0
        self.state = x0.copy()
        self._terminated = False
        self._z_i = NOISE_BLOCK
        out = out.copy()
        self._y = out[self._y_slice]
        info = self._step_info(out)
        if self.render_mode == "human":
            self.render()
        return obs.copy(), info

    def step(self, action):
        if self._terminated or self.state is None:
            if self.state is None:
                raise ResetNeeded("call reset() before step()")
            raise ResetNeeded("the episode has terminated; call reset() before step()")
        if (type(action) is np.ndarray and action.dtype in _FAST_DTYPES
                and action.shape == self.action_space.shape and action.flags.c_contiguous):
            a = action  # the hot path of _fast_action, inline
        else:
            a = self._check_action(action)
        if self.action_mode == "residual":
            a = self._residual_to_plain(a, action)
        if self.control_steps == 1:
            out, obs = self._sample(a, action)
            info = self._step_info(out)
            terminated = self._terminated
            reward = float(out[-2])
            truncated = False
        else:
            obs, reward, terminated, truncated, info = self._held_steps(a, action)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _noise_row(self) -> int:
        """The row of the noise block the next sample uses, drawing a new block of
        standard-normal values when the current one is used up."""
        if self._z_i == NOISE_BLOCK:
            if self._random_step:
                self._z_block = np.ascontiguousarray(
                    self.np_random.standard_normal((NOISE_BLOCK, self._nz)))
            self._z_i = 0
        return self._z_i

    def _sample(self, a, action):
        """One sample of ``dt`` with the action ``a`` (checked): ``(out, obs)`` of the
        compiled step (see :mod:`nmpc_gym.envs._kernels`); advances the episode."""
        zi = self._z_i
        if zi == NOISE_BLOCK:
            zi = self._noise_row()
        self._z_i = zi + 1
        k = self._k
        if k + self._lookahead > self._ref_table.shape[0]:
            self._reference_rows(k + 1, self._lookahead)
        args = (self._kern, self.state, a, self._z_block, zi, k, self._ref_table,
                self._static, self._fk, self._fp, self._scratch, self._feat, self._mem,
                self._fstat)
        step = self._step_kernels.get(a.dtype)
        if step is None:  # specialised to the plant and the action's dtype, dispatch-free
            step = self._step_kernels[a.dtype] = bind(tracking_env_step, *args,
                                                      label=self.plant_spec.name)
        try:
            out, obs = step(*args)
        except (ZeroDivisionError, FloatingPointError):
            # a model singularity hit exactly (e.g. a crane rope of length 0): the state
            # has left the physical domain; end the episode where it still was physical
            # (the feature memory as it was before the step: the step saved it first)
            self._mem[:] = saved_memory(self._scratch, self._mem.shape[0])
            out, obs = self._diverged(a, k)
        code = float(out[-1])
        if code == _REFUSED:  # nothing was stepped; raise the clear error
            self._z_i = zi
            self._check_action(action)
        self._k = k + 1
        self.state = out[: self._nx].copy()
        self._y = out[self._y_slice]
        self._terminated = code != _RUNNING
        return out, obs

    def _step_info(self, out) -> dict:
        s_x, s_u, s_d, s_f, s_e, s_r = self._slices
        code = out[-1]
        return {
            "state": out[s_x],
            "reference": out[s_r],
            "disturbance": out[s_d],
            "friction": out[s_f],
            "tracking_error": out[s_e],
            "input": out[s_u],
            "time": self._k * self.dt,
            "termination": (None if code == _RUNNING
                            else termination_reason(self.termination_reasons, code)),
            "cost": float(out[-3]),
        }

    def _held_steps(self, a, action):
        """``control_steps`` samples with the input held (a residual action's feedforward
        is the one of the step's first sample, held with it, as a controller running at
        the control period holds its input); the step's reward is their mean. The samples
        run in one compiled call where the noise block holds them (else one by one: the
        same code, the same results)."""
        n = self.control_steps
        k = self._k
        end = self.default_episode_steps
        n = min(n, end - k) if k < end else n
        zi = self._noise_row()
        outs = None
        if zi + n <= NOISE_BLOCK and np.all(np.isfinite(a)):
            if k + n + self._lookahead > self._ref_table.shape[0]:
                self._reference_rows(k + 1, n + self._lookahead)
            args = (self._kern, self.state, a, self._z_block, zi, k, self._ref_table,
                    self._static, self._fk, self._fp, self._scratch, self._feat, self._mem,
                    self._fstat, n, end)
            key = ("held", a.dtype)
            held = self._step_kernels.get(key)
            if held is None:
                held = self._step_kernels[key] = bind(tracking_env_steps_held, *args,
                                                              label=self.plant_spec.name)
            mem = self._mem.copy()
            try:
                outs, obs, done = held(*args)
            except (ZeroDivisionError, FloatingPointError):
                self._mem[:] = mem  # nothing done: run the samples one by one below
                outs = None
            if outs is not None:
                outs = outs[:done]
                self._z_i = zi + done
                self._k = k + done
                self.state = outs[-1, self._slices[0]].copy()
                self._y = outs[-1, self._y_slice].copy()
                self._terminated = outs[-1, -1] != StepCode.RUNNING
        if outs is None:
            rows, obs = [], None
            for _ in range(n):
                out, obs = self._sample(a, action)
                rows.append(out)
                if out[-1] != StepCode.RUNNING:
                    break
            outs = np.array(rows)
        info = self._step_info(outs[-1])
        s_x, s_u, s_d, s_f, s_e, s_r = self._slices
        ks = np.arange(self._k - outs.shape[0] + 1, self._k + 1)
        info["samples"] = {
            "time": ks * self.dt, "state": outs[:, s_x], "reference": outs[:, s_r],
            "tracking_error": outs[:, s_e], "input": outs[:, s_u], "cost": outs[:, -3],
        }
        info["cost"] = float(np.mean(outs[:, -3]))
        terminated = info["termination"] is not None
        truncated = not terminated and self._k >= end
        return obs, float(np.mean(outs[:, -2])), terminated, truncated, info

    def _residual_to_plain(self, a, action):
        """The plain action that realises the residual ``a`` on top of the feedforward
        input of the nominal model at the current sample."""
        spec = self.plant_spec
        fp = self.feedforward_params
        row = self._ref_table[self._k]
        guess = row[self._guess_idx] if self._guess_idx else None
        x0 = spec.estimation.estimate_state(fp, self._y, guess)
        u = spec.feedforward.initial_input(fp, self._ff_fk, self._ff_fp, x0, row[None, :],
                               self.reference_columns)[0]
        a_ff = input_to_action(u, self.u_low, self.u_high)
        a = np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            self._check_action(action)
        return np.ascontiguousarray(a_ff + np.clip(a, -1.0, 1.0))

    def _diverged(self, a: np.ndarray, k: int):
        """``(out, obs)`` of a step whose integration failed: the last physical state is
        kept and the episode ends with ``"numerical_divergence"``."""
        spec = self.plant_spec
        x = self.state
        row = self._reference_rows(k + 1, 1)[0]
        u = self.u_low + 0.5 * (np.clip(a, -1.0, 1.0) + 1.0) * (self.u_high - self.u_low)
        zeros = np.zeros(spec.nu)
        y = self._measure(x)
        e = self._tracking_error(x, row)
        ac = np.clip(a, -1.0, 1.0)
        cost = float(np.sum((e / self.error_scale) ** 2) + self.effort_weight * ac @ ac)
        reward = (-self.effort_weight * float(ac @ ac) / spec.nu if self.reward_mode == "dense"
                  else -self.cost_cap - self.termination_penalty)
        out = np.concatenate([
            x, u, zeros, self._friction_acting(x, u), e, row, y,
            [cost, reward, len(self.termination_reasons)],
        ])
        self._k = k + 1
        obs = self._observation(y, a)
        self._k = k
        return out, obs

    def __getstate__(self) -> dict:
        """The env's state for pickling, without the caches that cannot travel: the
        compiled entry points (bound again on first use, see :func:`nmpc_gym._numba.bind`)
        and the renderer (made again by the next ``render()``)."""
        state = self.__dict__.copy()
        state.update(_step_kernels={}, _bound={}, _reset_kernel=None, _renderer=None,
                     _reset_snapshot=None)
        return state

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or "
                "'human' to gym.make"
            )
            return None
        if self.state is None:
            raise ResetNeeded("call reset() before render()")
        return self._draw()

    def _get_renderer(self, world_bounds, title):
        if self._renderer is None:
            from nmpc_gym.envs.rendering import Renderer

            self._renderer = Renderer(
                self.render_mode, world_bounds, fps=int(self.metadata["render_fps"]), title=title
            )
        return self._renderer

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

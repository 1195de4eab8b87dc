"""Machinery shared by the three tracking environments.

A :class:`TrackingEnv` holds the true plant (its own params instance), integrates it with
RK4 substeps over each sample ``dt`` with the input held, adds the input disturbance and
friction, measures the outputs with noise, and tracks a reference that it previews in the
observation. Subclasses supply the plant-specific pieces (see the abstract methods).

Observation layout (float32, 1-D)::

    obs = [ y_meas (ny) | reference rows for steps k, k+1, ..., k+P-1 (P x n_ref, row-major) ]

``env.unwrapped.measurement_slice``, ``preview_slice``, ``preview_shape`` and
``reference_columns`` describe it, so a policy can read the layout from the env.

Reward per step: ``-min(|e / e_scale|^2 + c_u |a|^2, cost_cap)`` with ``e`` the tracking
error after the step (``info["tracking_error"]``) and ``a`` the normalised action; on a
termination the step also pays ``termination_penalty = cost_cap * default_episode_steps``
(so ending an episode early never pays).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from nmpc_gym.envs._kernels import N_CFG
from nmpc_gym.envs.disturbance import DisturbanceSpec, InputDisturbance
from nmpc_gym.models.friction import LinearFrictionParams

__all__ = ["TrackingEnv"]

COMMON_RESET_OPTIONS = ("state", "reference", "disturbance")
_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))
#: Steps of standard-normal draws (disturbance noise, measurement noise) taken from
#: ``np_random`` at once; each episode starts a new block.
NOISE_BLOCK = 128


def _check_bool(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_scale(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{name} must be a number, got {value!r}")
    if not (np.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
    return float(value)


def _check_count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


class TrackingEnv(gym.Env):
    """Base class; see the module docstring and each environment's docstring."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    # set by subclasses
    dt: float
    default_episode_steps: int
    default_substeps: int
    u_low: np.ndarray
    u_high: np.ndarray
    measurement_std: np.ndarray
    disturbance_spec: DisturbanceSpec
    error_scale: np.ndarray
    effort_weight: float = 0.01
    cost_cap: float = 10.0
    extra_reset_options: ClassVar[tuple[str, ...]] = ()
    #: ``info["termination"]`` values, indexed by the step kernel's code minus one.
    termination_reasons: ClassVar[tuple[str, ...]] = ()
    #: The compiled step ``(x, a, z_block, z_row, k, table, static, fp) -> (out, obs)``
    #: (see ``nmpc_gym.envs._kernels``).
    _step_kernel: ClassVar[Any] = None

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        params=None,
        friction: bool | LinearFrictionParams = True,
        disturbance: bool = True,
        measurement_noise: bool = True,
        disturbance_scale: float = 1.0,
        noise_scale: float = 1.0,
        preview_steps: int = 11,
        reference_randomization: bool = True,
        substeps: int | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.model = self._make_model(params)
        self.params = self.model.params
        if isinstance(friction, LinearFrictionParams):
            if friction.n_joints != self.model.nu:
                raise ValueError(
                    f"friction params must have {self.model.nu} joints, got {friction.n_joints}"
                )
            self.friction_params = friction
            self.friction_enabled = True
        elif _check_bool("friction", friction):
            self.friction_params = self._default_friction()
            self.friction_enabled = True
        else:
            self.friction_params = LinearFrictionParams.zero(self.model.nu)
            self.friction_enabled = False
        self._fp = self.friction_params.as_array()
        self.disturbance_enabled = _check_bool("disturbance", disturbance)
        self.measurement_noise_enabled = _check_bool("measurement_noise", measurement_noise)
        self.disturbance_scale = _check_scale("disturbance_scale", disturbance_scale)
        self.noise_scale = _check_scale("noise_scale", noise_scale)
        self.preview_steps = _check_count("preview_steps", preview_steps)
        self.reference_randomization = _check_bool(
            "reference_randomization", reference_randomization
        )
        self.substeps = _check_count(
            "substeps", self.default_substeps if substeps is None else substeps
        )
        self._disturbance = InputDisturbance(
            self.disturbance_spec.scaled(self.disturbance_scale), self.disturbance_enabled
        )
        self._noise_std = (
            self.noise_scale * np.asarray(self.measurement_std, dtype=np.float64)
            if self.measurement_noise_enabled
            else np.zeros(self.model.ny)
        )
        self.u_low = np.asarray(self.u_low, dtype=np.float64)
        self.u_high = np.asarray(self.u_high, dtype=np.float64)
        self._p = self.model.params.as_array()

        self.reference_columns = tuple(self._reference_class().columns)
        self.tracking_columns = tuple(self._reference_class().tracking_columns)
        n_ref = len(self.reference_columns)
        ny = self.model.ny
        self.measurement_slice = slice(0, ny)
        self.preview_slice = slice(ny, ny + self.preview_steps * n_ref)
        self.preview_shape = (self.preview_steps, n_ref)
        obs_dim = ny + self.preview_steps * n_ref
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        self.termination_penalty = self.cost_cap * self.default_episode_steps
        if self.model.nu != 2 or self.tracking_columns != (0, 1):
            raise TypeError("the compiled step assumes two inputs and tracks columns (0, 1)")
        nx = self.model.nx
        o = nx + 8
        self._slices = (
            slice(0, nx), slice(nx, nx + 2), slice(nx + 2, nx + 4), slice(nx + 4, nx + 6),
            slice(nx + 6, nx + 8), slice(o, o + n_ref),
        )
        self._nz = 2 + ny
        self._random_step = self.disturbance_enabled or self.measurement_noise_enabled
        self._z_block = np.zeros((NOISE_BLOCK, self._nz))
        self._z_i = NOISE_BLOCK
        self._static = np.concatenate([
            np.zeros(N_CFG), [self.dt, self.substeps, self.preview_steps], self._noise_std,
            np.asarray(self._kernel_limits(), dtype=np.float64), self._p,
        ])

        self.state: np.ndarray | None = None
        self.reference = None
        self._ref_table: np.ndarray | None = None
        self._k = 0
        self._terminated = False
        self._renderer = None

    # ------------------------------------------------------------------ subclass API
    def _make_model(self, params):
        raise NotImplementedError

    def _kernel_limits(self) -> tuple[float, ...]:
        """Plant-specific constants the step kernel needs (termination limits)."""
        return (0.0,)

    def _default_friction(self) -> LinearFrictionParams:
        raise NotImplementedError

    def _reference_class(self):
        raise NotImplementedError

    def _new_reference(self, options: dict):
        """The episode's reference (from options, random, or the default)."""
        raise NotImplementedError

    def _initial_state(self, reference) -> np.ndarray:
        raise NotImplementedError

    def _friction_acting(self, x: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _tracked(self, x: np.ndarray) -> np.ndarray:
        """The plant's value of the tracked reference columns."""
        raise NotImplementedError

    def _termination(self, x: np.ndarray, u_applied: np.ndarray, ref_row) -> str | None:
        raise NotImplementedError

    def _check_extra_options(self, options: dict) -> None:
        """Validate plant-specific reset options (raise ValueError)."""

    def _draw(self):
        raise NotImplementedError

    # ------------------------------------------------------------------ helpers
    @property
    def time(self) -> float:
        """Time since the start of the episode [s]."""
        return self._k * self.dt

    def _reference_rows(self, k: int, n: int) -> np.ndarray:
        table = self._ref_table
        if k + n > table.shape[0]:
            extra = max(table.shape[0], k + n - table.shape[0], 256)
            t = (table.shape[0] + np.arange(extra)) * self.dt
            table = np.ascontiguousarray(np.vstack([table, self.reference.sample(t)]))
            self._ref_table = table
        return table[k : k + n]

    def _measure(self, x: np.ndarray) -> np.ndarray:
        y = self.model.output(x)
        if self.measurement_noise_enabled:
            y = y + self._noise_std * self.np_random.standard_normal(y.shape[0])
        return y

    def _observation(self, y: np.ndarray) -> np.ndarray:
        rows = self._reference_rows(self._k, self.preview_steps)
        return np.concatenate([y, rows.ravel()]).astype(np.float32)

    def _tracking_error(self, x: np.ndarray, row: np.ndarray) -> np.ndarray:
        return self._tracked(x) - row[list(self.tracking_columns)]

    def _fast_action(self, action):
        """The action itself when it is a finite float array of the right shape (the hot
        path; the kernel clips), else the result of the full check."""
        if (
            type(action) is np.ndarray
            and action.dtype in _FAST_DTYPES
            and action.shape == (2,)
            and math.isfinite(action[0])
            and math.isfinite(action[1])
        ):
            return action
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
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        return np.clip(a, -1.0, 1.0)

    def _parse_options(self, options) -> dict:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
        allowed = COMMON_RESET_OPTIONS + self.extra_reset_options
        unknown = sorted(set(options) - set(allowed))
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
                    f"'slope' (vectors of {self.model.nu} input-unit values), got {d!r}"
                )
            for key in ("offset", "slope"):
                if key in d:
                    v = np.asarray(d[key], dtype=np.float64)
                    if v.shape != (self.model.nu,) or not np.all(np.isfinite(v)):
                        raise ValueError(
                            f"disturbance {key} must be {self.model.nu} finite numbers, "
                            f"got {d[key]!r}"
                        )
        if "state" in options:
            x0 = options["state"]
            try:
                x0 = np.asarray(x0, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"reset option 'state' must be numeric, got {x0!r}") from None
            if x0.shape != (self.model.nx,) or not np.all(np.isfinite(x0)):
                raise ValueError(
                    f"reset option 'state' must be {self.model.nx} finite numbers "
                    f"{self.model.state_names}, got {options['state']!r}"
                )
        self._check_extra_options(options)
        return options

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        opts = self._parse_options(options)
        super().reset(seed=seed)
        # whatever fails below leaves no episode to step (the generator was reseeded)
        self.state = None
        reference = self._new_reference(opts)
        if "state" in opts:
            x0 = np.array(opts["state"], dtype=np.float64)
        else:
            x0 = self._initial_state(reference)
        n0 = self.preview_steps + 128  # extended on demand (cheap resets)
        table = np.ascontiguousarray(reference.sample(np.arange(n0) * self.dt))
        problem = self._termination(x0, None, table[0])
        if problem is not None:
            raise ValueError(f"initial state {x0} is not admissible: {problem}")
        self.reference = reference
        self._ref_table = table
        self._k = 0
        d = opts.get("disturbance", {})
        dist = self._disturbance
        dist.reset(self.np_random, d.get("offset"), d.get("slope"))
        self._static[:N_CFG] = np.concatenate([
            self.u_low, self.u_high, dist.offset, dist.slope,
            dist.noise_std if dist.enabled else np.zeros(2), self.error_scale,
            [self.effort_weight, self.cost_cap, self.termination_penalty],
        ])
        self.state = x0
        self._terminated = False
        self._z_i = NOISE_BLOCK
        obs = self._observation(self._measure(x0))
        info = self._info(x0, self._ref_table[0], np.zeros(2), None)
        info["disturbance"] = dist.offset.copy()  # its deterministic part at t = 0
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _info(self, x, row, u_applied, termination) -> dict:
        return {
            "state": x.copy(),
            "reference": row.copy(),
            "disturbance": np.zeros(2),
            "friction": self._friction_acting(x, u_applied),
            "tracking_error": self._tracking_error(x, row),
            "input": np.zeros(2),
            "time": self.time,
            "termination": termination,
        }

    def step(self, action):
        if self.state is None:
            raise ResetNeeded("call reset() before step()")
        if self._terminated:
            raise ResetNeeded("the episode has terminated; call reset() before step()")
        a = self._fast_action(action)
        zi = self._z_i
        if zi == NOISE_BLOCK:
            if self._random_step:
                self._z_block = self.np_random.standard_normal((NOISE_BLOCK, self._nz))
            zi = 0
        self._z_i = zi + 1
        k = self._k
        if k + 1 + self.preview_steps > self._ref_table.shape[0]:
            self._reference_rows(k + 1, self.preview_steps)
        out, obs = self._step_kernel(
            self.state, a, self._z_block, zi, k, self._ref_table, self._static, self._fp
        )
        self._k = k = k + 1
        s_x, s_u, s_d, s_f, s_e, s_r = self._slices
        x = out[s_x]
        self.state = x.copy()
        code = int(out[-1])
        terminated = code != 0
        reason = self.termination_reasons[code - 1] if terminated else None
        self._terminated = terminated
        info = {
            "state": x,
            "reference": out[s_r],
            "disturbance": out[s_d],
            "friction": out[s_f],
            "tracking_error": out[s_e],
            "input": out[s_u],
            "time": k * self.dt,
            "termination": reason,
        }
        if self.render_mode == "human":
            self.render()
        return obs, float(out[-2]), terminated, False, info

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

"""A native vector env for the tracking envs: all sub-envs step in one compiled call.

:class:`TrackingVectorEnv` holds ``num_envs`` ordinary :class:`~nmpc_gym.envs.TrackingEnv`
instances, for their reset logic, random generators and reference tables (resets run in
Python, per sub-env), and steps all of them with one call of
:func:`nmpc_gym.envs._kernels.tracking_env_step_batch`, which runs, per sub-env, the very
code of the single env's compiled step on the sub-env's own state, noise block, reference
table and constants. Its results are therefore bit-identical to those of
``gymnasium.vector.SyncVectorEnv`` over ``gym.make(id)`` envs given the same seeds and
actions: observations, rewards, ``terminated`` and ``truncated`` (the time limit
``max_episode_steps`` of the env spec, as ``TimeLimit`` applies it), the ``infos`` arrays
with their ``_key`` masks, and Gymnasium's default ``NEXT_STEP`` autoreset (the step after
an episode ends resets that sub-env and returns its reset observation, reward 0, and
``terminated``/``truncated`` False). ``autoreset_mode="disabled"`` is supported as well
(reset ended sub-envs with ``reset(options={"reset_mask": mask})``).

Use it through Gymnasium: it is the ``vector_entry_point`` of every env a plant declares
(:class:`~nmpc_gym.plants.offers.PlantEnv`, ``vector=True``; the shipped envs and a
user plant's alike, registered by ``import nmpc_gym``)::

    envs = gym.make_vec("nmpc_gym/Crane-v0", num_envs=16,
                        vectorization_mode="vector_entry_point")

or directly for any :class:`TrackingEnv` subclass: ``TrackingVectorEnv(MyEnv, num_envs=16,
max_episode_steps=500, **env_kwargs)``. A subclass that overrides ``step`` is stepped
through its own ``step``, one sub-env after the other.

``threads`` (``gym.make_vec(id, num_envs=16, vectorization_mode="vector_entry_point",
threads=1)``): the sub-envs' steps
run spread over numba's threads (:func:`~nmpc_gym.envs._kernels.step_envs_parallel`)
when it is more than 1; the default ``None`` takes numba's thread count
(``numba.get_num_threads()``, the CPU count unless ``NUMBA_NUM_THREADS`` says otherwise)
where numba's threading layer is OpenMP or TBB, and 1 with its ``workqueue`` fallback
(which made the batch step slower, not faster), and with it the env times the threaded
and the serial batch step as it runs (the whole time from one step to the next, probing
the mode not in use now and then, less often while it keeps losing) and uses the faster:
on cores busy with other work the threaded step waits for its threads and was measured
tens of times slower than the serial one, on idle cores it is the faster. numba counts
GNU OpenMP (its ``omp`` layer on Linux) as not fork-safe: a process that has made a
threaded vector env (which starts numba's threads) and then forks workers that run
numba's parallel code themselves should make its own with ``threads=1``.
Each sub-env's step is the same code on its own rows either way, so the results do not
depend on it; pass ``threads=1`` where the cores are busy with something else (a learner's
own threads).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Any

import numba
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numba import njit, prange

from nmpc_gym._numba import bind
from nmpc_gym.envs._kernels import split_out, tracking_env_step_batch
from nmpc_gym.envs.base import NOISE_BLOCK, TrackingEnv
from nmpc_gym.plants.offers import load_target
from nmpc_gym.validation import check_int

__all__ = ["TrackingVectorEnv"]

_INFO_ARRAYS = ("state", "reference", "disturbance", "friction", "tracking_error", "input")
#: The parts of a step's ``out`` row in their order (the env's ``_slices``, the fields
#: ``_kernels.split_out`` returns)
_OUT_PARTS = ("state", "input", "disturbance", "friction", "tracking_error", "reference")
_FIELD = {name: j for j, name in enumerate(_OUT_PARTS)}
#: ``threads=None``: after this many batch steps (doubling after a probe that loses, up
#: to ``MAX_PROBE_PERIOD``), :data:`PROBE_CALLS` of them time the mode (threaded or
#: serial) not in use, and the faster one is used from then on.
PROBE_PERIOD = 512
PROBE_CALLS = 1
MAX_PROBE_PERIOD = 16384


@njit(cache=True, parallel=True)
def _touch_threads(x):
    for i in prange(x.shape[0]):
        x[i] = i


@functools.cache
def _fast_threading_layer() -> bool:
    """Whether numba's parallel loops run on OpenMP or TBB (its ``workqueue`` fallback,
    where neither library is found, starts its threads per call: slower than stepping the
    sub-envs one after the other)."""
    _touch_threads(np.zeros(2))
    return numba.threading_layer() in ("omp", "tbb")


def _env_class(env_class):
    if isinstance(env_class, str):
        env_class = load_target(env_class)
    if not (isinstance(env_class, type) and issubclass(env_class, TrackingEnv)):
        raise TypeError(f"env_class must be a TrackingEnv subclass, got {env_class!r}")
    return env_class


class TrackingVectorEnv(VectorEnv):
    """``num_envs`` copies of ``env_class(**env_kwargs)`` stepped in one compiled call (see
    the module docstring); ``env_class`` is a :class:`TrackingEnv` subclass or the
    ``"module:Class"`` string naming one; ``max_episode_steps`` (``None`` or -1: no limit)
    truncates the episodes as Gymnasium's ``TimeLimit`` does."""

    def __init__(
        self,
        env_class,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        threads: int | None = None,
        **env_kwargs,
    ):
        super().__init__()
        self._adaptive = threads is None
        if threads is None:
            threads = numba.get_num_threads() if _fast_threading_layer() else 1
        elif isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) \
                or threads < 1:
            raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
        self.threads = min(int(threads), numba.config.NUMBA_NUM_THREADS)
        cls = _env_class(env_class)
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) \
                or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer))
            or not (max_episode_steps > 0 or max_episode_steps == -1)
        ):
            raise ValueError(
                f"max_episode_steps must be a positive integer, -1 or None, got "
                f"{max_episode_steps!r}"
            )
        mode = (autoreset_mode if isinstance(autoreset_mode, AutoresetMode)
                else AutoresetMode(autoreset_mode))
        if mode == AutoresetMode.SAME_STEP:
            raise ValueError("TrackingVectorEnv supports autoreset_mode 'NextStep' and "
                             "'Disabled', not 'SameStep'")
        self.autoreset_mode = mode
        self.num_envs = n = int(num_envs)
        self.max_episode_steps = (None if max_episode_steps in (None, -1)
                                  else int(max_episode_steps))
        self.envs: list[TrackingEnv] = [cls(**env_kwargs) for _ in range(n)]
        env0 = self.envs[0]
        if env0.control_steps != 1:
            raise ValueError(
                f"TrackingVectorEnv steps one sample per step; control_steps="
                f"{env0.control_steps} needs vectorization_mode='sync' (or 'async')")
        self.metadata = dict(env0.metadata)
        self.metadata["autoreset_mode"] = mode
        self.render_mode = env0.render_mode
        self.single_action_space = env0.action_space
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = env0.observation_space
        self.observation_space = batch_space(self.single_observation_space, n)

        spec = env0.plant_spec
        self._nx, self._nu = spec.nx, spec.nu
        self._slices = env0._slices
        self._dt = env0.dt
        self._preview = env0.preview_steps
        self._n_ref = len(env0.reference_columns)
        self._reasons = np.array((None,) + tuple(env0.termination_reasons), dtype=object)
        self._kern = env0._kern
        self._fk, self._fp = env0._fk, env0._fp
        for env in self.envs[1:]:  # one friction model (the same kwargs)
            if env._fk is not self._fk or not np.array_equal(env._fp, self._fp):
                raise ValueError("the sub-envs must share one friction model")
        # the one compiled batch step covers the plain one-sample step of the base class
        self._compiled = (type(env0).step is TrackingEnv.step and env0.control_steps == 1
                          and env0.action_mode == "plain")
        # the batch state; each sub-env's static constants and scratch are views of it
        self._statics = np.ascontiguousarray(np.stack([e._static for e in self.envs]))
        self._scratch = np.ascontiguousarray(np.stack([e._scratch for e in self.envs]))
        self._mems = np.ascontiguousarray(np.stack([e._mem for e in self.envs]))
        self._share_buffers()
        self._feat, self._fstat = env0._feat, env0._fstat
        self._states = np.zeros((n, self._nx))
        self._ks = np.zeros(n, dtype=np.int64)
        self._z_rows = np.full(n, NOISE_BLOCK, dtype=np.int64)
        self._z_blocks = np.zeros((n, NOISE_BLOCK, env0._nz))
        self._tables = np.zeros((n, 0, self._n_ref))
        self._table_lens = np.zeros(n, dtype=np.int64)
        self._random = [e._random_step for e in self.envs]
        self._batch_kernels: dict = {}
        self._parallel = self.threads > 1 and n > 1
        # threads=None: the threaded and the serial batch step (the same results) are
        # timed now and then and the faster one is used (on busy cores the threaded
        # one waits for its threads, and is then many times slower)
        self._adaptive = self._adaptive and self._parallel
        self._calls = 0
        self._call_time = [math.inf, math.inf]  # recent time per call, serial / threaded
        self._mode = True  # threaded
        self._period = PROBE_PERIOD
        self._next_probe = 2 * PROBE_CALLS + PROBE_PERIOD
        self._last_call, self._last_parallel = 0.0, True
        # numba's thread count is set for the call only where it differs at creation
        self._set_threads = self._parallel and self.threads != numba.get_num_threads()
        self._max_steps = self.max_episode_steps or 0
        self._all_active = np.ones(n, dtype=np.bool_)
        by_name = dict(zip(_OUT_PARTS, self._slices))
        # in the order of the single env's info dict
        self._info_slices = [(name, by_name[name]) for name in _INFO_ARRAYS]
        self._spare = 0
        self._any_ended = False
        self._started = False
        self._synced = True
        self._terminations = np.zeros(n, dtype=np.bool_)
        self._autoreset_envs = np.zeros(n, dtype=np.bool_)
        self._obs = np.zeros((n, *self.single_observation_space.shape), dtype=np.float32)

    def _share_buffers(self) -> None:
        """Make each sub-env's static constants, scratch and feature memory views of the
        batch's."""
        for i, env in enumerate(self.envs):
            env._static = self._statics[i]
            env._scratch = self._scratch[i]
            env._mem = self._mems[i]

    def __getstate__(self) -> dict:
        """The vector env for pickling, without its compiled entry points (caches: bound
        again on first use)."""
        state = self.__dict__.copy()
        state["_batch_kernels"] = {}
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._share_buffers()  # pickling copied the views apart

    # ------------------------------------------------------------------ bookkeeping
    def _load_table(self, i: int, start: int = 0) -> None:
        """Copy sub-env ``i``'s reference table from row ``start`` on (the rows before are
        in the batch already) into the padded batch of tables."""
        table = self.envs[i]._ref_table
        rows = table.shape[0]
        if rows > self._tables.shape[1]:
            grown = np.zeros((self.num_envs, max(rows, 2 * self._tables.shape[1]),
                              self._n_ref))
            grown[:, : self._tables.shape[1]] = self._tables
            self._tables = grown
        self._tables[i, start:rows] = table[start:]
        self._table_lens[i] = rows

    def _load(self, i: int) -> None:
        """Take over sub-env ``i``'s episode state (after its reset or its own step)."""
        env = self.envs[i]
        self._states[i] = env.state
        self._ks[i] = env._k
        self._z_rows[i] = env._z_i
        self._z_blocks[i] = env._z_block
        self._load_table(i)

    def _sync(self) -> None:
        """Give every sub-env the batch's episode state (before it is used directly)."""
        if self._synced:
            return
        for i, env in enumerate(self.envs):
            if env.state is None:
                continue
            env.state = self._states[i].copy()
            env._k = int(self._ks[i])
            env._z_i = int(self._z_rows[i])
            env._z_block = self._z_blocks[i].copy()
            env._terminated = bool(self._terminations[i])
        self._synced = True

    def _reset_env(self, i: int, seed=None, options=None):
        obs, info = self.envs[i].reset(seed=seed, options=options)
        self._states[i] = self.envs[i].state
        self._ks[i] = 0
        self._z_rows[i] = NOISE_BLOCK
        self._load_table(i)
        return obs, info

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed=None, options=None):
        n = self.num_envs
        if seed is None:
            seed = [None] * n
        elif isinstance(seed, (list, tuple)):
            if len(seed) != n:
                raise ValueError(
                    f"If seeds are passed as a list the length must match num_envs={n} but "
                    f"got length={len(seed)}."
                )
            seed = [None if s is None else check_int(f"seed of sub-env {i}", s, minimum=0)
                    for i, s in enumerate(seed)]
        else:
            seed = check_int(f"seed (an int, or a list of {n} ints or None)", seed, minimum=0)
            seed = [seed + i for i in range(n)]
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
        mask = np.ones(n, dtype=np.bool_)
        if options is not None and "reset_mask" in options:
            options = dict(options)
            mask = options.pop("reset_mask")
            if not isinstance(mask, np.ndarray):
                raise TypeError(
                    f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
            if mask.shape != (n,):
                raise ValueError(
                    f"`options['reset_mask']` must have shape `({n},)`, got {mask.shape}")
            if mask.dtype != np.bool_:
                raise TypeError(
                    f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
            if not np.any(mask):
                raise ValueError(
                    "`options['reset_mask']` must contain a boolean array with at least "
                    f"one True value, got reset_mask={mask}")
        infos: dict[str, Any] = {}
        self._obs = self._obs.copy()  # the last step returned it
        for i in range(n):
            if mask[i]:
                self._obs[i], info = self._reset_env(i, seed[i], options)
                infos = self._add_info(infos, info, i)
        self._terminations = self._terminations & ~mask
        self._autoreset_envs = self._autoreset_envs & ~mask
        self._any_ended = bool(self._autoreset_envs.any())
        self._spare = 0
        self._started = True
        self._synced = False
        return self._obs.copy(), infos

    def _actions(self, actions) -> np.ndarray:
        shape = (self.num_envs, *self.single_action_space.shape)
        if not (type(actions) is np.ndarray and actions.dtype in (np.float32, np.float64)
                and actions.shape == shape and actions.flags.c_contiguous):
            try:
                a = np.asarray(actions)
            except Exception as exc:
                raise TypeError(f"actions must be array-like: {exc}") from None
            if a.dtype == object or a.dtype == np.bool_ or \
                    not np.issubdtype(a.dtype, np.number) or np.iscomplexobj(a):
                raise TypeError(f"actions must hold real numbers, got dtype {a.dtype}")
            if a.shape != shape:
                raise ValueError(f"actions must have shape {shape}, got {a.shape}")
            # as each sub-env does: checked, clipped float64
            actions = np.clip(np.ascontiguousarray(a, dtype=np.float64), -1.0, 1.0)
        return actions

    def step(self, actions):
        if not self._started:
            raise ResetNeeded("call reset() before step()")
        a = self._actions(actions)
        resetting = None
        active = self._all_active
        if self._any_ended:
            if self.autoreset_mode != AutoresetMode.NEXT_STEP:
                raise ResetNeeded(
                    "autoreset_mode='disabled': reset the ended sub-envs "
                    f"{np.flatnonzero(self._autoreset_envs).tolist()} with "
                    "reset(options={'reset_mask': ...}) before step()")
            resetting = self._autoreset_envs
            active = ~resetting
        res = self._step_compiled(a, active) if self._compiled else None
        if res is None:  # an overridden step, or a model singularity: step each env
            res = self._step_python(a, active)
        fields, obs, rewards, terminated, truncated = res
        self._synced = False
        reset_infos = {}
        if resetting is not None:  # NEXT_STEP autoreset: reward 0, not ended
            for i in np.flatnonzero(resetting):
                obs[i], reset_infos[i] = self._reset_env(int(i))
            self._spare = 0
        infos = self._step_infos(fields, reset_infos)
        self._terminations = terminated
        self._obs = obs
        ended = terminated | truncated
        self._autoreset_envs = ended
        self._any_ended = bool(ended.any())
        if self.render_mode == "human":
            self._sync()
            for env in self.envs:
                env.render()
        return obs, rewards, terminated, truncated, infos

    def _prepare(self, active) -> None:
        """New noise blocks and longer reference tables for the ``active`` sub-envs that
        need them this step, drawn and grown as each env's own step does."""
        z_rows, ks = self._z_rows, self._ks
        for i in np.flatnonzero(active & (z_rows == NOISE_BLOCK)):
            env = self.envs[i]
            if self._random[i]:
                self._z_blocks[i] = env.np_random.standard_normal((NOISE_BLOCK, env._nz))
            z_rows[i] = 0
        preview = self._preview
        for i in np.flatnonzero(active & (ks + 1 + preview > self._table_lens)):
            self.envs[i]._reference_rows(int(ks[i]) + 1, preview)
            self._load_table(int(i), int(self._table_lens[i]))

    def _step_compiled(self, a, active):
        """``(fields, obs, rewards, terminated, truncated)`` of the compiled batch step of
        the ``active`` sub-envs, or ``None`` where it hit a model singularity (nothing
        stepped; the caller steps each env, which ends the episode there)."""
        if self._spare <= 0:
            self._prepare(active)
        args = (self._kern, self._states, a, self._z_blocks, self._z_rows, self._ks,
                self._tables, self._table_lens, self._statics, self._fk, self._fp,
                self._scratch, active, self._max_steps, self._feat, self._mems, self._fstat,
                self._parallel)
        step = self._batch_kernels.get(a.dtype)
        if step is None:  # specialised to the plant and the actions' dtype, dispatch-free
            step = self._batch_kernels[a.dtype] = bind(tracking_env_step_batch, *args,
                                                             label=self.envs[0].plant_spec.name)
        mems = self._mems.copy()
        parallel = self._parallel
        if self._adaptive:
            parallel = self._choose_parallel()
            args = args[:-1] + (parallel,)
        threads = numba.get_num_threads() if self._set_threads and parallel else 0
        try:
            if threads:
                numba.set_num_threads(self.threads)
            fields, obs, rewards, terminated, truncated, bad, spare = step(*args)
        except (ZeroDivisionError, FloatingPointError):
            self._mems[:] = mems  # as if nothing was stepped
            return None
        finally:
            if threads:
                numba.set_num_threads(threads)
        if bad >= 0:  # nothing was stepped
            raise ValueError(f"action must be finite, got {a[bad]} (sub-env {bad})")
        self._spare = spare
        return fields, obs, rewards, terminated, truncated

    def _choose_parallel(self) -> bool:
        """Threads or not for this batch step (``threads=None``): the mode with the
        shorter recent time from one batch step to the next (the whole step, with what
        runs between the calls: threads that wait for work take cores from it). Now and
        then :data:`PROBE_CALLS` calls time the other mode (both at the start); a probe
        that loses doubles the wait for the next one (up to :data:`MAX_PROBE_PERIOD`
        calls), since probing a mode that the cores' load makes slow costs."""
        now = time.perf_counter()
        c = self._calls
        if c:  # the time since the last call goes to that call's mode
            i = int(self._last_parallel)
            old = self._call_time[i]
            dt = now - self._last_call
            self._call_time[i] = dt if old == math.inf else 0.5 * (old + dt)
        self._calls = c + 1
        best = self._call_time[1] <= self._call_time[0]
        probe = self._next_probe
        if c < 2 * PROBE_CALLS:  # the start: each mode in turn
            mode = c < PROBE_CALLS
        elif probe <= c < probe + PROBE_CALLS:  # a probe of the other mode
            mode = not self._mode
            if c == probe:  # timed afresh
                self._call_time[int(mode)] = math.inf
        else:
            if c == probe + PROBE_CALLS:  # the probe is timed: when it lost, wait longer
                self._period = (PROBE_PERIOD if best != self._mode
                                else min(2 * self._period, MAX_PROBE_PERIOD))
                self._next_probe = c + self._period
            mode = self._mode = best
        self._last_call, self._last_parallel = now, mode
        return mode

    def _step_python(self, a, active):
        """The results of ``_step_compiled``, the ``active`` sub-envs stepped by their own
        ``step``, one after the other."""
        bad = ~np.isfinite(a).all(axis=1) & active
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"action must be finite, got {a[i]} (sub-env {i})")
        self._sync()
        n = self.num_envs
        env0 = self.envs[0]
        outs = np.zeros((n, self._nx + 3 * self._nu + env0.plant_spec.n_tracked
                         + self._n_ref + env0.plant_spec.ny + 3))
        obs = np.zeros((n, *self.single_observation_space.shape), dtype=np.float32)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=np.bool_)
        for i in np.flatnonzero(active):
            env = self.envs[i]
            obs[i], rewards[i], terminated[i], _, info = env.step(a[i])
            row = outs[i]
            for name, sl in self._info_slices:
                row[sl] = info[name]
            row[-3] = info["cost"]
            row[-2] = rewards[i]
            row[-1] = (0 if info["termination"] is None
                       else 1 + list(env.termination_reasons).index(info["termination"]))
            self._load(int(i))
        truncated = (active & (self._ks >= self._max_steps) if self._max_steps > 0
                     else np.zeros(n, dtype=np.bool_))
        self._spare = 0
        spec = env0.plant_spec
        fields = split_out(outs, self._nx, self._nu, spec.n_tracked, self._n_ref)
        return fields, obs, rewards, terminated, truncated

    def _step_infos(self, fields, reset_infos):
        """The infos dict ``SyncVectorEnv`` builds from the sub-envs' info dicts (same
        keys, key order, dtypes and ``_key`` masks) from the step's ``fields`` (arrays of
        their own, :func:`~nmpc_gym.envs._kernels.split_out`); ``reset_infos`` holds the
        infos of the sub-envs reset in this step (their rows of ``fields`` are not
        used)."""
        infos: dict[str, Any] = {}
        masks = np.ones((len(_INFO_ARRAYS) + 3, self.num_envs), dtype=np.bool_)
        for j, name in enumerate(_INFO_ARRAYS):
            v = fields[_FIELD[name]]
            for i, info in reset_infos.items():
                v[i] = info[name]
            infos[name] = v
            infos["_" + name] = masks[j]
        t = self._ks * self._dt
        termination = self._reasons[fields[7]]
        cost = fields[6]
        for i, info in reset_infos.items():
            t[i] = info["time"]
            termination[i] = info["termination"]
            cost[i] = info["cost"]
        infos["time"], infos["_time"] = t, masks[-3]
        infos["termination"], infos["_termination"] = termination, masks[-2]
        infos["cost"], infos["_cost"] = cost, masks[-1]
        for i, info in reset_infos.items():  # keys only a subclass's reset gives
            extra = {key: v for key, v in info.items() if key not in infos}
            if extra:
                infos = self._add_info(infos, extra, i)
        return infos

    # ------------------------------------------------------------------ the rest
    def render(self):
        self._sync()
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args, **kwargs) -> tuple:
        self._sync()
        out = []
        for env in self.envs:
            f = getattr(env, name)
            out.append(f(*args, **kwargs) if callable(f) else f)
        return tuple(out)

    def get_attr(self, name: str) -> tuple:
        self._sync()
        return tuple(getattr(env, name) for env in self.envs)

    def set_attr(self, name: str, values) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"values must have length num_envs={self.num_envs}")
        for env, value in zip(self.envs, values):
            setattr(env, name, value)

    @property
    def np_random_seed(self) -> tuple:
        return self.get_attr("np_random_seed")

    @property
    def np_random(self) -> tuple:
        return self.get_attr("np_random")

    def close_extras(self, **kwargs) -> None:
        for env in self.envs:
            env.close()

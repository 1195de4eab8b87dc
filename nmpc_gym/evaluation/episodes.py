"""One seeded episode: the task that names it, its env, and running it to a results record.

:func:`execute_task` is what every backend (:mod:`nmpc_gym.jobs`) runs, in this
process or in a worker: it makes the task's env and policy (both cached per process),
runs the episode with :func:`run_episode` and returns the episode's results record
(:mod:`nmpc_gym.evaluation.records`).

The env of a task is ``gym.make(env_id, **agent_kwargs, **scenario_kwargs)``
(:func:`make_env`): the scenario's plant, and for a learned policy the env interface it
was trained with (its run's :data:`nmpc_gym.agents.learned.AGENT_ENV_KWARGS`, e.g.
``action="residual", control_steps=10``); on a clash the scenario's value wins.

Samples: with ``control_steps > 1`` one env step holds the action for several samples
of ``dt`` and ``info["samples"]`` holds their arrays; :func:`run_episode` measures every
episode on its samples (one row per ``dt``), so an agent acting every 20 ms on the crane
is measured on the same 2 ms samples as the NMPC. An episode cut
(``max_episode_steps``) is in samples too, rounded up to whole env steps.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.envs.registry import import_modules
from nmpc_gym.evaluation.metrics import episode_metrics
from nmpc_gym.evaluation.policies import agent_runs, build_policy, parse_policy_spec
from nmpc_gym.evaluation.records import jsonable
from nmpc_gym.evaluation.scenarios import get_scenario, plant_variant

__all__ = ["SAMPLE_KEYS", "EpisodeTask", "batch_key", "execute_task", "execute_tasks",
           "make_env", "make_vector_env", "run_episode", "run_episodes", "supports_batches",
           "task_agent_run"]

#: The per-sample arrays of an episode (``info[key]`` per sample, or ``info["samples"]``).
SAMPLE_KEYS = ("time", "state", "reference", "tracking_error", "input", "cost")


@dataclass(frozen=True)
class EpisodeTask:
    """One seeded episode of one policy on one env and scenario.

    ``train_seed`` and ``model`` (the fingerprint of the model file,
    :func:`nmpc_gym.evaluation.policies.model_fingerprint`) name the trained model of a learned
    policy (``None`` otherwise) and are part of the episode's identity; ``env_kwargs``
    (sorted ``(name, value)`` pairs) are its training env's interface kwargs; ``zoo``
    (the folder of the shipped agents) and ``imports`` (modules the process that runs it
    imports first, e.g. a user plant registering its env id) are not part of it.
    ``max_episode_steps``: the episode cut, in samples of ``dt``."""

    env_id: str
    scenario: str
    policy: str
    seed: int
    max_episode_steps: int | None = None
    imports: tuple[str, ...] = field(default=(), compare=False)
    train_seed: int | None = None
    model: str | None = None
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    zoo: str | None = field(default=None, compare=False)

    @property
    def key(self) -> tuple[str, str, str, int, int | None, int | None, str | None]:
        return (self.env_id, self.scenario, self.policy, self.seed, self.max_episode_steps,
                self.train_seed, self.model)


def _kwargs_key(kwargs: dict[str, Any]) -> str:
    return json.dumps(jsonable(kwargs), sort_keys=True, default=repr)


def make_env(env_id: str, scenario: str, max_episode_steps: int | None = None,
             agent_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """The env of ``scenario`` (``gym.make`` with the scenario's plant) with the
    interface kwargs of a learned agent (``agent_kwargs``; the scenario's win on a
    clash); ``max_episode_steps`` in samples (rounded up to whole control periods)."""
    kwargs = {**(agent_kwargs or {}), **get_scenario(scenario).make_kwargs(env_id)}
    if max_episode_steps is not None:
        n = int(kwargs.get("control_steps", 1))
        kwargs["max_episode_steps"] = max(1, math.ceil(int(max_episode_steps) / n))
    env = gym.make(env_id, **kwargs)
    # which plant this is (not its parameters): a model learned on it is filed by it
    env.unwrapped.plant_variant = plant_variant(scenario, env_id)
    return env


def _step_samples(info: dict[str, Any]) -> dict[str, np.ndarray]:
    """The per-sample rows of one step: ``info["samples"]``, or the step's own values as
    one row."""
    rows = info.get("samples")
    if rows is not None:
        return {k: np.atleast_1d(np.asarray(rows[k], dtype=np.float64)) for k in SAMPLE_KEYS
                if k in rows}
    return {k: np.asarray(info[k], dtype=np.float64)[None] for k in SAMPLE_KEYS if k in info}


def _policy_action(result: Any, shape: tuple[int, ...]) -> tuple[np.ndarray, Any]:
    """The ``(action, state)`` of a ``predict()`` result, the action as float64 of the
    action space's ``shape`` (a batch of one is accepted).

    :raises TypeError: if ``result`` is not an ``(action, state)`` pair or the action is
        not numbers.
    :raises ValueError: if the action has another size than the action space.
    """
    if not isinstance(result, tuple) or len(result) != 2:
        got = (f"a tuple of {len(result)}" if isinstance(result, tuple)
               else type(result).__name__)
        raise TypeError(f"the policy's predict() must return (action, state) as "
                        f"stable-baselines3's does, got {got}")
    action, state = result
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"the policy's predict() returned an action that is not numbers: "
                        f"{action!r:.80}") from None
    if arr.size != math.prod(shape):
        raise ValueError(f"the policy's predict() returned an action of shape {arr.shape}; "
                         f"the env's action space has shape {shape} (or (1, {shape[0]}) for "
                         f"a batch of one)")
    return arr.reshape(shape), state


class _EpisodeRecorder:
    """What :func:`run_episode` collects of one episode, step by step, and its metrics
    (shared by the single-env and the batched runs, so both measure alike).

    :param base: the episode's (unwrapped) env, for its plant, ``dt``, params and limits.
    :param info: the reset's info dict.
    :param has_stats: whether the policy has ``last_stats`` (solve times, failures).
    """

    _KEYS = ("time", "state", "reference", "tracking_error")

    def __init__(self, base: Any, info: dict[str, Any], has_stats: bool):
        self.base = base
        self.has_stats = has_stats
        self.samples: dict[str, list[np.ndarray]] = {
            k: [np.asarray(info[k], np.float64)[None]] for k in self._KEYS}
        self.samples["input"], self.samples["cost"] = [], []
        self.rewards: list[float] = []  # per step, times its samples: the return over samples
        self.actions: list[np.ndarray] = []  # per sample: the requested action, held
        self.solve_times: list[float] = []
        self.failed = 0

    def stats(self, stats: dict[str, Any]) -> None:
        """Count the policy's statistics of the step's action (its ``last_stats`` row)."""
        self.solve_times.append(float(stats["solve_time"]))
        self.failed += stats.get("status") == "failed"

    def step(self, action: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        """Record one env step: the action applied, its reward and the step's info."""
        shape = self.base.action_space.shape
        rows = _step_samples(info)
        n = rows["time"].shape[0]
        self.rewards.append(float(reward) * n if "samples" in info else float(reward))
        self.actions.append(np.broadcast_to(action, (n, *shape)))
        for k in (*self._KEYS, "input"):
            self.samples[k].append(rows[k].reshape(n, -1) if k != "time" else rows[k])
        if "cost" in rows:
            self.samples["cost"].append(rows["cost"])

    def metrics(self, terminated: bool, truncated: bool, info: dict[str, Any],
                wall_time: float, record_trajectory: bool = False) -> dict[str, Any]:
        """The episode's metrics (see :func:`run_episode`), ``info`` the last step's and
        ``wall_time`` [s] the episode's."""
        base = self.base
        traj = {k: np.concatenate(v) if v else np.zeros(0) for k, v in self.samples.items()}
        period = float(getattr(base, "control_period", base.dt))
        metrics = episode_metrics(
            spec=base.plant_spec, dt=float(base.dt), params=base.params,
            rewards=np.asarray(self.rewards), actions=np.concatenate(self.actions),
            inputs=traj["input"], states=traj["state"][1:],
            tracking_errors=traj["tracking_error"][1:],
            terminated=bool(terminated), truncated=bool(truncated),
            termination=info["termination"],
            solve_times=np.asarray(self.solve_times) if self.has_stats else None,
            solver_failed=self.failed,
            input_bounds=(np.asarray(base.u_low, float), np.asarray(base.u_high, float)),
            costs=traj["cost"] if traj["cost"].size else None, deadline=period,
        )
        metrics["env_steps"] = len(self.rewards)
        metrics["control_steps"] = int(getattr(base, "control_steps", 1))
        metrics["wall_time_s"] = wall_time
        if record_trajectory:
            metrics["trajectory"] = traj
        return metrics


def run_episode(env: gym.Env, policy: Any, seed: int,
                record_trajectory: bool = False) -> dict[str, Any]:
    """Run one episode from ``env.reset(seed=seed)`` (the policy's ``state`` carried from
    step to step, ``episode_start`` true at the first); returns its metrics over every
    sample of ``dt`` (``info["samples"]`` of each step when the env holds an action for
    several samples) and, with ``record_trajectory``, the per-sample arrays ``time``,
    ``state``, ``reference``, ``tracking_error`` (reset sample first) and ``input`` (and
    ``cost``, one row per sample after the reset) under ``"trajectory"``."""
    start = time.perf_counter()
    if hasattr(policy, "seed"):
        policy.seed(seed)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    has_stats = hasattr(policy, "last_stats")
    rec = _EpisodeRecorder(base, info, has_stats)
    shape = base.action_space.shape
    first = True
    state = None  # a recurrent policy's state, carried from step to step
    while True:
        action, state = _policy_action(
            policy.predict(obs, state=state, episode_start=np.array([first]),
                           deterministic=True), shape)
        first = False
        if has_stats:
            rec.stats(policy.last_stats[0])
        obs, reward, terminated, truncated, info = env.step(action)
        rec.step(action, reward, info)
        if terminated or truncated:
            break
    return rec.metrics(terminated, truncated, info, time.perf_counter() - start,
                       record_trajectory)


def _row_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s info dict of a vector env's ``infos`` (Gymnasium's layout: per key
    an array over the sub-envs and a ``_key`` mask; nested dicts alike)."""
    out = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        mask = infos.get("_" + k)
        if mask is not None and not mask[i]:
            continue
        out[k] = _row_info(v, i) if isinstance(v, dict) else v[i]
    return out


def supports_batches(policy: Any) -> bool:
    """Whether ``policy.predict`` on a batch of observations gives per row what separate
    single-env policies give (its class says so with ``batch_equivalent = True``, as
    :class:`~nmpc_gym.agents.nmpc.NMPCPolicy` does); others run one episode at a time
    (a learned agent's network on a batch may round differently from one row at a time;
    a seeded random policy draws per episode)."""
    return getattr(type(policy), "batch_equivalent", False) is True


def run_episodes(venv: Any, policy: Any, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """Run one episode per sub-env of the vector env ``venv`` together, sub-env ``i``
    from ``reset(seed=seeds[i])``, with one batched ``predict`` per step (the policy's
    memory per row, ``episode_start`` true at each row's first step); returns each
    episode's metrics as :func:`run_episode` gives them (the same numbers for a policy
    whose batches are row-wise its single-env calls, :func:`supports_batches`; the wall
    time is the episode's in the batch, from the common start to its end).

    A row whose episode has ended stops counting; it is stepped on with the others (its
    observation the last one the policy saw, then the auto-reset one) until all ended.

    :raises ValueError: if ``seeds`` does not have one seed per sub-env.
    """
    n = int(venv.num_envs)
    seeds = [int(s) for s in seeds]
    if len(seeds) != n:
        raise ValueError(f"run_episodes needs one seed per sub-env: {n} sub-envs, got "
                         f"{len(seeds)} seeds")
    start = time.perf_counter()
    obs, infos = venv.reset(seed=seeds)
    bases = list(venv.envs)
    has_stats = hasattr(policy, "last_stats")
    recs = [_EpisodeRecorder(bases[i], _row_info(infos, i), has_stats) for i in range(n)]
    shape = bases[0].action_space.shape
    results: list[dict[str, Any] | None] = [None] * n
    first = np.ones(n, dtype=np.bool_)
    fed = np.array(obs, copy=True)  # what the policy sees: ended rows keep their last
    state = None
    while True:
        raw, state = policy.predict(fed, state=state, episode_start=first.copy(),
                                    deterministic=True)
        # float64, as run_episode hands each action to its env
        actions = np.asarray(raw, dtype=np.float64).reshape(n, *shape)
        first[:] = False
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        now = time.perf_counter()
        for i in range(n):
            if results[i] is not None:
                continue
            action = actions[i]
            if has_stats:
                recs[i].stats(policy.last_stats[i])
            info = _row_info(infos, i)
            recs[i].step(action, rewards[i], info)
            if terminated[i] or truncated[i]:
                results[i] = recs[i].metrics(terminated[i], truncated[i], info, now - start)
        if all(r is not None for r in results):
            return results
        ended = terminated | truncated
        fed[~ended] = obs[~ended]


_ENV_CACHE: dict[tuple[str, str, int | None, str], gym.Env] = {}
_POLICY_CACHE: dict[tuple[Any, ...], tuple[Any, int | None]] = {}


def task_agent_run(task: EpisodeTask) -> Any:
    """The :class:`nmpc_gym.evaluation.policies.AgentRun` of a learned policy's task (the one with
    its training seed and model fingerprint); ``ValueError`` when it is gone."""
    spec = parse_policy_spec(task.policy)
    runs = agent_runs(spec, task.env_id, task.zoo)
    for run in runs:
        if run.train_seed == task.train_seed and run.fingerprint == task.model:
            return run
    raise ValueError(f"policy {task.policy!r} on {task.env_id}: no model with training seed "
                     f"{task.train_seed} and fingerprint {task.model} (the agent changed "
                     f"since the tasks were made; found "
                     f"{[(r.train_seed, r.fingerprint) for r in runs]})")


def _task_policy(task: EpisodeTask) -> tuple[Any, Any, int | None, tuple, Any]:
    """``(env, policy, training seed, env cache key, parsed spec)`` of a task, both
    cached per process (the policy warmed up once: the first solve of a process loads the
    compiled code, not timed)."""
    import_modules(task.imports)
    agent_kwargs = dict(task.env_kwargs)
    env_key = (task.env_id, task.scenario, task.max_episode_steps, _kwargs_key(agent_kwargs))
    if env_key not in _ENV_CACHE:
        _ENV_CACHE[env_key] = make_env(task.env_id, task.scenario, task.max_episode_steps,
                                       agent_kwargs)
    env = _ENV_CACHE[env_key]
    spec = parse_policy_spec(task.policy)
    pol_key = (*env_key, task.policy, task.train_seed, task.model)
    if pol_key not in _POLICY_CACHE:
        run = task_agent_run(task) if spec.is_rl else None
        built = build_policy(spec, env, task.env_id, run, task.zoo)
        if hasattr(built[0], "last_stats"):
            # warm-up: the first solve of a process loads the compiled code; not timed
            obs, _ = env.reset(seed=task.seed)
            built[0].predict(obs, episode_start=np.array([True]), deterministic=True)
        _POLICY_CACHE[pol_key] = built
    policy, train_seed = _POLICY_CACHE[pol_key]
    return env, policy, train_seed, env_key, spec


def _record(task: EpisodeTask, spec: Any, plant: Any, train_seed: int | None,
            metrics: dict[str, Any]) -> dict[str, Any]:
    """The results record of a task's episode from its metrics."""
    agent_kwargs = dict(task.env_kwargs)
    record = {
        "env_id": task.env_id,
        "scenario": task.scenario,
        "agent": task.policy,
        "label": spec.label(plant.name),
        "seed": task.seed,
        "max_episode_steps": task.max_episode_steps,
        "train_seed": task.train_seed if spec.is_rl else train_seed,
        "model": task.model,
        "env_kwargs": {k: v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)
                       for k, v in agent_kwargs.items()},
        "plant": plant.name,
        "error_unit": plant.tracked.units[0],
        **metrics,
    }
    return jsonable(record)


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one task in this process (envs and policies cached per process); returns its
    results record."""
    env, policy, train_seed, _, spec = _task_policy(task)
    metrics = run_episode(env, policy, task.seed)
    return _record(task, spec, env.unwrapped.plant_spec, train_seed, metrics)


def batch_key(task: EpisodeTask) -> tuple:
    """What the tasks that can run together in one vector env share: everything but the
    seed (env, scenario, policy, episode cut, trained model, env kwargs, imports, zoo)."""
    return (task.env_id, task.scenario, task.policy, task.max_episode_steps,
            task.train_seed, task.model, task.env_kwargs, task.imports, task.zoo)


_VECTOR_CACHE: dict[tuple[Any, ...], Any] = {}


def make_vector_env(env_id: str, scenario: str, num_envs: int,
                    max_episode_steps: int | None = None,
                    agent_kwargs: dict[str, Any] | None = None) -> Any:
    """The native vector env (:class:`~nmpc_gym.envs.vector.TrackingVectorEnv`) of
    ``num_envs`` copies of :func:`make_env`'s env (the same kwargs and episode cut)."""
    kwargs = {**(agent_kwargs or {}), **get_scenario(scenario).make_kwargs(env_id)}
    if max_episode_steps is not None:
        n = int(kwargs.get("control_steps", 1))
        kwargs["max_episode_steps"] = max(1, math.ceil(int(max_episode_steps) / n))
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        **kwargs)


def execute_tasks(tasks: Sequence[EpisodeTask]) -> list[dict[str, Any]]:
    """Run tasks that differ only in their seeds (:func:`batch_key`) in this process and
    return their records, in the order of ``tasks``.

    Where the policy supports batches (:func:`supports_batches`) and the env steps one
    sample per step, all episodes run together in one native vector env with one batched
    ``predict`` per step (:func:`run_episodes`); their records are those
    :func:`execute_task` gives, the wall times aside. Otherwise (a learned agent, a
    baseline, ``control_steps > 1``, a single task) each runs on its own with
    :func:`execute_task`.

    :raises ValueError: if the tasks differ in more than their seeds, or a seed repeats.
    """
    tasks = list(tasks)
    if not tasks:
        return []
    keys = {batch_key(t) for t in tasks}
    if len(keys) > 1:
        raise ValueError(f"execute_tasks runs tasks that differ only in their seeds; got "
                         f"{len(keys)} groups (env, scenario, policy, cut, model)")
    seeds = [t.seed for t in tasks]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"execute_tasks got a seed more than once: {seeds}")
    env, policy, train_seed, env_key, spec = _task_policy(tasks[0])
    base = env.unwrapped
    if (len(tasks) < 2 or not supports_batches(policy)
            or int(getattr(base, "control_steps", 1)) != 1):
        return [execute_task(t) for t in tasks]
    task = tasks[0]
    vkey = (*env_key, len(tasks))
    if vkey not in _VECTOR_CACHE:
        venv = make_vector_env(task.env_id, task.scenario, len(tasks),
                               task.max_episode_steps, dict(task.env_kwargs))
        # warm-up of the batched kernel (compiled or loaded at the first batch): not timed
        obs, _ = venv.reset(seed=seeds)
        policy.predict(obs, episode_start=np.ones(len(tasks), dtype=np.bool_))
        policy.predict(obs, episode_start=np.zeros(len(tasks), dtype=np.bool_))
        _VECTOR_CACHE[vkey] = venv
    venv = _VECTOR_CACHE[vkey]
    metrics = run_episodes(venv, policy, seeds)
    return [_record(t, spec, base.plant_spec, train_seed, m) for t, m in zip(tasks, metrics)]

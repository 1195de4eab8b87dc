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
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.envs.registry import import_modules
from nmpc_gym.evaluation.metrics import episode_metrics
from nmpc_gym.evaluation.policies import agent_runs, build_policy, parse_policy_spec
from nmpc_gym.evaluation.records import jsonable
from nmpc_gym.evaluation.scenarios import get_scenario

__all__ = ["SAMPLE_KEYS", "EpisodeTask", "execute_task", "make_env", "run_episode",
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
    return gym.make(env_id, **kwargs)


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
    keys = ("time", "state", "reference", "tracking_error")
    samples: dict[str, list[np.ndarray]] = {k: [np.asarray(info[k], np.float64)[None]]
                                            for k in keys}
    samples["input"], samples["cost"] = [], []
    rewards: list[float] = []  # per step, times its samples: the return over samples
    actions: list[np.ndarray] = []  # per sample: the requested action, held
    solve_times: list[float] = []
    failed = 0
    first = True
    has_stats = hasattr(policy, "last_stats")
    shape = base.action_space.shape
    state = None  # a recurrent policy's state, carried from step to step
    while True:
        action, state = _policy_action(
            policy.predict(obs, state=state, episode_start=np.array([first]),
                           deterministic=True), shape)
        first = False
        if has_stats:
            stats = policy.last_stats[0]
            solve_times.append(float(stats["solve_time"]))
            failed += stats.get("status") == "failed"
        obs, reward, terminated, truncated, info = env.step(action)
        rows = _step_samples(info)
        n = rows["time"].shape[0]
        rewards.append(float(reward) * n if "samples" in info else float(reward))
        actions.append(np.broadcast_to(action, (n, *shape)))
        for k in (*keys, "input"):
            samples[k].append(rows[k].reshape(n, -1) if k != "time" else rows[k])
        if "cost" in rows:
            samples["cost"].append(rows["cost"])
        if terminated or truncated:
            break
    traj = {k: np.concatenate(v) if v else np.zeros(0) for k, v in samples.items()}
    period = float(getattr(base, "control_period", base.dt))
    metrics = episode_metrics(
        spec=base.plant_spec, dt=float(base.dt), params=base.params,
        rewards=np.asarray(rewards), actions=np.concatenate(actions), inputs=traj["input"],
        states=traj["state"][1:], tracking_errors=traj["tracking_error"][1:],
        terminated=bool(terminated), truncated=bool(truncated),
        termination=info["termination"],
        solve_times=np.asarray(solve_times) if has_stats else None, solver_failed=failed,
        input_bounds=(np.asarray(base.u_low, float), np.asarray(base.u_high, float)),
        costs=traj["cost"] if traj["cost"].size else None, deadline=period,
    )
    metrics["env_steps"] = len(rewards)
    metrics["control_steps"] = int(getattr(base, "control_steps", 1))
    metrics["wall_time_s"] = time.perf_counter() - start
    if record_trajectory:
        metrics["trajectory"] = traj
    return metrics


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


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one task in this process (envs and policies cached per process); returns its
    results record."""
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
        built = build_policy(spec, env, task.env_id, run)
        if hasattr(built[0], "last_stats"):
            # warm-up: the first solve of a process loads the compiled code; not timed
            obs, _ = env.reset(seed=task.seed)
            built[0].predict(obs, episode_start=np.array([True]), deterministic=True)
        _POLICY_CACHE[pol_key] = built
    policy, train_seed = _POLICY_CACHE[pol_key]
    metrics = run_episode(env, policy, task.seed)
    plant = env.unwrapped.plant_spec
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

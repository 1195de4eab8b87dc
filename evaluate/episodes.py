"""One seeded episode: the task that names it, its env, and running it to a results record.

:func:`execute_task` is what every backend (:mod:`evaluate.backends`) runs, in this
process or in a worker: it makes the task's env and policy (both cached per process),
runs the episode with :func:`run_episode` and returns the episode's results record
(:mod:`evaluate.records`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from evaluate.metrics import episode_metrics
from evaluate.policies import build_policy, parse_policy_spec
from evaluate.records import jsonable
from evaluate.scenarios import get_scenario
from nmpc_gym.envs.registry import import_modules

__all__ = ["EpisodeTask", "execute_task", "make_env", "run_episode"]


@dataclass(frozen=True)
class EpisodeTask:
    """One seeded episode of one policy on one env and scenario; ``imports``: modules
    the process that runs it imports first (a user plant registering its env id), not
    part of the episode's identity."""

    env_id: str
    scenario: str
    policy: str
    seed: int
    max_episode_steps: int | None = None
    imports: tuple[str, ...] = field(default=(), compare=False)

    @property
    def key(self) -> tuple[str, str, str, int, int | None]:
        return (self.env_id, self.scenario, self.policy, self.seed, self.max_episode_steps)


def make_env(env_id: str, scenario: str, max_episode_steps: int | None = None) -> gym.Env:
    """The env of ``scenario`` (``gym.make`` with the scenario's plant)."""
    kwargs = get_scenario(scenario).make_kwargs(env_id)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    return gym.make(env_id, **kwargs)


def run_episode(env: gym.Env, policy: Any, seed: int,
                record_trajectory: bool = False) -> dict[str, Any]:
    """Run one episode from ``env.reset(seed=seed)``; returns its metrics (and, with
    ``record_trajectory``, the arrays ``time``, ``state``, ``reference``,
    ``tracking_error`` (reset sample first) and ``input`` under ``"trajectory"``)."""
    start = time.perf_counter()
    if hasattr(policy, "seed"):
        policy.seed(seed)
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    keys = ("time", "state", "reference", "tracking_error")
    samples: dict[str, list[np.ndarray]] = {k: [np.copy(info[k])] for k in keys}
    rewards: list[float] = []
    actions: list[np.ndarray] = []
    inputs: list[np.ndarray] = []
    solve_times: list[float] = []
    failed = 0
    first = True
    has_stats = hasattr(policy, "last_stats")
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([first]), deterministic=True)
        first = False
        action = np.asarray(action, dtype=np.float64).reshape(base.action_space.shape)
        if has_stats:
            stats = policy.last_stats[0]
            solve_times.append(float(stats["solve_time"]))
            failed += stats.get("status") == "failed"
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        actions.append(action)
        inputs.append(np.copy(info["input"]))
        for k in keys:
            samples[k].append(np.copy(info[k]))
        if terminated or truncated:
            break
    traj = {k: np.asarray(v, dtype=np.float64) for k, v in samples.items()}
    traj["input"] = np.asarray(inputs, dtype=np.float64)
    metrics = episode_metrics(
        spec=base.plant_spec, dt=float(base.dt), params=base.params,
        rewards=np.asarray(rewards),
        actions=np.asarray(actions), inputs=traj["input"], states=traj["state"][1:],
        tracking_errors=traj["tracking_error"][1:], terminated=bool(terminated),
        truncated=bool(truncated), termination=info["termination"],
        solve_times=np.asarray(solve_times) if has_stats else None, solver_failed=failed,
    )
    metrics["wall_time_s"] = time.perf_counter() - start
    if record_trajectory:
        metrics["trajectory"] = traj
    return metrics


_ENV_CACHE: dict[tuple[str, str, int | None], gym.Env] = {}
_POLICY_CACHE: dict[tuple[str, str, str, int | None], tuple[Any, int | None]] = {}


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one task in this process (envs and policies cached per process); returns its
    results record."""
    import_modules(task.imports)
    env_key = (task.env_id, task.scenario, task.max_episode_steps)
    if env_key not in _ENV_CACHE:
        _ENV_CACHE[env_key] = make_env(*env_key)
    env = _ENV_CACHE[env_key]
    pol_key = (*env_key, task.policy)
    if pol_key not in _POLICY_CACHE:
        built = build_policy(parse_policy_spec(task.policy), env, task.env_id)
        if hasattr(built[0], "last_stats"):
            # warm-up: the first solve of a process loads the compiled code; not timed
            obs, _ = env.reset(seed=task.seed)
            built[0].predict(obs, episode_start=np.array([True]), deterministic=True)
        _POLICY_CACHE[pol_key] = built
    policy, train_seed = _POLICY_CACHE[pol_key]
    metrics = run_episode(env, policy, task.seed)
    spec = parse_policy_spec(task.policy)
    plant = env.unwrapped.plant_spec
    record = {
        "env_id": task.env_id,
        "scenario": task.scenario,
        "agent": task.policy,
        "label": spec.label(plant.name),
        "seed": task.seed,
        "max_episode_steps": task.max_episode_steps,
        "train_seed": train_seed,
        "plant": plant.name,
        "error_unit": plant.tracked_units[0] if plant.tracked_units else "",
        **metrics,
    }
    return jsonable(record)

"""Evaluate any policy with ``predict()`` on the same seeded episodes of the nmpc_gym envs.

    python -m evaluate.run --policy nmpc --policy ppo --policy ppo:path/to/model.zip \\
        [--env nmpc_gym/Arm-v0 ...] [--scenario default --scenario mismatch ...] \\
        [--episodes 10] [--seed 0] [--workers 2] [--backend local|ray] \\
        [--out reports/results.jsonl] [--max-episode-steps N]

Policy specs (``--policy``, repeatable):

- ``nmpc``: NMPC + EKF with its default settings (Gauss-Newton solver);
- ``nmpc-cg``: NMPC + EKF with the paper's conjugate-gradient solver (``method="cg"``);
- ``baseline``: the env's classical controller -- arm ``ComputedTorquePD``, crane
  ``FlatnessFeedforward`` (flatness torques, friction feedforward, PD), robot
  ``ReferenceFeedforward`` (Kanayama);
- ``ppo``, ``sac``, ``td3``: the shipped agent ``agents_zoo/<algo>/<env>/model.zip``;
- ``ppo:PATH``, ``sac:PATH``, ``td3:PATH``: a user-trained SB3 model (the zip or its
  folder; the ``vecnormalize.pkl`` and ``config.json`` next to it are used);
- ``random``: uniform random actions (seeded by the episode seed); ``zero``: action 0.

Every policy of an env and scenario sees the same episodes: episode ``i`` starts with
``env.reset(seed=seed + i)`` (initial state, reference, disturbance and noise draws);
the controllers keep their nominal models whatever the scenario's plant
(:mod:`evaluate.scenarios`).

Results are appended to ``--out`` as JSON lines, one per episode, as soon as each
finishes (metrics: :mod:`evaluate.metrics`). A rerun with the same file skips the
episodes already in it, so an interrupted run resumes and loses nothing; a line that is
not valid JSON (e.g. cut by an interruption) is reported on stderr and skipped, and that
episode is run again. An episode is identified by (env, scenario, agent, seed,
max_episode_steps).

Backends (``--backend``): ``local`` (default), a process pool of ``--workers`` processes
(``--workers 0``: in this process); ``ray`` runs the same episode function as Ray tasks
(needs ``pip install ray``; not part of the tested set-up). Episodes are independent
and seeded, so every backend gives the same metrics (solve and wall times aside).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

import nmpc_gym
from evaluate.metrics import episode_metrics
from evaluate.scenarios import get_scenario, scenario_names

try:
    from tqdm import tqdm
except ImportError:  # optional
    tqdm = None

__all__ = [
    "AGENTS_ZOO",
    "Backend",
    "EpisodeTask",
    "LocalBackend",
    "PolicySpec",
    "RayBackend",
    "RandomPolicy",
    "ResultsFile",
    "SerialBackend",
    "ZeroPolicy",
    "build_policy",
    "make_backend",
    "make_tasks",
    "parse_policy_spec",
    "run_episode",
    "run_tasks",
]

#: The shipped trained agents: ``agents_zoo/<algo>/<env>/model.zip``.
AGENTS_ZOO = Path(__file__).resolve().parents[1] / "agents_zoo"
RL_ALGOS = ("ppo", "sac", "td3")
ERROR_UNITS = {"nmpc_gym/Arm-v0": "rad", "nmpc_gym/Crane-v0": "m",
               "nmpc_gym/MobileRobot-v0": "m"}
BASELINE_NAMES = {"nmpc_gym/Arm-v0": "computed-torque-pd", "nmpc_gym/Crane-v0": "flatness-pd",
                  "nmpc_gym/MobileRobot-v0": "kanayama"}
#: Record fields that depend on the machine's speed, not on the seeds.
TIMING_FIELDS = ("wall_time_s", "solver")


# ---------------------------------------------------------------------------- policies
class ZeroPolicy:
    """Always action 0 (the middle of each input range)."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Zeros of the action's shape (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return np.zeros(shape, dtype=np.float32), state


class RandomPolicy:
    """Uniform random actions in [-1, 1], reseeded with each episode's seed."""

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        self.action_dim = action_dim
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int) -> None:
        """Restart the random stream (called by :func:`run_episode` at each reset)."""
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Uniform random actions (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32), state


@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` spec.

    :param spec: the spec as given (the ``agent`` name in the results).
    :param kind: nmpc, nmpc-cg, baseline, random, zero, ppo, sac or td3.
    :param path: the model of a user-trained agent (``None``: the shipped one).
    """

    spec: str
    kind: str
    path: str | None = None

    @property
    def is_rl(self) -> bool:
        return self.kind in RL_ALGOS

    def model_path(self, env_id: str) -> Path:
        """The model zip of an RL spec for ``env_id``."""
        if not self.is_rl:
            raise ValueError(f"{self.spec!r} is not an RL agent")
        if self.path is not None:
            path = Path(self.path)
            return path / "model.zip" if path.is_dir() else path
        return AGENTS_ZOO / self.kind / env_id.split("/")[-1] / "model.zip"

    def label(self, env_id: str) -> str:
        """A readable name for the reports."""
        if self.kind == "nmpc":
            return "NMPC+EKF (Gauss-Newton)"
        if self.kind == "nmpc-cg":
            return "NMPC+EKF (CG, paper)"
        if self.kind == "baseline":
            return BASELINE_NAMES.get(env_id, "baseline")
        if self.is_rl:
            return self.kind.upper() + ("" if self.path is None else f" ({self.path})")
        return self.kind


POLICY_KINDS = ("nmpc", "nmpc-cg", "baseline", "random", "zero", *RL_ALGOS)


def parse_policy_spec(spec: str) -> PolicySpec:
    """Parse ``nmpc``, ``ppo``, ``sac:path/model.zip``, ...; ``ValueError`` otherwise."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"empty policy spec {spec!r}")
    kind, sep, path = spec.strip().partition(":")
    kind = kind.lower()
    if kind not in POLICY_KINDS:
        raise ValueError(
            f"unknown policy {spec!r}; known: {', '.join(POLICY_KINDS)} "
            f"(and ppo:PATH, sac:PATH, td3:PATH for a trained model)"
        )
    if sep:
        if kind not in RL_ALGOS:
            raise ValueError(f"policy {kind!r} takes no path (got {spec!r})")
        if not path:
            raise ValueError(f"policy spec {spec!r} needs a model path after ':'")
        return PolicySpec(spec.strip(), kind, path)
    return PolicySpec(spec.strip(), kind)


def build_policy(spec: PolicySpec, env: gym.Env, env_id: str) -> tuple[Any, int | None]:
    """The policy of ``spec`` for ``env`` and its training seed (RL agents; else None).

    Raises ``ValueError`` for a model trained on another env or with other spaces, and
    ``FileNotFoundError`` for a missing model."""
    from nmpc_gym.agents import (
        ComputedTorquePD,
        FlatnessFeedforward,
        NMPCPolicy,
        ReferenceFeedforward,
    )

    nu = int(env.action_space.shape[0])
    if spec.kind == "nmpc":
        return NMPCPolicy.for_env(env), None
    if spec.kind == "nmpc-cg":
        return NMPCPolicy.for_env(env, method="cg"), None
    if spec.kind == "baseline":
        makers: dict[str, Callable[[gym.Env], Any]] = {
            "nmpc_gym/Arm-v0": ComputedTorquePD.for_env,
            "nmpc_gym/Crane-v0": FlatnessFeedforward.for_env,
            "nmpc_gym/MobileRobot-v0": ReferenceFeedforward.for_env,
        }
        if env_id not in makers:
            raise ValueError(f"no classical baseline for {env_id}")
        return makers[env_id](env), None
    if spec.kind == "random":
        return RandomPolicy(nu), None
    if spec.kind == "zero":
        return ZeroPolicy(nu), None
    from train.rl import load_agent

    path = spec.model_path(env_id)
    if not path.exists():
        hint = (f"; train it with `python -m train.rl --algo {spec.kind} --env {env_id}`"
                if spec.path is None else "")
        raise FileNotFoundError(f"policy {spec.spec!r}: no model {path}{hint}")
    agent = load_agent(path, algo=spec.kind, env=env)
    return agent, agent.config.get("seed")


# ---------------------------------------------------------------------------- episodes
@dataclass(frozen=True)
class EpisodeTask:
    """One seeded episode of one policy on one env and scenario."""

    env_id: str
    scenario: str
    policy: str
    seed: int
    max_episode_steps: int | None = None

    @property
    def key(self) -> tuple[str, str, str, int, int | None]:
        return (self.env_id, self.scenario, self.policy, self.seed, self.max_episode_steps)


def record_key(record: dict[str, Any]) -> tuple[str, str, str, int, int | None]:
    """The :attr:`EpisodeTask.key` of a results record."""
    return (record["env_id"], record["scenario"], record["agent"], int(record["seed"]),
            record.get("max_episode_steps"))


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
        env_name=type(base).__name__, dt=float(base.dt), params=base.params,
        tracked_names=[base.reference_columns[c] for c in base.tracking_columns],
        input_names=list(base.model.input_names), rewards=np.asarray(rewards),
        actions=np.asarray(actions), inputs=traj["input"], states=traj["state"][1:],
        tracking_errors=traj["tracking_error"][1:], terminated=bool(terminated),
        truncated=bool(truncated), termination=info["termination"],
        solve_times=np.asarray(solve_times) if has_stats else None, solver_failed=failed,
    )
    metrics["wall_time_s"] = time.perf_counter() - start
    if record_trajectory:
        metrics["trajectory"] = traj
    return metrics


def jsonable(value: Any) -> Any:
    """``value`` with numpy types turned into Python ones and non-finite floats into None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


_ENV_CACHE: dict[tuple[str, str, int | None], gym.Env] = {}
_POLICY_CACHE: dict[tuple[str, str, str, int | None], tuple[Any, int | None]] = {}


def execute_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one task in this process (envs and policies cached per process); returns its
    results record."""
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
    record = {
        "env_id": task.env_id,
        "scenario": task.scenario,
        "agent": task.policy,
        "label": spec.label(task.env_id),
        "seed": task.seed,
        "max_episode_steps": task.max_episode_steps,
        "train_seed": train_seed,
        "error_unit": ERROR_UNITS.get(task.env_id, ""),
        **metrics,
    }
    return jsonable(record)


def _init_worker() -> None:
    """Worker set-up: one thread per process for torch and BLAS."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


# ---------------------------------------------------------------------------- backends
class Backend(Protocol):
    """Runs tasks and yields their results as they finish (any order)."""

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        """Yield ``fn(task)`` for every task."""
        ...


class SerialBackend:
    """Runs the tasks one after the other in this process."""

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield fn(task)


class LocalBackend:
    """A pool of ``workers`` processes (spawned, one torch thread each)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(self.workers, mp_context=ctx,
                                 initializer=_init_worker) as pool:
            pending = {pool.submit(fn, t) for t in tasks}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        yield future.result()
            finally:
                for future in pending:
                    future.cancel()


class RayBackend:
    """Ray tasks, one per episode. Connects to the cluster at ``address`` (or the
    ``RAY_ADDRESS`` environment variable); otherwise starts a local Ray bound to
    127.0.0.1. Needs the ``ray`` package (``pip install -e .[ray]``)."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError(
                "--backend ray needs the ray package (pip install 'ray[default]')"
            ) from None
        self.ray = ray
        if not ray.is_initialized():
            address = address or os.environ.get("RAY_ADDRESS") or None
            if address is None:  # a private local instance on the loopback interface
                ray.init(num_cpus=num_cpus, include_dashboard=False, ignore_reinit_error=True,
                         _node_ip_address="127.0.0.1")
            else:
                ray.init(address=address, include_dashboard=False, ignore_reinit_error=True)

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        ray = self.ray

        def remote_task(task: EpisodeTask) -> dict[str, Any]:
            _init_worker()
            return fn(task)

        remote = ray.remote(num_cpus=1)(remote_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)


def make_backend(name: str, workers: int) -> Backend:
    """``local`` (``workers`` processes; 0 or 1: serial in this process) or ``ray``."""
    if name == "local":
        return SerialBackend() if workers <= 1 else LocalBackend(workers)
    if name == "ray":
        return RayBackend(num_cpus=workers if workers > 0 else None)
    raise ValueError(f"unknown backend {name!r}; known: local, ray")


# ---------------------------------------------------------------------------- results file
class ResultsFile:
    """The JSON-lines results of a run, read tolerantly and appended to line by line."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.corrupted: list[tuple[int, str]] = []

    def load(self, report: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
        """The valid records; lines that are not a JSON object with the key fields are
        reported (``report``, default stderr) and skipped."""
        report = report or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.corrupted = []
        if not self.path.is_file():
            return []
        records = []
        with open(self.path, encoding="utf-8", errors="replace") as f:
            for i, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    if not isinstance(rec, dict):
                        raise TypeError("not a JSON object")
                    record_key(rec)
                except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                    self.corrupted.append((i, line.rstrip("\n")))
                    report(f"{self.path}:{i}: corrupted results line skipped ({exc})")
                    continue
                records.append(rec)
        return records

    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a line (after a newline if the file ends without one),
        flushed to disk."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        needs_newline = False
        if self.path.is_file() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                needs_newline = f.read(1) != b"\n"
        with open(self.path, "a", encoding="utf-8") as f:
            if needs_newline:
                f.write("\n")
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())


# ---------------------------------------------------------------------------- the run
def make_tasks(env_ids: Iterable[str], scenarios: Iterable[str], policies: Iterable[str],
               episodes: int, seed: int = 0,
               max_episode_steps: int | dict[str, int | None] | None = None
               ) -> list[EpisodeTask]:
    """All episode tasks; episode ``i`` of every policy uses ``seed + i``. The policy
    specs and scenario names are validated (``ValueError`` for unknown ones)."""
    scenarios = list(scenarios)
    policies = [parse_policy_spec(p).spec for p in policies]
    for s in scenarios:
        get_scenario(s)
    tasks = []
    for env_id in env_ids:
        if env_id not in nmpc_gym.ENV_IDS:
            raise ValueError(f"unknown env {env_id!r}; known: {list(nmpc_gym.ENV_IDS)}")
        steps = (max_episode_steps.get(env_id) if isinstance(max_episode_steps, dict)
                 else max_episode_steps)
        for scenario in scenarios:
            for policy in policies:
                for i in range(episodes):
                    tasks.append(EpisodeTask(env_id, scenario, policy, seed + i, steps))
    return tasks


def check_policies(tasks: Sequence[EpisodeTask]) -> None:
    """Build each (env, policy) pair once here, so that a missing model or a model for
    the wrong env fails before any episode runs."""
    seen: set[tuple[str, str]] = set()
    for t in tasks:
        if (t.env_id, t.policy) in seen:
            continue
        seen.add((t.env_id, t.policy))
        spec = parse_policy_spec(t.policy)
        if spec.is_rl:
            env = gym.make(t.env_id)
            try:
                build_policy(spec, env, t.env_id)
            finally:
                env.close()


def run_tasks(tasks: Sequence[EpisodeTask], results: ResultsFile | str | Path,
              backend: Backend | None = None, progress: bool = True,
              report: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Run the tasks not yet in ``results`` and append each record as it finishes;
    returns the records of ``tasks`` (old and new)."""
    results = results if isinstance(results, ResultsFile) else ResultsFile(results)
    existing = {record_key(r): r for r in results.load(report)}
    todo = [t for t in tasks if t.key not in existing]
    if todo:
        check_policies(todo)
    # the slowest episodes first (NMPC, long episodes), so the pool ends together
    todo.sort(key=lambda t: (not t.policy.startswith("nmpc"),
                             t.env_id != "nmpc_gym/Crane-v0"))
    backend = backend or SerialBackend()
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="episode",
               file=sys.stderr, dynamic_ncols=True) if (progress and tqdm) else None
    try:
        for record in backend.run(execute_task, todo):
            results.append(record)
            existing[record_key(record)] = record
            if bar is not None:
                bar.set_postfix_str(f"{record['env_id'].split('/')[-1]} {record['scenario']} "
                                    f"{record['agent']}", refresh=False)
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return [existing[t.key] for t in tasks if t.key in existing]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m evaluate.run",
                                description="Evaluate policies on seeded nmpc_gym episodes.")
    p.add_argument("--policy", action="append", required=True,
                   help=f"policy spec (repeatable): {', '.join(POLICY_KINDS)}, algo:PATH")
    p.add_argument("--env", action="append", default=None,
                   help="env id or short name (repeatable; default: all)")
    p.add_argument("--scenario", action="append", default=None,
                   help=f"scenario (repeatable; default: default): {', '.join(scenario_names())}")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument("--out", type=Path, default=Path("reports/results.jsonl"))
    p.add_argument("--max-episode-steps", type=int, default=None)
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    from train.rl import resolve_env_id

    try:
        args.env = [resolve_env_id(e) for e in (args.env or nmpc_gym.ENV_IDS)]
        for s in args.scenario or ["default"]:
            get_scenario(s)
        for spec in args.policy:
            parse_policy_spec(spec)
    except ValueError as exc:
        p.error(str(exc))
    args.scenario = args.scenario or ["default"]
    return args


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the evaluation and print per (env, scenario, agent) aggregates."""
    from evaluate.metrics import aggregate

    args = parse_args(argv)
    tasks = make_tasks(args.env, args.scenario, args.policy, args.episodes, args.seed,
                       args.max_episode_steps)
    try:
        records = run_tasks(tasks, args.out, make_backend(args.backend, args.workers),
                            progress=args.progress)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env_id"], r["scenario"], r["agent"]), []).append(r)
    for (env_id, scenario, agent), recs in groups.items():
        a = aggregate(recs)
        lo, hi = a["tracking_rmse_iqm_ci"]
        print(f"{env_id} {scenario} {agent}: tracking RMSE IQM {a['tracking_rmse_iqm']:.4g} "
              f"[{lo:.4g}, {hi:.4g}] {recs[0]['error_unit']}, return mean "
              f"{a['return_mean']:.1f}, terminations {a['terminations']}/{a['episodes']}")
    return records


if __name__ == "__main__":
    main()

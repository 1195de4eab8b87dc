"""Train the shipped set of RL agents (resumable), locally or on Ray.

    nmpc-gym train-sweep [--dry-run] [--backend local|ray] [--workers 2] [-f agents_zoo]
        [--algo ppo ...] [--env arm ...] [--seeds 0 1 2] [--variant plain|residual|stack ...]

The plan, in priority order (what finishes first is the most useful):

1. PPO (1M steps) on the three envs, training seed 0;
2. PPO with residual actions (``action="residual"``, stored under ``<folder>/residual``), seed 0;
3. SAC and TD3 (200k steps) on the three envs, seed 0;
4. PPO on the last 4 observations (``frame_stack: 4``, stored under ``<folder>/stack``) on
   the arm and the crane, seed 0: the envs whose measurements are not their state (the
   arm measures angles only, the crane's rope lengths leave the load's swing to be
   inferred from how they move); the robot measures its whole kinematic state;
5. seeds 1 and 2 of all of them, in the same order.

Budgets and hyperparameters are those of ``nmpc_gym/training/hyperparams/<algo>.yml`` (the crane's
entries train with ``control_steps=10``); every run is one ``nmpc-gym train`` run
(:func:`nmpc_gym.training.rl.train`) with 1 torch thread, written to the store ``-f`` (default: the
shipped ``agents_zoo/``, since this command is what makes the shipped agents; ``-f
runs/zoo`` for a private set) in the rl-baselines3-zoo layout (:mod:`nmpc_gym.agents.store`).

**Resumable**: a complete run is skipped; an interrupted one continues from its last
checkpoint (model, VecNormalize statistics and replay buffer); a run's folder appears only
when the run is complete, so stopping the sweep (Ctrl-C, a lost machine) at any time and
starting it again with the same command loses at most the steps since each running job's
last checkpoint (10 per run). A run is locked while it trains
(``nmpc_gym.training.rl.RunLock``, a :class:`nmpc_gym.jobs.RunLock`), so two sweeps over
the same store (e.g. one per core, over overlapping plans) never train the same run at
once: the second skips it.

**Backends**: ``--backend local`` (default) runs ``--workers`` jobs at a time in a process
pool, a fresh process per job; ``--backend ray`` submits them as Ray tasks (1 CPU each, a
fresh worker process per task) to a local Ray instance on 127.0.0.1 with ``--workers``
CPUs, or to the cluster at ``RAY_ADDRESS`` (then the code is shipped as the job's working
directory and ``-f`` must be a path every node sees, e.g. a shared file system). The
same job gives the same run on either backend (seeded, single-threaded).

``--dry-run`` prints the plan: each run's status (complete, resumes at N steps, new) and
its estimated wall time (from the completed runs of the same agent and env in the store
when there are some, else from the speeds measured on the 2-core machine that each
plant declares, :func:`steps_per_s`), and the total with ``--workers`` jobs at a time.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import sys
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nmpc_gym.agents import store as zoo
from nmpc_gym.agents import zoo_layout
from nmpc_gym.cli import int_range
from nmpc_gym.jobs import LocalBackend, RayBackend, single_thread

__all__ = ["Job", "estimate_s", "job_argv", "job_status", "main", "plan_wall_s", "run_job",
           "run_jobs", "shipped_plan", "steps_per_s", "training_estimates"]

REPO = Path(__file__).resolve().parents[2]
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: The shipped envs, in plan order (the shipped plants' declarations), and the training
#: seeds of the shipped set.
ENV_IDS, SEEDS = zoo.SHIPPED_ENV_IDS, zoo.SHIPPED_SEEDS
#: Env steps per second of a job where its plant declares no estimate for the algorithm
#: (each plant declares its own: ``Training.steps_per_s`` of
#: :class:`~nmpc_gym.plants.offers.Training`, measured on one core of the 2-core x86_64
#: machine, torch 1 thread, the hyperparameters of nmpc_gym/training/hyperparams/, with
#: the machine shared, so on the slow side).
DEFAULT_STEPS_PER_S = 500.0
#: The evaluation episodes' length where the plant declares none (``Training.episode_steps``).
DEFAULT_EPISODE_STEPS = 1000
#: The shipped set: ``(algo, variant, envs)`` in priority order (the module docstring).
GROUPS = zoo.SHIPPED_SET
#: Residual actions compute the reference's feedforward input in every step.
RESIDUAL_SLOWDOWN = 1.1
#: A 4-frame stack makes the policy's input 4x as wide (the crane: 724 values).
STACK_SLOWDOWN = 1.2
#: Steps per second of the deterministic evaluation episodes (one env, one forward pass
#: per step), and the evaluations and episodes of a run (nmpc_gym.training.rl's defaults).
EVAL_STEPS_PER_S = 1000.0
N_EVALUATIONS, EVAL_EPISODES = 20, 5


def training_estimates(env_id: str):
    """The training estimates the plant of ``env_id`` declares
    (:class:`~nmpc_gym.plants.offers.Training`), or ``None`` (not a declared env, or
    its plant declares none)."""
    from nmpc_gym.plants.registry import declared_envs, declared_training

    for plant, env in declared_envs():
        if env.id == env_id:
            return declared_training(plant)
    return None


def steps_per_s(algo: str, env_id: str) -> float:
    """The declared env steps per second of ``algo`` on ``env_id`` (one job, one core),
    :data:`DEFAULT_STEPS_PER_S` where none is declared."""
    training = training_estimates(env_id)
    if training is None:
        return DEFAULT_STEPS_PER_S
    return training.steps_per_s.get(algo, DEFAULT_STEPS_PER_S)


@dataclass(frozen=True)
class Job:
    """One run of the sweep."""

    algo: str
    variant: str
    env_id: str
    seed: int
    n_timesteps: int | None = None
    """Budget (``None``: the hyperparameter file's)."""

    @property
    def agent(self) -> str:
        return zoo.agent_name(self.algo, self.variant)

    def folder(self, root: Path | str) -> Path:
        return zoo_layout.run_folder(root, self.algo, self.env_id, self.seed, self.variant)

    def label(self) -> str:
        return f"{self.agent} {self.env_id} seed {self.seed}"


def shipped_plan(n_timesteps: int | None = None) -> list[Job]:
    """The shipped set in priority order (see the module docstring)."""
    plan = []
    for seed in SEEDS:
        for algo, variant, env_ids in GROUPS:
            for env_id in env_ids:
                plan.append(Job(algo, variant, env_id, seed, n_timesteps))
    # seed 0 of every group first, then seed 1, then seed 2 (the loop order already is)
    return plan


def filter_plan(plan: Iterable[Job], algos: Sequence[str] | None = None,
                envs: Sequence[str] | None = None, seeds: Sequence[int] | None = None,
                variants: Sequence[str] | None = None) -> list[Job]:
    """The jobs of ``plan`` matching every filter given (``None``: no filter)."""
    return [j for j in plan
            if (not algos or j.algo in algos) and (not envs or j.env_id in envs)
            and (seeds is None or j.seed in seeds) and (variants is None
                                                        or j.variant in variants)]


def _budget(job: Job, hyperparams_dir: Path) -> int:
    if job.n_timesteps is not None:
        return job.n_timesteps
    import yaml

    with open(hyperparams_dir / f"{job.algo}.yml", encoding="utf-8") as f:
        return int(yaml.safe_load(f)[job.env_id]["n_timesteps"])


def job_status(job: Job, root: Path | str) -> tuple[str, int]:
    """``("complete", steps)``, ``("resume", steps of its last checkpoint)`` or
    ``("new", 0)``."""
    folder = job.folder(root)
    if zoo_layout.is_complete(folder, job.env_id):
        record = json.loads((folder / zoo_layout.CONFIG_JSON).read_text(encoding="utf-8"))
        return "complete", int(record.get("num_timesteps_done", 0))
    partial = zoo_layout.staging_folder(folder)
    steps = [int(p.name.split("_")[-2]) for p in partial.glob("rl_model_*_steps.zip")
             if p.name.split("_")[-2].isdigit()] if partial.is_dir() else []
    return ("resume", max(steps)) if steps else ("new", 0)


def _measured_rate(job: Job, root: Path | str) -> float | None:
    """Env steps per second of the complete runs of the job's agent and env in ``root``."""
    rates = []
    for run in zoo.zoo_runs(job.agent, job.env_id, root):
        wall = float(run.config.get("wall_time_s") or 0)
        if wall > 0 and run.n_timesteps > 0:
            rates.append(run.n_timesteps / wall)
    return sum(rates) / len(rates) if rates else None


def estimate_s(job: Job, root: Path | str, hyperparams_dir: Path = HYPERPARAMS_DIR) -> float:
    """Estimated wall time of what is left of ``job`` (0 when complete)."""
    status, done = job_status(job, root)
    if status == "complete":
        return 0.0
    budget = _budget(job, hyperparams_dir)
    left = max(budget - done, 0)
    rate = _measured_rate(job, root)
    if rate is not None:  # wall time per step of complete runs, evaluations included
        return left / rate
    rate = steps_per_s(job.algo, job.env_id)
    if job.variant == "residual":
        rate /= RESIDUAL_SLOWDOWN
    elif job.variant == "stack":
        rate /= STACK_SLOWDOWN
    training = training_estimates(job.env_id)
    episode = DEFAULT_EPISODE_STEPS if training is None else training.episode_steps
    evals = N_EVALUATIONS * EVAL_EPISODES * episode / EVAL_STEPS_PER_S
    return left / rate + evals * left / max(budget, 1)


def plan_wall_s(estimates: Sequence[float], workers: int) -> float:
    """Wall time of running jobs of these durations in order, ``workers`` at a time."""
    free = [0.0] * max(workers, 1)
    end = 0.0
    for d in estimates:
        start = heapq.heappop(free)
        heapq.heappush(free, start + d)
        end = max(end, start + d)
    return end


def job_argv(job: Job, root: Path | str, hyperparams_dir: Path | None = None,
             eval_episodes: int | None = None) -> list[str]:
    """The ``nmpc-gym train`` arguments of ``job`` (continue it where it stopped)."""
    argv = ["--algo", job.algo, "--env", job.env_id, "--seed", str(job.seed),
            "--variant", job.variant or "plain", "-f", str(root), "--resume",
            "--threads", "1", "--no-progress-bar"]
    if job.n_timesteps is not None:
        argv += ["-n", str(job.n_timesteps)]
    if hyperparams_dir is not None:
        argv += ["--hyperparams", str(Path(hyperparams_dir) / f"{job.algo}.yml")]
    if eval_episodes is not None:
        argv += ["--eval-episodes", str(eval_episodes)]
    return argv


def run_job(argv: list[str]) -> dict[str, Any]:
    """Run one ``nmpc-gym train`` job in this process (a worker of the pool or a Ray
    task); never raises: ``{"status": "done" | "skipped" | "failed", ...}``."""
    single_thread()
    start = time.perf_counter()
    try:
        from nmpc_gym.training import rl
    except BaseException as exc:  # noqa: BLE001 - the rl extra is missing
        return {"status": "failed", "argv": argv, "error": f"{type(exc).__name__}: {exc}",
                "wall_time_s": time.perf_counter() - start}
    try:
        args = rl.parse_args(argv)
        config = rl.train(args, argv)
    except rl.RunExistsError as exc:  # complete already (another sweep finished it)
        return {"status": "skipped", "argv": argv, "error": str(exc),
                "wall_time_s": time.perf_counter() - start}
    except BaseException as exc:  # noqa: BLE001 - one failed job must not stop the sweep
        return {"status": "failed", "argv": argv,
                "error": f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                "wall_time_s": time.perf_counter() - start}
    return {"status": "done", "argv": argv, "folder": config["folder"],
            "num_timesteps_done": config["num_timesteps_done"],
            "wall_time_s": time.perf_counter() - start}


# ---------------------------------------------------------------------------- backends
def _lost(argvs: list[list[str]]) -> Any:
    """The result of a job whose process died (a killed worker, a lost Ray node)."""
    def result(exc: BaseException, i: int) -> dict[str, Any]:
        return {"status": "failed", "argv": argvs[i], "error": f"{type(exc).__name__}: {exc}"}

    return result


def _run_local(argvs: list[list[str]], workers: int) -> Iterable[tuple[int, dict]]:
    """A pool of ``workers`` processes, a fresh one per job, ending with the sweep's
    process (so a stopped sweep leaves no training running; the interrupted run
    resumes next time)."""
    backend = LocalBackend(max(workers, 1), fresh_process=True)
    yield from backend.run_indexed(run_job, argvs, on_error=_lost(argvs))


def _run_ray(argvs: list[list[str]], workers: int) -> Iterable[tuple[int, dict]]:
    address = os.environ.get("RAY_ADDRESS")
    if address:  # a cluster: ship the code (not the agents or the environment)
        runtime_env = {"working_dir": str(REPO),
                       "excludes": [".git", ".venv", "agents_zoo", "runs", "reports",
                                    "**/__pycache__"]}
    else:
        pythonpath = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep)
        runtime_env = {"env_vars": {"PYTHONPATH": pythonpath}}
    try:
        backend = RayBackend(address=address or None, num_cpus=workers, fresh_process=True,
                             runtime_env=runtime_env, shutdown=True)
    except RuntimeError as exc:
        raise SystemExit(f"error: {exc}") from None
    yield from backend.run_indexed(run_job, argvs, on_error=_lost(argvs))


def run_jobs(jobs: Sequence[Job], root: Path | str, backend: str = "local", workers: int = 2,
             hyperparams_dir: Path | None = None, eval_episodes: int | None = None,
             log=print) -> list[dict[str, Any]]:
    """Run ``jobs`` (in order, ``workers`` at a time) on ``backend``; the results in the
    order of ``jobs``."""
    # absolute paths: a Ray worker need not start in this working directory
    root = Path(root).resolve()
    hyperparams_dir = None if hyperparams_dir is None else Path(hyperparams_dir).resolve()
    argvs = [job_argv(j, root, hyperparams_dir, eval_episodes) for j in jobs]
    runner = {"local": _run_local, "ray": _run_ray}[backend]
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    for i, result in runner(argvs, workers):
        results[i] = result
        extra = (f" ({result['wall_time_s'] / 60:.1f} min)" if "wall_time_s" in result else "")
        log(f"[{sum(r is not None for r in results)}/{len(jobs)}] {result['status']}: "
            f"{jobs[i].label()}{extra}" + (f"\n{result['error']}" if result["status"] ==
                                           "failed" else ""), flush=True)
    return [r for r in results if r is not None]


# ---------------------------------------------------------------------------- command line
def _env_id(name: str) -> str:
    from nmpc_gym.envs.registry import resolve_env_id

    try:
        env_id = resolve_env_id(name)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if env_id not in ENV_IDS:
        raise argparse.ArgumentTypeError(f"{env_id} is not in the shipped set {list(ENV_IDS)}")
    return env_id


def _variant(text: str) -> str:
    value = "" if text == "plain" else text
    if value not in zoo_layout.VARIANTS:
        raise argparse.ArgumentTypeError(f"unknown variant {text!r}; known: plain, "
                                         f"{', '.join(v for v in zoo_layout.VARIANTS if v)}")
    return value


_positive = int_range(1)
_seed = int_range(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nmpc-gym train-sweep",
                                description=__doc__.splitlines()[0])
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=_positive, default=2,
                   help="jobs at a time (local pool; CPUs of the local Ray instance)")
    p.add_argument("-f", "--folder", type=Path, default=zoo_layout.AGENTS_ZOO,
                   help="the store to write to (default: the shipped agents_zoo/)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan with estimated wall times and exit")
    p.add_argument("--algo", action="append", choices=zoo.SHIPPED_ALGOS, default=None,
                   help="only this algorithm (repeatable)")
    p.add_argument("--env", action="append", type=_env_id, default=None,
                   help="only this env (id or short name; repeatable)")
    p.add_argument("--seeds", nargs="+", type=_seed, default=None,
                   help=f"only these training seeds (of {list(SEEDS)})")
    p.add_argument("--variant", action="append", type=_variant, default=None,
                   help="only this variant: plain, residual or stack (repeatable)")
    p.add_argument("-n", "--n-timesteps", type=_positive, default=None,
                   help="budget of every run (default: the hyperparameter files'; for tests)")
    p.add_argument("--hyperparams-dir", type=Path, default=None,
                   help="folder with <algo>.yml files (default nmpc_gym/training/hyperparams)")
    p.add_argument("--eval-episodes", type=_positive, default=None)
    return p


def _fmt_s(s: float) -> str:
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.1f} min"


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    p = build_parser()
    args = p.parse_args(argv)
    hp_dir = args.hyperparams_dir or HYPERPARAMS_DIR
    for algo in args.algo or zoo.SHIPPED_ALGOS:
        if not (hp_dir / f"{algo}.yml").is_file():
            p.error(f"--hyperparams-dir: no {algo}.yml in {hp_dir}")
    plan = filter_plan(shipped_plan(args.n_timesteps), args.algo, args.env, args.seeds,
                       args.variant)
    if args.seeds is not None and not set(args.seeds) <= set(SEEDS):
        p.error(f"--seeds: the shipped set has seeds {list(SEEDS)}")
    if not plan:
        p.error("the filters leave no run of the shipped set")
    root = args.folder
    if Path(root).exists() and not Path(root).is_dir():
        p.error(f"--folder {root} is not a folder")
    rows, todo, estimates = [], [], []
    for i, job in enumerate(plan, 1):
        status, steps = job_status(job, root)
        est = estimate_s(job, root, hp_dir)
        what = {"complete": "complete, skipped", "resume": f"resumes at {steps} steps",
                "new": "new"}[status]
        rows.append(f"{i:3d}  {job.agent:<13} {job.env_id:<24} seed {job.seed}  "
                    f"{_budget(job, hp_dir):>8} steps  {what:<24} ~{_fmt_s(est)}")
        if status != "complete":
            todo.append(job)
            estimates.append(est)
    total = plan_wall_s(estimates, args.workers)
    print(f"sweep of {len(plan)} runs into {root} ({len(todo)} to train, "
          f"{len(plan) - len(todo)} complete), backend {args.backend}, "
          f"{args.workers} at a time:")
    print("\n".join(rows))
    print(f"estimated wall time: {_fmt_s(total)} ({_fmt_s(sum(estimates))} of single-core "
          "jobs)", flush=True)
    if args.dry_run or not todo:
        return []
    results = run_jobs(todo, root, args.backend, args.workers,
                       args.hyperparams_dir, args.eval_episodes)
    failed = [r for r in results if r["status"] == "failed"]
    print(f"sweep done: {sum(r['status'] == 'done' for r in results)} trained, "
          f"{sum(r['status'] == 'skipped' for r in results)} skipped, {len(failed)} failed",
          flush=True)
    if failed:
        raise SystemExit(1)
    return results


if __name__ == "__main__":
    main(sys.argv[1:])

"""Evaluate any policy with ``predict()`` on the same seeded episodes of the nmpc_gym envs.

    nmpc-gym evaluate --policy nmpc --policy ppo --policy ppo:path/to/model.zip \\
        [--env nmpc_gym/Arm-v0 ...] [--import MODULE ...] \\
        [--scenario default --scenario mismatch ...] \\
        [--episodes 10] [--seed 0] [--workers 2] [--backend local|ray] [--batch-envs 16] \\
        [--out reports/results.jsonl] [--max-episode-steps N] [--zoo DIR]

Envs (``--env``, repeatable; default: the shipped three): any registered Gymnasium id
whose env is an nmpc_gym tracking env, or a short name of a shipped env (``arm``,
``crane``, ``mobile_robot``, ``Arm-v0``, ...). ``--import MODULE`` (repeatable) imports a
module first, in this process and in every worker, so a user plant that registers its
env id on import can be evaluated (``--import mypkg.plant --env mypkg/Plant-v0``; the
example plant of the repository's ``examples/`` folder shows one). Everything
plant-specific (error unit, constraint, baseline) comes from the env's plant description
(``env.unwrapped.plant_spec``).

Policy specs (``--policy``, repeatable):

- ``nmpc``: NMPC + EKF with its default settings (Gauss-Newton solver);
- ``nmpc-cg``: NMPC + EKF with the paper's conjugate-gradient solver (``method="cg"``);
- ``nmpc-nf``: NMPC + EKF whose friction model (prediction and EKF) is the neuro-fuzzy
  model the plant declares (the ``neuro_fuzzy`` of its tuning: the shipped one
  identified on the arm);
- ``nmpc-adaptive``: NMPC + an adaptive EKF that also estimates the plant's uncertain
  parameters (crane load mass, arm ``m2``; the adaptive EKF of the plant's declared
  tuning), feeds them into the prediction model, and adapts its measurement-noise covariance to the
  residuals; ``nmpc-pe`` (parameter estimation only) and ``nmpc-ar`` (adaptive noise
  only) are its ablations;
- ``baseline``: the classical controller of the env's plant
  (:func:`nmpc_gym.agents.baselines.baseline_for`) -- arm ``ComputedTorquePD``, crane
  ``FlatnessFeedforward`` (flatness torques, friction feedforward, PD), robot
  ``ReferenceFeedforward`` (Kanayama); a plant without one has no ``baseline`` (asking
  for it is an error naming the plant);
- ``ppo``, ``sac``, ``td3``, ``ppo-residual``, ``sac-residual``, ``td3-residual`` and
  ``ppo-stack``, ``sac-stack``, ``td3-stack``: the shipped agent, every training seed of
  it in the zoo (``--zoo``, default ``agents_zoo/``, read through
  ``nmpc_gym.agents.store.zoo_runs``;
  the residual-action variants under ``agents_zoo/residual/``, the frame-stacked ones,
  which see the last 4 observations, under ``agents_zoo/stack/``); each training seed
  runs every episode, and its env is made with the agent's own interface kwargs
  (observation, action, control_steps, ...; :data:`nmpc_gym.evaluation.policies.AGENT_ENV_KWARGS`)
  on the scenario's plant;
- ``ALGO:PATH``: a model trained with stable-baselines3 or sb3-contrib by any algorithm
  under rl_zoo3's name (``a2c``, ``ddpg``, ``ppo``, ``sac``, ``td3``, ``tqc``, ``trpo``,
  ``ars``, ``crossq``, ``ppo_lstm``; SBX's where installed): the zip or its folder (the
  ``vecnormalize.pkl`` and ``config.json`` next to it are used, the latter's ``seed`` and
  ``env_kwargs`` too; a recurrent policy's state is carried and reset at each episode's
  start);
- ``module:factory``: ``factory(env)`` of an importable module returns any object with
  ``predict()`` (imported in every worker, as ``--import`` modules are);
- a kind registered with :func:`nmpc_gym.agents.registry.register_policy_kind` by a module
  given to ``--import``;
- ``random``: uniform random actions (seeded by the episode seed); ``zero``: action 0.

The specs are parsed and their policies made by the one policy registry,
:mod:`nmpc_gym.agents.registry`. A learned agent's env is made with the interface kwargs
it was trained with; an env without them is refused with an error naming them, never run.

Every policy of an env and scenario sees the same episodes: episode ``i`` starts with
``env.reset(seed=seed + i)`` (initial state, reference, disturbance and noise draws);
the controllers keep their nominal models whatever the scenario's plant
(:mod:`nmpc_gym.evaluation.scenarios`).

Results are appended to ``--out`` as JSON lines, one per episode, as soon as each
finishes (metrics: :mod:`nmpc_gym.evaluation.metrics`). A rerun with the same file skips the
episodes already in it, so an interrupted run resumes and loses nothing; a line that is
not valid JSON (e.g. cut by an interruption) is reported on stderr once: it is removed
from the file (the original is kept as ``<out>.corrupt-<time>``) and its episode is run
again. An episode is identified by (env, scenario, agent, seed, max_episode_steps,
train_seed, model): a learned policy's training seed and the fingerprint of its model
file (:func:`nmpc_gym.evaluation.policies.model_fingerprint`), so the episodes of a retrained agent
are run again. ``--max-episode-steps`` counts samples of ``dt`` (an agent with
``control_steps`` n gets the cut rounded up to whole steps of n samples). A run
holds an exclusive lock on the file (``<out>.lock``) while it writes: a second run on the
same file stops at once with an error naming the file and the first run's pid.

A record is used again only if it is a valid record of this version, every field of it
checked (:func:`nmpc_gym.evaluation.records.validate_record`); any other line is set aside
in the same way and its episode run again. ``--out`` is checked before any episode runs (a
directory, a device such as ``/dev/null``, a folder that cannot be made or written: an
error naming it); a record that cannot be written (no space left on the device) stops the
run with an error naming the file and the cause, leaving no partial line: the same command
resumes once the cause is fixed.

A failing episode (its policy or env raises) or one that runs longer than
``--episode-timeout SECONDS`` does not stop the run: it is reported at once on stderr,
named by env, scenario, policy and seed (and training seed), and not recorded; the other
episodes run and are recorded, and the run then ends with an error (exit status 1) that
names every failed episode, so a rerun runs only those. The timeout is a ``SIGALRM`` timer
in the process that runs the episode (:func:`nmpc_gym.jobs.call_with_timeout`: Python code
anywhere, a policy's ``except Exception`` cannot swallow it), with ``--workers 0`` or 1 in
this process's main thread; a pool worker whose episode does not stop (hung in compiled
code) is killed 30 s past the timeout and its pool restarted
(:class:`nmpc_gym.jobs.LocalBackend`).

Every option is checked by the parser before any episode runs (``--episodes`` >= 1,
``--workers`` >= 0, ``--seed`` >= 0, ``--max-episode-steps`` >= 1, ``--episode-timeout``
> 0); ``--help`` shows
each option's default. A killed run (even ``SIGKILL``) leaves no worker process behind
(:func:`nmpc_gym.jobs.die_with_parent`).

Optional dependencies: the RL agents need ``pip install 'nmpc_gym[rl]'`` (torch,
stable-baselines3, rl_zoo3's layout read by ``nmpc_gym.agents.store``), the aggregates
printed at the end rliable and the progress bar tqdm (``nmpc_gym[report]``); all are
imported only when used.

Backends (``--backend``): ``local`` (default), a process pool of ``--workers`` processes
(``--workers 0``: in this process); ``ray`` runs the same episode function as Ray tasks
(the ``[ray]`` extra, part of ``[all]``; a test compares it with the pool). Episodes are independent
and seeded, so every backend gives the same metrics (solve and wall times aside).

Batches (``--batch-envs N``, default 16): the episodes of an NMPC policy that differ only
in their seeds (same env, scenario, policy and cut) run together, up to ``N`` per backend
task, in one native vector env with one batched ``predict`` per step
(:func:`nmpc_gym.evaluation.episodes.execute_tasks` through the batched executor
:func:`nmpc_gym.jobs.run_batched`; a pool of ``--workers`` gets at least that many
groups); a test checks that their records are the single-episode ones (solve and wall
times aside). Learned agents and baselines run one episode per task (a network on a
batch may round differently from one row at a time). Resuming skips finished episodes
as before; a failed group fails each of its episodes (a rerun tries them again).

Modules: the policy specs and their factories are in :mod:`nmpc_gym.agents.registry` (the
evaluation's use of it in :mod:`nmpc_gym.evaluation.policies`), one
episode (task, env, run, record) in :mod:`nmpc_gym.evaluation.episodes`, the results file in
:mod:`nmpc_gym.evaluation.records` and the backends in :mod:`nmpc_gym.jobs`; this module makes
the tasks, runs them and is the command line. Their public names are importable from
here too (``from nmpc_gym.evaluation.run import build_policy``; ``X as X``: re-exported only).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

import nmpc_gym
from nmpc_gym.agents.policy_specs import NMPC_KINDS
from nmpc_gym.agents.registry import load_policy_factory
from nmpc_gym.cli import HelpFormatter, float_range, int_range
from nmpc_gym.envs.registry import add_env_arguments, import_modules, plant_of, resolve_env_id
from nmpc_gym.evaluation.episodes import (
    EpisodeTask,
    batch_key,
    execute_task,
    execute_tasks,
    make_env,
    run_episode,
    task_agent_run,
)
from nmpc_gym.evaluation.policies import (
    AGENTS_ZOO,
    AgentRun,
    PolicySpec,
    RandomPolicy,
    ZeroPolicy,
    agent_runs,
    build_policy,
    controller_fingerprint,
    missing_agent_hint,
    parse_policy_spec,
    policy_kinds_help,
    policy_unavailable,
)
from nmpc_gym.evaluation.policies import RL_ALGOS as RL_ALGOS
from nmpc_gym.evaluation.records import (
    RECORD_INT_MAX,
    ResultsFile,
    ResultsLockedError,
    ResultsWriteError,
    _print_stderr,
    record_key,
)
from nmpc_gym.evaluation.records import TIMING_FIELDS as TIMING_FIELDS
from nmpc_gym.evaluation.records import jsonable as jsonable
from nmpc_gym.evaluation.scenarios import get_scenario, scenario_names
from nmpc_gym.jobs import (
    Backend,
    LocalBackend,
    RayBackend,
    SerialBackend,
    group_tasks,
    make_backend,
    run_batched,
)
from nmpc_gym.validation import check_int

__all__ = [
    "AGENTS_ZOO",
    "AgentRun",
    "Backend",
    "EpisodeFailedError",
    "DEFAULT_BATCH_ENVS",
    "EpisodeTask",
    "LocalBackend",
    "PolicySpec",
    "RayBackend",
    "RandomPolicy",
    "ResultsFile",
    "ResultsLockedError",
    "ResultsWriteError",
    "SerialBackend",
    "ZeroPolicy",
    "agent_runs",
    "build_policy",
    "make_backend",
    "make_env",
    "make_tasks",
    "parse_policy_spec",
    "policy_unavailable",
    "episode_name",
    "execute_tasks",
    "run_episode",
    "run_tasks",
]


def make_tasks(env_ids: Iterable[str], scenarios: Iterable[str], policies: Iterable[str],
               episodes: int, seed: int = 0,
               max_episode_steps: int | dict[str, int | None] | None = None,
               imports: Iterable[str] = (), zoo: str | Path | None = None,
               missing: Callable[[str], None] | None = None) -> list[EpisodeTask]:
    """All episode tasks; episode ``i`` of every policy (and every training seed of a
    learned one) uses ``seed + i``. The env ids (registered tracking envs, after
    importing ``imports``, or short names of the shipped ones: the tasks get the ids),
    policy specs and scenario names are validated, and so is that each policy can control
    each env's plant (``ValueError`` otherwise); ``max_episode_steps`` (in samples) may be
    given per env id. An env, scenario or policy given twice (``crane`` and its id) is
    run once.

    A shipped agent (``ppo``, ``sac-residual``, ...) gets one task per training seed in
    the zoo (``zoo``, default ``agents_zoo/``) and episode, each with its run's training
    seed, model fingerprint and env kwargs (:func:`nmpc_gym.evaluation.policies.agent_runs`); an
    agent with no run for an env is an error (``FileNotFoundError``), or, when
    ``missing`` is given, is left out of that env and reported through it."""
    imports = tuple(imports)
    import_modules(imports)
    episodes = check_int("episodes", episodes, minimum=0)
    check_int("seed", seed, minimum=0, maximum=RECORD_INT_MAX - episodes + 1,
              why=f" (the seeds seed + i of {episodes} episodes are recorded as 64-bit "
                  f"integers, < 2**63)")
    scenarios = list(dict.fromkeys(scenarios))  # a name given twice runs once
    specs = list({s.spec: s for s in map(parse_policy_spec, policies)}.values())
    for spec in specs:
        if spec.is_factory:  # a factory that does not import fails here, not in a worker
            load_policy_factory(str(spec.path))
    for s in scenarios:
        get_scenario(s)
    zoo_root = None if zoo is None else str(zoo)
    tasks = []
    for env_id in dict.fromkeys(map(resolve_env_id, env_ids)):  # "crane" = its id: once
        plant = plant_of(env_id)
        for spec in specs:
            why = policy_unavailable(spec, plant, zoo_root)
            if why is not None:
                raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
        steps = (max_episode_steps.get(env_id) if isinstance(max_episode_steps, dict)
                 else max_episode_steps)
        runs: dict[str, list[AgentRun | None]] = {}
        for spec in specs:
            if not spec.is_rl:
                runs[spec.spec] = [None]
                continue
            found = agent_runs(spec, env_id, zoo_root)
            if not found:
                why = missing_agent_hint(spec, env_id, zoo_root)
                if missing is None:
                    raise FileNotFoundError(f"policy {spec.spec!r}: {why}")
                missing(f"{why}; left out")
            runs[spec.spec] = list(found)
        for scenario in scenarios:
            for spec in specs:
                why = _scenario_unavailable(spec, env_id, scenario, zoo_root)
                if why is not None:
                    if missing is None:
                        raise FileNotFoundError(f"policy {spec.spec!r} on {env_id}, "
                                                f"{scenario}: {why}")
                    missing(f"{env_id}, {scenario}: {spec.spec} left out ({why})")
                    continue
                for run in runs[spec.spec]:
                    extra = dict(model=controller_fingerprint(spec, plant, zoo_root),
                                 zoo=zoo_root) if run is None \
                        else dict(train_seed=run.train_seed, model=run.fingerprint,
                                  env_kwargs=run.env_kwargs, zoo=zoo_root)
                    for i in range(episodes):
                        tasks.append(EpisodeTask(env_id, scenario, spec.spec, seed + i, steps,
                                                 imports, **extra))
    return tasks


def _scenario_unavailable(spec: Any, env_id: str, scenario: str, zoo: str | None = None
                          ) -> str | None:
    """Why ``spec`` cannot run ``scenario`` on ``env_id`` although it can control the
    plant (its kind's :func:`~nmpc_gym.agents.policy_specs.variant_unavailable` for the
    scenario's plant variant)."""
    from nmpc_gym.agents.policy_specs import variant_unavailable
    from nmpc_gym.evaluation.scenarios import plant_variant

    return variant_unavailable(spec, env_id, plant_variant(scenario, env_id), zoo)


def _episode_steps(task: EpisodeTask) -> int:
    """The most samples the task's episode can take (its cut, else the env's limit)."""
    if task.max_episode_steps is not None:
        return int(task.max_episode_steps)
    spec = gym.registry.get(task.env_id)
    if spec is None or spec.max_episode_steps is None:
        return 0
    return int(spec.max_episode_steps)


def check_policies(tasks: Sequence[EpisodeTask]) -> None:
    """Build each (env, policy, trained model) once here, in its env (the agent's env
    kwargs), so that a missing model, a model for the wrong env or a damaged one fails
    before any episode runs."""
    seen: set[tuple[Any, ...]] = set()
    for t in tasks:
        key = (t.env_id, t.policy, t.train_seed, t.model)
        if key in seen:
            continue
        seen.add(key)
        spec = parse_policy_spec(t.policy)
        if spec.is_rl:
            env = make_env(t.env_id, "default", None, dict(t.env_kwargs))
            try:
                build_policy(spec, env, t.env_id, task_agent_run(t))
            finally:
                env.close()


def _tqdm() -> Any:
    """tqdm's progress bar class, or ``None`` when tqdm is not installed (optional:
    ``pip install 'nmpc_gym[report]'``)."""
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm


class EpisodeFailedError(RuntimeError):
    """Episodes of a run failed or timed out; the others ran and their records are in the
    results file. :attr:`failures`: ``(task, error text)`` per failed episode."""

    def __init__(self, message: str, failures: list[tuple[EpisodeTask, str]]) -> None:
        super().__init__(message)
        self.failures = failures


def episode_name(task: EpisodeTask) -> str:
    """The episode as a reader names it: env, scenario, policy, seed (and training seed)."""
    trained = "" if task.train_seed is None else f", training seed {task.train_seed}"
    return (f"{task.env_id} scenario {task.scenario} policy {task.policy} seed "
            f"{task.seed}{trained}")


#: Most episodes of one (env, scenario, NMPC policy, cut) run together in one vector env.
DEFAULT_BATCH_ENVS = 16


def run_tasks(tasks: Sequence[EpisodeTask], results: ResultsFile | str | Path,
              backend: Backend | None = None, progress: bool = True,
              report: Callable[[str], None] | None = None,
              episode_timeout: float | None = None,
              batch_envs: int = DEFAULT_BATCH_ENVS) -> list[dict[str, Any]]:
    """Run the tasks not yet in ``results`` and append each record as it finishes;
    returns the records of ``tasks`` (old and new).

    The episodes of an NMPC policy that differ only in their seeds run together, up to
    ``batch_envs`` at a time, in one native vector env with one batched ``predict`` per
    step (:func:`nmpc_gym.evaluation.episodes.execute_tasks`; split into at least as many
    groups as the local backend has workers); their records are those of single
    episodes, the wall and solve times aside. ``batch_envs=1``: every episode on its own.
    Other policies (learned agents, baselines) run one episode per task.

    The results file is checked to be writable first (:meth:`ResultsFile.check_writable`),
    its lock is held throughout (:meth:`ResultsFile.locked`), and its invalid lines are
    removed first (``load(repair=True)``, reported once through ``report``, default
    stderr).

    A failing episode (its policy or env raises, or it runs longer than
    ``episode_timeout`` seconds: :class:`nmpc_gym.jobs.TaskTimeoutError`) does not stop
    the run: it is reported at once through ``report`` with its name (env, scenario,
    policy, seed) and the error, its record is not written (so a rerun tries it again),
    and the others run. When the run ends, :class:`EpisodeFailedError` names every failed
    episode. The timeout is enforced in the process that runs the episode (a ``SIGALRM``
    timer: with the serial backend only from the main thread); a worker of the local
    backend hung where the timer cannot reach (compiled code) is killed
    (:class:`nmpc_gym.jobs.LocalBackend`).

    Raises
    ------
    ResultsLockedError
        If another run writes the same results file (nothing is run).
    ResultsWriteError
        If the results file cannot be written: before anything runs (a directory, a
        device, no permission), or when a record cannot be written (no space left): the
        run stops there; the records written before are kept.
    EpisodeFailedError
        If episodes failed or timed out (after every other episode ran).
    """
    batch_envs = check_int("batch_envs", batch_envs, minimum=1)
    results = results if isinstance(results, ResultsFile) else ResultsFile(results)
    results.check_writable()
    with results.locked():
        return _run_locked(tasks, results, backend, progress, report, episode_timeout,
                           batch_envs)


class _Failed:
    """A failed episode's outcome (instead of a record)."""

    def __init__(self, exc: BaseException) -> None:
        self.text = f"{type(exc).__name__}: {exc}"


def _batch_group(task: EpisodeTask) -> tuple | None:
    """The group of a task whose episodes can run batched (an NMPC policy's), or None."""
    if parse_policy_spec(task.policy).kind not in NMPC_KINDS:
        return None
    key = batch_key(task)
    try:
        hash(key)
    except TypeError:  # env kwargs of unhashable values: on its own
        return None
    return key


def _outcomes(backend: Backend, todo: list[EpisodeTask], timeout: float | None,
              batch_envs: int = 1) -> Iterator[tuple[int, dict[str, Any] | _Failed]]:
    """``(index in todo, record or failure)`` per task; a backend with only ``run`` (no
    ``run_indexed``) runs without failure handling, a timeout or batches."""
    if batch_envs > 1 and hasattr(backend, "run_indexed"):
        workers = getattr(backend, "workers", 1)
        groups = group_tasks([_batch_group(t) for t in todo], batch_envs,
                             workers if isinstance(workers, int) and workers > 0 else 1)
        if any(len(g) > 1 for g in groups):
            return run_batched(backend, execute_tasks, todo, groups,
                               on_error=lambda e, i: _Failed(e), timeout=timeout)
    if hasattr(backend, "run_indexed"):
        return backend.run_indexed(execute_task, todo, on_error=lambda e, i: _Failed(e),
                                   timeout=timeout)
    if timeout is not None:
        raise ValueError(f"an episode timeout needs a backend with run_indexed; "
                         f"{type(backend).__name__} has only run")
    where = {t.key: i for i, t in enumerate(todo)}
    return ((where.get(record_key(r), 0), r) for r in backend.run(execute_task, todo))


def _run_locked(tasks: Sequence[EpisodeTask], results: ResultsFile, backend: Backend | None,
                progress: bool, report: Callable[[str], None] | None,
                episode_timeout: float | None = None,
                batch_envs: int = 1) -> list[dict[str, Any]]:
    existing = {record_key(r): r for r in results.load(report, repair=True)}
    todo = [t for t in tasks if t.key not in existing]
    if len(todo) < len(tasks):
        _print_stderr(  # a note, not a report of damage
            f"{len(tasks) - len(todo)} of {len(tasks)} episodes reused from {results.path} "
            f"(finished by an earlier run); running {len(todo)}")
    if todo:
        check_policies(todo)
    # the slowest episodes first (NMPC, long episodes), so the pool ends together
    todo.sort(key=lambda t: (not t.policy.startswith("nmpc"), -_episode_steps(t)))
    if backend is None:
        backend = SerialBackend()
    tqdm = _tqdm() if progress else None
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="episode",
               file=sys.stderr, dynamic_ncols=True) if tqdm is not None else None
    say = _print_stderr if report is None else report
    failures: list[tuple[EpisodeTask, str]] = []
    try:
        for i, record in _outcomes(backend, todo, episode_timeout, batch_envs):
            if isinstance(record, _Failed):
                failures.append((todo[i], record.text))
                say(f"episode failed: {episode_name(todo[i])}: {record.text[:300]} (not "
                    "recorded: a rerun tries it again; the run goes on)")
            else:
                results.append(record)
                existing[record_key(record)] = record
            if bar is not None:
                bar.set_postfix_str(f"{todo[i].env_id.split('/')[-1]} {todo[i].scenario} "
                                    f"{todo[i].policy}", refresh=False)
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if failures:
        done = len(todo) - len(failures)
        raise EpisodeFailedError(
            f"{len(failures)} of {len(todo)} episodes failed (the {done} others finished and "
            f"are in {results.path}; a rerun runs only the failed ones): "
            + "; ".join(f"{episode_name(t)}: {text[:200]}" for t, text in failures[:10])
            + (f"; and {len(failures) - 10} more" if len(failures) > 10 else ""), failures)
    return [existing[t.key] for t in tasks if t.key in existing]


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options ``--seed``, ``--workers`` and ``--backend`` that ``nmpc_gym.evaluation.run`` and
    ``nmpc_gym.evaluation.leaderboard`` share."""
    p.add_argument("--seed", type=int_range(0), default=0, help="episode i uses seed + i")
    p.add_argument("--workers", type=int_range(0), default=default_workers(),
                   help="worker processes of the local backend (0 or 1: in this process); "
                        "CPUs of the ray backend (0: all)")
    p.add_argument("--backend", default="local", choices=("local", "ray"),
                   help="where the episodes run")
    p.add_argument("--zoo", type=Path, default=None,
                   help="folder of the shipped agents (rl-baselines3-zoo layout), the "
                        "tuned and learned-friction files too (default: agents_zoo/ of "
                        "the repository)")
    p.add_argument("--episode-timeout", type=float_range(0.0, low_open=True), default=None,
                   metavar="SECONDS",
                   help="stop an episode that runs longer than this (no limit by default); "
                        "it is reported as failed and not recorded, the others run, and "
                        "the run ends with an error naming it")


def default_workers() -> int:
    """The default ``--workers``: 2, or 1 on a one-core machine."""
    cores = os.cpu_count()
    return 1 if cores is None else min(2, cores)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nmpc-gym evaluate``."""
    p = argparse.ArgumentParser(prog="nmpc-gym evaluate",
                                description="Evaluate policies on seeded nmpc_gym episodes.",
                                formatter_class=HelpFormatter)
    p.add_argument("--policy", action="append", required=True,
                   help=f"policy spec (repeatable): {policy_kinds_help()}")
    add_env_arguments(p)
    p.add_argument("--scenario", action="append", default=None,
                   help=f"scenario (repeatable; default: default): {', '.join(scenario_names())}")
    p.add_argument("--episodes", type=int_range(1), default=10,
                   help="episodes per env, scenario and policy")
    add_run_arguments(p)
    p.add_argument("--batch-envs", type=int_range(1), default=DEFAULT_BATCH_ENVS,
                   metavar="N",
                   help="run up to N episodes of an NMPC policy that differ only in their "
                        "seeds together in one vector env with batched predicts (the same "
                        "records; 1: one episode at a time)")
    p.add_argument("--out", type=Path, default=Path("reports/results.jsonl"),
                   help="results file (JSON lines; an interrupted run resumes from it)")
    p.add_argument("--max-episode-steps", type=int_range(1), default=None,
                   help="cut every episode to this many samples of dt (default: the env's "
                        "limit)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar")
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The parsed command line; every value is checked here (exit status 2 and the
    allowed range on a bad one), before any episode runs."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        import_modules(args.imports)
        args.env = [resolve_env_id(e) for e in (args.env if args.env else nmpc_gym.ENV_IDS)]
        if args.scenario is None:
            args.scenario = ["default"]
        for s in args.scenario:
            get_scenario(s)
        for spec in args.policy:
            parse_policy_spec(spec)
    except ValueError as exc:
        p.error(str(exc))
    return args


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Run the evaluation and print per (env, scenario, agent) aggregates."""
    from nmpc_gym.evaluation.metrics import aggregate

    args = parse_args(argv)
    try:
        tasks = make_tasks(args.env, args.scenario, args.policy, args.episodes, args.seed,
                           args.max_episode_steps, imports=args.imports, zoo=args.zoo)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    try:
        records = run_tasks(tasks, args.out, make_backend(args.backend, args.workers),
                            progress=args.progress, episode_timeout=args.episode_timeout,
                            batch_envs=args.batch_envs)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    print(f"results: {len(records)} episodes in {Path(args.out).resolve()}", file=sys.stderr)
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env_id"], r["scenario"], r["agent"]), []).append(r)
    for (env_id, scenario, agent), recs in groups.items():
        a = aggregate(recs)
        lo, hi = a["tracking_rmse_iqm_ci"]
        print(f"{env_id} {scenario} {agent}: tracking RMSE IQM {a['tracking_rmse_iqm']:.4g} "
              f"[{lo:.4g}, {hi:.4g}] {recs[0]['error_unit']}, return mean "
              f"{a['return_mean']:.1f}, completed {a['completed']}/{a['episodes']}"
              + (f", training seeds {a['training_seeds']}" if a["training_seeds"] else ""))
    return records


if __name__ == "__main__":
    main()

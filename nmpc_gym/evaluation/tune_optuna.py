"""Black-box tuning of the NMPC's weights and the adaptive EKF's covariances with Optuna, on
a budget of env steps (the tuned NMPC, ``nmpc-tuned``).

    nmpc-gym tune --stage optuna [--env ID ...] [--budget-steps 1000000] [--episodes 4]
        [--seed 1000] [--storage URL] [--study-name NAME] [--zoo DIR] ...

For each env, an Optuna study (TPE sampler, seeded) searches log-uniform factors in
``[--low, --high]`` of the plant's declared settings of NMPC + adaptive EKF
(``nmpc-adaptive``): the NMPC's state, terminal and input weights and the EKF's process
noise of states, disturbance and parameters, its measurement noise ``r`` and its initial
stds (:data:`nmpc_gym.agents.tuned.NMPC_FACTORS`, :data:`~nmpc_gym.agents.tuned.EKF_FACTORS`).
The first trial of a new study is the declared settings (every factor 1).

Objective: the interquartile mean of the tracking RMSE of ``--episodes`` episodes of the
**default scenario** on the **training seeds** ``seed, seed + 1, ...`` (from 1000:
disjoint from the board's and the robustness sweeps' seeds 0-15; every trial the same
seeds), run together in one native vector env with one batched NMPC per step. A trial
with ``k`` of its ``n`` episodes ended early (a termination) scores ``IQM (1 + 10 k / n)``
and the best trial is picked among those with the fewest early ends (as the board ranks).

Budget: every trial stores the env steps its episodes ran (each episode's steps up to its
end, as an RL agent's env steps are counted; a failed trial's too) in its user attrs
(``env_steps``). A trial starts only while its planned steps (``--episodes`` x the
episode length) fit into ``--budget-steps`` less the steps counted over the whole study,
every process's (finished trials by their ``env_steps``; running ones of a lower number,
and finished ones without a count, e.g. killed, by their planned steps); so the study
stops at the budget and never runs past it. The shipped RL agents trained on 1,000,000
env steps each; ``--budget-steps`` is at most that and by default equal to it (a
smaller budget only handicaps the NMPC side).

Distributed and resumable: ``--storage`` names the study's storage, an Optuna RDB URL
(``sqlite:///study.db``, ``postgresql://...``: heartbeats fail a killed process's
trial) or a JournalStorage file (``journal:PATH`` or a path ending in ``.journal``;
default ``runs/tune_optuna/<study-name>.journal``); ``--study-name`` (default
``nmpc-tuned``) the study, one per env (``<study-name>:<EnvName>``). Several processes,
on one machine or many, given the same storage and name, share one study and its budget
(give each its own ``--worker-index`` so their samplers differ); a rerun of the same
command goes on where the study stopped. A study keeps its search settings (envs,
episodes, seeds, range, cut): a process with other ones is refused. With a journal file,
a trial left running by a killed process keeps its planned steps reserved until
``--fail-stale`` marks the study's running trials failed (use it only when no other
process works on the study).

Output: at the end of each env's study the best trial's factors, the settings they give,
the budget and steps used, seeds, versions, command, wall time and the whole trial table
go to ``<zoo>/nmpc-tuned/<EnvName>/tuned.json`` (:func:`nmpc_gym.agents.tuned.tuned_path`),
which :func:`nmpc_gym.agents.tuned.make_tuned_policy` reads.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["BOARD_SEEDS", "MAX_BUDGET_STEPS", "TRAINING_SEED_MIN", "TrialRunner",
           "best_trial", "check_training_seeds", "counted_steps", "main", "make_storage",
           "plant_name", "run_study", "study_name_for", "write_record"]

#: The shipped RL agents' training budget [env steps]: the search's budget is at most it.
MAX_BUDGET_STEPS = 1_000_000
DEFAULT_BUDGET_STEPS = MAX_BUDGET_STEPS
#: The project's training seeds start here.
TRAINING_SEED_MIN = 1000
#: A trial's penalty per early-ended episode fraction: ``IQM (1 + PENALTY k / n)``.
TERMINATION_PENALTY = 10.0
#: Consecutive failed trials of one process after which it stops with an error.
MAX_CONSECUTIVE_FAILURES = 5
DEFAULT_STUDY = "nmpc-tuned"


def _board_seeds() -> range:
    from nmpc_gym.evaluation.leaderboard import DEFAULT_EPISODES

    return range(0, DEFAULT_EPISODES)


#: The board's (and the robustness sweeps') episode seeds, never tuned on.
BOARD_SEEDS = _board_seeds()


def check_training_seeds(seeds: Sequence[int]) -> list[int]:
    """``seeds`` as ints, checked to be training seeds: >= :data:`TRAINING_SEED_MIN` and so
    disjoint from :data:`BOARD_SEEDS`.

    :raises ValueError: for a seed below 1000 (naming the board's seeds).
    """
    out = [int(s) for s in seeds]
    bad = [s for s in out if s < TRAINING_SEED_MIN or s in BOARD_SEEDS]
    if bad:
        raise ValueError(f"tuning seeds must be training seeds >= {TRAINING_SEED_MIN} "
                         f"(the board uses {BOARD_SEEDS.start}-{BOARD_SEEDS.stop - 1}), got "
                         f"{bad}")
    return out


def make_storage(url: str) -> Any:
    """The Optuna storage ``url`` names: an RDB URL (``sqlite:///...``,
    ``postgresql://...``, with heartbeats so a killed process's trial is failed) or a
    journal file (``journal:PATH`` or a path ending in ``.journal``; its folder is made).

    :raises ValueError: for anything else.
    """
    import optuna

    url = str(url)
    if url.startswith("journal:") or url.endswith(".journal"):
        from optuna.storages.journal import JournalFileBackend

        path = Path(url[len("journal:"):] if url.startswith("journal:") else url)
        if not path.name:
            raise ValueError(f"--storage {url!r}: name a journal file (journal:PATH)")
        path.parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    if "://" in url:
        return optuna.storages.RDBStorage(url, heartbeat_interval=30, grace_period=120)
    raise ValueError(f"--storage must be an Optuna RDB URL (e.g. sqlite:///study.db) or a "
                     f"journal file (journal:PATH or PATH.journal), got {url!r}")


def study_name_for(prefix: str, env_id: str) -> str:
    """The study of ``env_id``: ``<prefix>:<EnvName>``."""
    from nmpc_gym.agents.zoo_layout import env_name

    return f"{prefix}:{env_name(env_id)}"


def _trial_steps(trial: Any, planned: int) -> int:
    steps = trial.user_attrs.get("env_steps")
    return planned if steps is None else int(steps)


def counted_steps(trials: Sequence[Any], planned: int, before: int | None = None) -> int:
    """The env steps a study has spent or reserved: every finished trial's ``env_steps``
    (its planned steps where it has none, e.g. killed), plus the planned steps of each
    running trial (only those numbered below ``before`` where given: a trial yields to
    the ones asked before it)."""
    import optuna

    total = 0
    for t in trials:
        if t.state == optuna.trial.TrialState.RUNNING:
            if before is None or t.number < before:
                total += planned
        elif t.state != optuna.trial.TrialState.WAITING:
            total += _trial_steps(t, planned)
    return total


class _CountingVectorEnv:
    """A vector env that counts the env steps of its episodes: per ``step`` the sub-envs
    whose episode has not ended (what :func:`~nmpc_gym.evaluation.episodes.run_episodes`
    steps on after an end is not counted)."""

    def __init__(self, venv: Any) -> None:
        self._venv = venv
        self.steps = 0
        self._live = np.ones(int(venv.num_envs), dtype=bool)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._venv, name)

    def reset(self, *args: Any, **kwargs: Any) -> Any:
        self._live[:] = True
        return self._venv.reset(*args, **kwargs)

    def step(self, actions: Any) -> Any:
        out = self._venv.step(actions)
        self.steps += int(self._live.sum())
        self._live &= ~(np.asarray(out[2], bool) | np.asarray(out[3], bool))
        return out


class TrialRunner:
    """Runs the episodes of one trial: ``--episodes`` default-scenario episodes of
    ``env_id`` on ``seeds`` together, NMPC + adaptive EKF with the given factors."""

    def __init__(self, env_id: str, seeds: Sequence[int], max_episode_steps: int | None):
        import gymnasium as gym

        import nmpc_gym  # noqa: F401  (registers the envs)

        self.env_id = env_id
        self.seeds = check_training_seeds(seeds)
        self.max_episode_steps = max_episode_steps
        length = max_episode_steps or gym.spec(env_id).max_episode_steps
        if not length:
            raise ValueError(f"{env_id} has no episode length: give --max-episode-steps")
        self.planned = len(self.seeds) * int(length)
        self._venv: Any = None
        self.plant = plant_name(env_id)

    def run(self, factors: dict[str, float]) -> tuple[list[dict[str, Any]], int]:
        """``(metrics per episode, env steps)``; on an exception the steps run so far
        are in the exception's ``env_steps`` attribute."""
        from nmpc_gym.agents import NMPCPolicy
        from nmpc_gym.agents.tuned import apply_factors
        from nmpc_gym.evaluation.episodes import make_vector_env, run_episodes

        if self._venv is None:
            self._venv = make_vector_env(self.env_id, "default", len(self.seeds),
                                         self.max_episode_steps)
        venv = _CountingVectorEnv(self._venv)
        try:
            nmpc, est = apply_factors(self.plant, factors)
            policy = NMPCPolicy.for_env(self._venv, settings=nmpc, estimator=est)
            metrics = run_episodes(venv, policy, self.seeds)
        except Exception as exc:
            exc.env_steps = venv.steps  # type: ignore[attr-defined]
            raise
        return metrics, venv.steps


def plant_name(env_id: str) -> str:
    """The name of the plant of the tracking env ``env_id`` (the env is not made)."""
    from nmpc_gym.envs.registry import plant_of

    return plant_of(env_id).name


def _score(rmse: Sequence[float], terminations: int) -> float:
    from nmpc_gym.evaluation.metrics import iqm

    value = float(iqm(np.asarray(rmse, dtype=np.float64)))
    return value * (1.0 + TERMINATION_PENALTY * terminations / len(rmse))


def _config(args: argparse.Namespace, env_id: str, names: Sequence[str]) -> dict[str, Any]:
    """What every process of a study must share."""
    return {"env_id": env_id, "scenario": "default", "policy": "nmpc-adaptive",
            "episodes": args.episodes, "seed": args.seed,
            "max_episode_steps": args.max_episode_steps, "low": args.low,
            "high": args.high, "factors": list(names)}


def _open_study(args: argparse.Namespace, env_id: str, names: Sequence[str]) -> Any:
    import optuna

    storage = make_storage(args.storage)
    sampler = optuna.samplers.TPESampler(
        seed=args.sampler_seed + args.worker_index, n_startup_trials=args.startup_trials,
        multivariate=True)
    study = optuna.create_study(storage=storage, sampler=sampler, direction="minimize",
                                study_name=study_name_for(args.study_name, env_id),
                                load_if_exists=True)
    config = _config(args, env_id, names)
    stored = study.user_attrs.get("config")
    if stored is None:
        study.set_user_attr("config", config)
        if not study.trials:
            study.enqueue_trial({k: 1.0 for k in names}, user_attrs={"declared": True})
    elif stored != config:
        diff = sorted(k for k in config if stored.get(k) != config[k])
        raise ValueError(f"study {study.study_name!r} in {args.storage} was made with other "
                         f"search settings ({', '.join(f'{k}: {stored.get(k)!r}' for k in diff)}"
                         f"); use the same ones or another --study-name")
    if args.fail_stale:
        for t in study.get_trials(deepcopy=False,
                                  states=(optuna.trial.TrialState.RUNNING,)):
            study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
    return study


def run_study(args: argparse.Namespace, env_id: str) -> Any:
    """Run ``env_id``'s study until the budget is spent (the trials of every process of
    it counted); returns the study."""
    import optuna

    from nmpc_gym.agents.tuned import factor_names

    runner = TrialRunner(env_id, [args.seed + i for i in range(args.episodes)],
                         args.max_episode_steps)
    names = factor_names(runner.plant)
    study = _open_study(args, env_id, names)
    planned = runner.planned
    failures = 0
    while counted_steps(study.get_trials(deepcopy=False), planned) + planned \
            <= args.budget_steps:
        trial = study.ask()
        trial.set_user_attr("planned_steps", planned)
        spent = counted_steps([t for t in study.get_trials(deepcopy=False)
                               if t.number != trial.number], planned, before=trial.number)
        if spent + planned > args.budget_steps:  # another process took the rest
            trial.set_user_attr("env_steps", 0)
            trial.set_user_attr("skipped", "budget")
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            break
        factors = {k: trial.suggest_float(k, args.low, args.high, log=True) for k in names}
        start = time.perf_counter()
        try:
            metrics, steps = runner.run(factors)
        except Exception as exc:
            trial.set_user_attr("env_steps", int(getattr(exc, "env_steps", 0)))
            trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
            trial.set_user_attr("wall_time_s", time.perf_counter() - start)
            study.tell(trial, state=optuna.trial.TrialState.FAIL)
            print(f"{env_id} trial {trial.number}: failed ({type(exc).__name__}: {exc})",
                  file=sys.stderr, flush=True)
            failures += 1
            if failures >= MAX_CONSECUTIVE_FAILURES:
                raise RuntimeError(f"{env_id}: {failures} trials in a row failed; the last: "
                                   f"{type(exc).__name__}: {exc}") from exc
            continue
        failures = 0
        rmse = [float(m["rms_error"]) for m in metrics]
        ends = int(sum(bool(m["terminated"]) for m in metrics))
        value = _score(rmse, ends)
        for key, v in (("env_steps", steps), ("rms_errors", rmse), ("terminations", ends),
                       ("wall_time_s", time.perf_counter() - start)):
            trial.set_user_attr(key, v)
        study.tell(trial, value if math.isfinite(value) else float("inf"))
        used = counted_steps(study.get_trials(deepcopy=False), planned)
        print(f"{env_id} trial {trial.number}: {value:.5g} ({ends} ended)  steps "
              f"{used}/{args.budget_steps}", flush=True)
    return study


def best_trial(study: Any) -> Any:
    """The complete trial with the fewest early-ended episodes, then the lowest value."""
    import optuna

    done = [t for t in study.get_trials(deepcopy=False,
                                        states=(optuna.trial.TrialState.COMPLETE,))]
    if not done:
        raise ValueError(f"study {study.study_name!r} has no complete trial (the budget is "
                         "smaller than one trial, or every trial failed)")
    return min(done, key=lambda t: (t.user_attrs.get("terminations", 0), t.value, t.number))


def _versions() -> dict[str, str]:
    import numba
    import optuna

    import nmpc_gym

    return {"nmpc_gym": nmpc_gym.__version__, "optuna": optuna.__version__,
            "numpy": np.__version__, "numba": numba.__version__,
            "python": platform.python_version(), "machine": platform.machine()}


def write_record(study: Any, args: argparse.Namespace, env_id: str, plant: str,
                 command: str, wall: float) -> Path:
    """Write the tuned file of ``env_id`` from its study (see the module docstring)."""
    from nmpc_gym.agents.tuned import FORMAT, apply_factors, settings_record, tuned_path

    best = best_trial(study)
    names = list(study.user_attrs["config"]["factors"])
    factors = {k: float(best.params[k]) for k in names}
    nmpc, est = apply_factors(plant, factors)
    trials = study.get_trials(deepcopy=False)
    planned = int(best.user_attrs["planned_steps"])
    table = [{"number": t.number, "state": t.state.name, "value": t.value,
              "factors": {k: t.params.get(k) for k in names},
              "declared": bool(t.user_attrs.get("declared", False)),
              **{k: t.user_attrs.get(k) for k in ("env_steps", "terminations", "rms_errors",
                                                  "wall_time_s", "error", "skipped")}}
             for t in trials]
    record = {
        "format": FORMAT, "env_id": env_id, "plant": plant, "base_policy": "nmpc-adaptive",
        "scenario": "default", "factors": factors, "settings": settings_record(nmpc, est),
        "best": {"trial": best.number, "value": best.value,
                 "rms_errors": best.user_attrs.get("rms_errors"),
                 "terminations": best.user_attrs.get("terminations")},
        "declared": next(({"trial": t["number"], "value": t["value"]} for t in table
                          if t["declared"] and t["state"] == "COMPLETE"), None),
        "objective": f"IQM of the tracking RMSE over the episodes, times (1 + "
                     f"{TERMINATION_PENALTY:g} k / n) for k of n ended early",
        "seeds": [args.seed + i for i in range(args.episodes)],
        "board_seeds": [BOARD_SEEDS.start, BOARD_SEEDS.stop - 1],
        "max_episode_steps": args.max_episode_steps,
        "budget_steps": args.budget_steps, "rl_budget_steps": MAX_BUDGET_STEPS,
        "steps_used": counted_steps(trials, planned),
        "search": {"sampler": "TPESampler(multivariate=True)", "seed": args.sampler_seed,
                   "startup_trials": args.startup_trials, "low": args.low,
                   "high": args.high, "log": True},
        "study": {"name": study.study_name, "storage": str(args.storage),
                  "trials": len(trials)},
        "trials_wall_time_s": float(sum(t.user_attrs.get("wall_time_s") or 0.0
                                        for t in trials)),
        "wall_time_s": wall, "command": command, "versions": _versions(), "trials": table,
    }
    path = tuned_path(env_id, args.zoo)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(json.dumps(record, indent=1, allow_nan=False, default=float) + "\n")
    tmp.replace(path)
    return path


def build_parser() -> argparse.ArgumentParser:
    from nmpc_gym.cli import HelpFormatter, float_range, int_range

    p = argparse.ArgumentParser(prog="nmpc-gym tune --stage optuna",
                                description=__doc__.split("\n\n")[2],
                                formatter_class=HelpFormatter)
    p.add_argument("--env", action="append", help="env id or short name (repeatable; "
                   "default: the shipped three)")
    p.add_argument("--budget-steps", type=int_range(1, MAX_BUDGET_STEPS),
                   default=DEFAULT_BUDGET_STEPS,
                   help=f"env steps of all trials of a study (at most the RL agents' "
                   f"{MAX_BUDGET_STEPS})")
    p.add_argument("--episodes", type=int_range(1), default=4,
                   help="training episodes per trial")
    p.add_argument("--seed", type=int_range(TRAINING_SEED_MIN), default=TRAINING_SEED_MIN,
                   help="episode i uses seed + i (training seeds: >= 1000)")
    p.add_argument("--max-episode-steps", type=int_range(1), default=None,
                   help="cut each episode after this many samples (default: the env's)")
    p.add_argument("--low", type=float_range(0.0, low_open=True), default=0.1,
                   help="smallest factor")
    p.add_argument("--high", type=float_range(0.0, low_open=True), default=10.0,
                   help="largest factor")
    p.add_argument("--storage", default=None, help="Optuna RDB URL or journal file "
                   "(default: runs/tune_optuna/<study-name>.journal)")
    p.add_argument("--study-name", default=DEFAULT_STUDY,
                   help="study name prefix (one study per env: NAME:<EnvName>)")
    p.add_argument("--sampler-seed", type=int_range(0), default=0, help="TPE seed")
    p.add_argument("--worker-index", type=int_range(0), default=0,
                   help="added to the sampler seed: give each process of a study its own")
    p.add_argument("--startup-trials", type=int_range(0), default=8,
                   help="random trials before TPE models the results")
    p.add_argument("--fail-stale", action="store_true",
                   help="first mark the study's running trials failed (killed processes')")
    p.add_argument("--zoo", type=Path, default=None,
                   help="agent zoo the tuned files go to (default: agents_zoo/)")
    return p


def main(argv: Sequence[str] | None = None) -> dict[str, str]:
    """The command; returns ``{env_id: path of its tuned file}``."""
    import optuna

    import nmpc_gym
    from nmpc_gym.envs.registry import resolve_env_id

    argv = list(sys.argv[1:] if argv is None else argv)
    p = build_parser()
    args = p.parse_args(argv)
    if not args.low < 1.0 < args.high:
        p.error(f"--low and --high must bracket 1 (the declared settings), got {args.low}, "
                f"{args.high}")
    if args.zoo is not None and args.zoo.exists() and not args.zoo.is_dir():
        p.error(f"--zoo {args.zoo} is not a folder")
    try:
        envs = [resolve_env_id(e) for e in (args.env or nmpc_gym.ENV_IDS)]
        args.storage = args.storage or f"runs/tune_optuna/{args.study_name}.journal"
        make_storage(args.storage)
    except ValueError as exc:
        p.error(str(exc))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    command = "nmpc-gym tune --stage optuna " + " ".join(argv)
    out = {}
    for env_id in envs:
        start = time.perf_counter()
        study = run_study(args, env_id)
        out[env_id] = str(write_record(study, args, env_id, plant_name(env_id),
                                       command.strip(),
                                       time.perf_counter() - start))
        print(f"{env_id}: best trial {best_trial(study).number} -> {out[env_id]}", flush=True)
    return out


if __name__ == "__main__":
    main()

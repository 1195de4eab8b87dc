"""The leaderboard: every policy on every env and scenario, ranked, with figures.

    nmpc-gym leaderboard [--episodes 16] [--workers 2] [--out reports]
        [--env ID ...] [--import MODULE ...] [--scenario NAME ...] [--policy SPEC ...]
        [--backend local|ray] [--results PATH] [--fresh] [--quick] [--zoo DIR]

Runs :mod:`nmpc_gym.evaluation.run` (seeded episodes, resumable JSON lines in ``--results``:
``runs/leaderboard.jsonl`` by default, not versioned, so a fresh clone computes every
episode; ``<out>/leaderboard.jsonl`` with ``--out``; ``--fresh`` discards it first, which
is needed after changing a controller's code or the envs, since finished episodes are
never rerun; a retrained RL agent's episodes are rerun anyway, since its model's
fingerprint is part of their identity, and so are an NMPC variant's after its plant's
weights, covariances or nominal parameters change, by the same mechanism:
:func:`nmpc_gym.evaluation.policies.controller_fingerprint`) for the policies ``nmpc``, ``nmpc-cg``,
``baseline`` (for the plants that have a classical baseline), every shipped RL agent of
the zoo for the env (``ppo``, ``sac``, ``td3``, the ``-residual`` and ``-stack``
variants, each with all its training seeds; ``--zoo``, default ``agents_zoo/``; an agent
that is not shipped for an env is left out, with a note on stderr when the shipped
training set has it (``nmpc_gym.agents.store.SHIPPED_SET``) or ``--policy`` names it),
``random`` and ``zero`` on the three shipped envs (or the ``--env`` ones: any registered
nmpc_gym tracking env, a user plant after ``--import MODULE``) and the scenarios of
:mod:`nmpc_gym.evaluation.scenarios`, then writes (:mod:`nmpc_gym.evaluation.report`):

- ``<out>/leaderboard.md`` and ``<out>/leaderboard.html`` (self-contained: figures as
  base64 PNG): the normalised scores of every agent per env and scenario (zero and
  random beside the RL agents), the best RL agent against NMPC+EKF per cell with a
  generated statement of where RL closes the gap under mismatch and noise, the ranked
  table of each cell, figures, versions, machine and command;
- ``<out>/leaderboard.json`` (schema below);
- ``<out>/figures/``: paper-style episodes (:mod:`nmpc_gym.evaluation.plots`) of NMPC + EKF and of
  the best RL agent per env (default scenario, first seed, its lowest training seed),
  tracking error per scenario, RL learning curves (band over training seeds), NMPC
  solve-time histograms.

``--robustness`` (what ``scripts/main.sh`` runs) first runs the robustness sweeps
(:mod:`nmpc_gym.evaluation.robustness`: crane load, arm ``m2``, friction and noise, with this run's
episodes, workers and ``--quick``/``--fresh``), and whenever ``<out>/robustness.json``
and its figure are there, the reports include the figure and a finding on how often an
NMPC + EKF variant is first or within the best agent's interval (``"robustness"`` in the
JSON).

``--quick`` (CI): 2 episodes, episodes cut to half the env's registered episode length,
at most 300 samples (:func:`quick_steps`: arm 200, crane and robot 300), the ``default``
and ``mismatch`` scenarios, 500 bootstrap samples, output in ``out/leaderboard_quick``
unless ``--out`` is given.

Every option is checked by the parser before any episode runs (``--episodes`` >= 1,
``--bootstrap-reps`` >= 10, ``--workers`` >= 0, ``--seed`` >= 0); ``--help`` shows the
defaults. The results file is locked while this run writes it: a second run on the same
file stops at once, naming the file and the first run's pid (:mod:`nmpc_gym.evaluation.records`).

Figures are drawn per plant by :func:`nmpc_gym.evaluation.plots.plot_episode` (the paper's figures
for its plants, a generic tracking figure for any other).

This module is the program's flow (parser, plan, episodes, the board, the reports); the
board's prose (method text, gaps and findings, agent descriptions) is in
:mod:`nmpc_gym.evaluation.board_text`, its figures (episodes, learning curves, solve-time
histograms) in :mod:`nmpc_gym.evaluation.board_figures`.

Aggregation (:func:`nmpc_gym.evaluation.metrics.aggregate`): per env, scenario and agent the
episodes' tracking RMSE form a matrix of training seeds x episodes (one row for a policy
that is not learned); its interquartile mean (rliable's ``aggregate_iqm``) with a 95 %
stratified-bootstrap interval (rliable's ``get_interval_estimates``,
``task_bootstrap=True``: episodes and, within them, training seeds resampled).

Normalised score per env and scenario (:func:`nmpc_gym.evaluation.metrics.normalised_score`)::

    score = log(rmse_zero / rmse_agent) / log(rmse_zero / rmse_nmpc)

with the tracking-RMSE IQMs of the agent, of the zero policy and of NMPC+EKF
(Gauss-Newton) in that cell: 0 = no better than doing nothing, 1 = NMPC+EKF, > 1 better
than it, < 0 worse than doing nothing; a log scale because the errors span decades.
``score_ci`` maps the agent's RMSE interval through the same formula (the zero and
NMPC IQMs held fixed). A cell without the zero policy or NMPC+EKF has no scores.

Ranking, per env and scenario: by the fraction of episodes that ended early
(terminations; fewer first), then by the tracking-RMSE IQM (lower first) -- an agent that
ends its episodes early has a short, not a good, error record.

JSON schema (``leaderboard.json``), ``schema_version`` 2 (1: one training seed per agent,
``train_seeds``, no scores)::

    {
      "schema_version": 2,
      "meta": {"command", "date", "machine", "versions": {...}, "wall_time_s", "quick",
               "episodes", "seed", "bootstrap_reps", "results_file", "episodes_total",
               "episodes_reused", "workers", "backend", "imports", "zoo",
               "notes": [str]},           # agents left out, and why
      "method": str,                       # how the numbers are computed
      "envs": [env_id, ...], "scenarios": [name, ...],
      "scenario_descriptions": {name: str},
      "entries": [                         # one per env, scenario and agent
        {"env", "scenario", "agent" (policy spec), "label", "kind" ("nmpc" | "classical"
         | "rl" | "mix" | "reference"), "rank", "training_seeds" ([int]; [] if not learned),
         "episodes" (all episodes, every training seed), "episodes_per_seed",
         "completed", "terminations", "termination_reasons", "error_unit",
         "tracking_rmse", "tracking_rmse_ci",            # IQM over training seeds x
                                                         # episodes of the episodes'
                                                         # RMS tracking error, 95 % CI
         "tracking_rmse_mean", "tracking_rmse_mean_ci",
         "score", "score_ci",              # normalised score (null: no zero or NMPC)
         "ratio_to_nmpc",                  # tracking_rmse / NMPC+EKF's (null: none)
         "return_mean", "return_mean_ci", "return_iqm", "return_iqm_ci",
         "cost_mean", "max_error", "action_rms_mean",
         "effort_rms_mean", "input_saturation_steps_mean", "input_saturation_episodes",
         "input_saturation_max_excess", "state_steps_mean", "state_episodes",
         "state_max_excess", "state_constraint", "steps_mean", "control_steps" ([int]),
         "env_kwargs" ({name: value}: a learned agent's interface kwargs),
         "solver": null | {"steps", "p50_mean", "p99_max", "max", "mean", "deadline_s",
                           "deadline_misses", "failed", "histogram"}}
      ],
      "gaps": [                            # per env and scenario with NMPC and an RL agent
        {"env", "scenario", "nmpc_rmse", "nmpc_rmse_ci", "best_rl" (agent), "best_rl_label",
         "best_rl_rmse", "best_rl_rmse_ci", "best_rl_completed", "best_rl_episodes",
         "ratio" (best RL RMSE / NMPC's), "score", "score_ci", "closes_gap" (bool)}
      ],
      "mixes": [                           # per env, scenario and mix of NMPC and
        {"env", "scenario", "agent", "label",  # learning: against NMPC + adaptive EKF
         "rmse", "rmse_ci", "adaptive_rmse", "adaptive_rmse_ci", "ratio",
         "better_episodes", "episodes", "completed", "agent_episodes"}, ...],
      "findings": [str],                   # the generated statements of the report
      "figures": [{"path": "figures/....png", "title"}],
      "agents": [{"agent", "env", "details"}],
      "learning_curves": {env_id: {agent: {
          "timesteps": [...],              # common grid (where every seed has data)
          "mean", "min", "max": [...],     # over training seeds, interpolated onto it;
                                           # evaluation returns per sample of dt (x n for
                                           # an agent with control_steps n)
          "seeds": [int],
          "runs": [{"seed", "timesteps", "mean"}]}}}   # each seed's own curve
    }
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.agents.policy_specs import LEARNED_MODEL_KINDS
from nmpc_gym.cli import HelpFormatter, int_range
from nmpc_gym.envs.registry import add_env_arguments, import_modules, plant_of, resolve_env_id
from nmpc_gym.evaluation import report
from nmpc_gym.evaluation.board_figures import _draw_figures, _Figures
from nmpc_gym.evaluation.board_text import NMPC, ZERO, gap_summary, method_text, mix_summary
from nmpc_gym.evaluation.episodes import EpisodeTask
from nmpc_gym.evaluation.metrics import aggregate, normalised_score
from nmpc_gym.evaluation.policies import (
    RL_AGENTS,
    agent_runs,
    missing_agent_hint,
    parse_policy_spec,
    policy_kinds_help,
    policy_unavailable,
)
from nmpc_gym.evaluation.records import ResultsFile, jsonable, record_key
from nmpc_gym.evaluation.run import add_run_arguments, make_tasks, run_tasks
from nmpc_gym.evaluation.scenarios import SCENARIOS, get_scenario
from nmpc_gym.jobs import check_writable_dir, make_backend, versions

__all__ = ["build_board", "build_parser", "default_policies", "main", "parse_args",
           "quick_steps"]

DEFAULT_EPISODES = 16
QUICK_EPISODES = 2
DEFAULT_BOOTSTRAP_REPS = 2000
QUICK_BOOTSTRAP_REPS = 500
#: Fewest bootstrap samples accepted (fewer give no usable percentile interval).
MIN_BOOTSTRAP_REPS = 10
#: Longest episode of a ``--quick`` run [samples].
QUICK_MAX_STEPS = 300


def quick_steps(env_id: str) -> int:
    """Episode cut of a ``--quick`` run [samples]: half the env's registered episode
    length, at most :data:`QUICK_MAX_STEPS` (arm 200, crane 300, robot 300)."""
    limit = gym.registry[env_id].max_episode_steps
    return QUICK_MAX_STEPS if not limit else max(1, min(int(limit) // 2, QUICK_MAX_STEPS))


def _kind(spec: str) -> str:
    parsed = parse_policy_spec(spec)
    if parsed.mix is not None or parsed.kind in (*LEARNED_MODEL_KINDS, "nmpc-tuned"):
        return "mix"
    if parsed.is_rl:
        return "rl"
    if parsed.kind.startswith("nmpc"):
        return "nmpc"
    return "classical" if parsed.kind == "baseline" else "reference"


def _planned(env_id: str) -> set[str]:
    """The agents the shipped training set (``nmpc_gym.agents.store.SHIPPED_SET``) has for
    ``env_id``."""
    from nmpc_gym.agents import store

    return {store.agent_name(algo, variant) for algo, variant, envs in store.SHIPPED_SET
            if env_id in envs}


def _shipped(env_id: str, zoo: Path | None, note: Callable[[str], None]) -> list[str]:
    """The zoo agents with at least one training seed for ``env_id``; a missing agent of
    the shipped training set is noted (others, e.g. ``sac-stack``, are not: nobody trains
    them unless asked)."""
    found = []
    planned = _planned(env_id)
    for name in RL_AGENTS:
        spec = parse_policy_spec(name)
        try:
            runs = agent_runs(spec, env_id, zoo)
        except RuntimeError as exc:  # no rl extra: no RL agents at all
            note(f"{env_id}: no RL agents ({exc})")
            return []
        if runs:
            found.append(name)
        elif name in planned:
            note(f"{missing_agent_hint(spec, env_id, zoo)}; left out")
    return found


def default_policies(env_ids: Sequence[str], zoo: Path | None = None,
                     note: Callable[[str], None] | None = None) -> dict[str, list[str]]:
    """Per env: nmpc, nmpc-cg, nmpc-adaptive (where the plant
    has an adaptive estimator), baseline (if its plant has one), every RL agent shipped
    for it in the zoo (``zoo``, default ``agents_zoo/``), the mixes of NMPC and learning
    that are there for it (:data:`MIXES`: ``nmpc-learned``, ``nmpc-learned-nf``,
    ``nmpc-tuned``, ``nmpc-residual``, ``nmpc-distilled``), random, zero. What is left out
    is said through ``note`` (default: stderr)."""
    if note is None:
        note = _stderr_note
    out = {}
    for env_id in env_ids:
        plant = plant_of(env_id)
        policies = ["nmpc", "nmpc-cg"]
        if policy_unavailable(parse_policy_spec("nmpc-adaptive"), plant) is None:
            policies.append("nmpc-adaptive")
        why = policy_unavailable(parse_policy_spec("baseline"), plant)
        if why is None:
            policies.append("baseline")
        else:
            note(f"{env_id}: {why}; no baseline")
        out[env_id] = [*policies, *_shipped(env_id, zoo, note), *_mixes(env_id, zoo, note),
                       "random", "zero"]
    return out


#: The mixes of NMPC and learning on the board (docs/mixed.md), where the zoo has them.
MIXES = ("nmpc-learned", "nmpc-learned-nf", "nmpc-tuned", "nmpc-residual",
         "nmpc-distilled")


def _mixes(env_id: str, zoo: Path | None, note: Callable[[str], None]) -> list[str]:
    """The mixes of :data:`MIXES` available for ``env_id`` (a learned one: with a run in
    the zoo, the others: with their files there); what is left out is noted."""
    found = []
    plant = plant_of(env_id)
    for name in MIXES:
        spec = parse_policy_spec(name)
        why = policy_unavailable(spec, plant, zoo)
        if why is None and spec.is_rl:
            try:
                if not agent_runs(spec, env_id, zoo):
                    why = missing_agent_hint(spec, env_id, zoo)
            except RuntimeError as exc:
                why = str(exc)
        if why is None:
            found.append(name)
        else:
            note(f"{env_id}: {name} left out ({why})")
    return found


def _stderr_note(message: str) -> None:
    print(f"note: {message}", file=sys.stderr, flush=True)


_AGG_KEYS = ("return_mean", "return_mean_ci", "return_iqm", "return_iqm_ci", "episodes",
             "episodes_per_seed", "completed", "terminations", "termination_reasons",
             "training_seeds", "cost_mean", "max_error", "action_rms_mean",
             "effort_rms_mean", "input_saturation_steps_mean", "input_saturation_episodes",
             "input_saturation_max_excess", "state_steps_mean", "state_episodes",
             "state_max_excess", "steps_mean", "control_steps", "solver")


def _score_entries(rows: list[dict[str, Any]]) -> None:
    """Add ``score``, ``score_ci`` and ``ratio_to_nmpc`` to the entries of one cell."""
    by = {e["agent"]: e for e in rows}
    zero, nmpc = by.get(ZERO), by.get(NMPC)
    z = None if zero is None else zero["tracking_rmse"]
    n = None if nmpc is None else nmpc["tracking_rmse"]
    for e in rows:
        e["score"] = normalised_score(e["tracking_rmse"], z, n)
        lo, hi = e["tracking_rmse_ci"]
        # a lower error is a higher score: the interval's ends swap
        e["score_ci"] = [normalised_score(hi, z, n), normalised_score(lo, z, n)]
        e["ratio_to_nmpc"] = (e["tracking_rmse"] / n if n and e["tracking_rmse"] is not None
                              and np.isfinite(e["tracking_rmse"]) else None)


def build_board(records: Sequence[dict[str, Any]], env_ids: Sequence[str],
                scenarios: Sequence[str], policies: Sequence[str], reps: int = 2000,
                seed: int = 0) -> list[dict[str, Any]]:
    """The ranked entries from the episode records, with their normalised scores."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env_id"], r["scenario"], r["agent"]), []).append(r)
    entries = []
    for env_id in env_ids:
        for scenario in scenarios:
            rows = []
            for agent in policies:
                recs = groups.get((env_id, scenario, agent))
                if not recs:
                    continue
                a = aggregate(recs, reps=reps, seed=seed)
                rows.append({
                    "env": env_id, "scenario": scenario, "agent": agent,
                    "label": recs[0]["label"], "kind": _kind(agent),
                    "error_unit": recs[0]["error_unit"],
                    "tracking_rmse": a["tracking_rmse_iqm"],
                    "tracking_rmse_ci": a["tracking_rmse_iqm_ci"],
                    "tracking_rmse_mean": a["tracking_rmse_mean"],
                    "tracking_rmse_mean_ci": a["tracking_rmse_mean_ci"],
                    **{k: a[k] for k in _AGG_KEYS},
                    "env_kwargs": recs[0].get("env_kwargs") or {},
                    "state_constraint": recs[0]["constraints"]["state"]["limit"],
                })
            _score_entries(rows)
            rows.sort(key=lambda e: (e["terminations"] / e["episodes"], e["tracking_rmse"]))
            for i, e in enumerate(rows, 1):
                e["rank"] = i
            entries += rows
    return entries


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``nmpc-gym leaderboard`` (see :func:`parse_args`
    for the defaults that depend on ``--quick``)."""
    p = argparse.ArgumentParser(prog="nmpc-gym leaderboard",
                                description="Evaluate every policy and write the leaderboard.",
                                formatter_class=HelpFormatter)
    p.add_argument("--episodes", type=int_range(1), default=None,
                   help="episodes per env, scenario and policy (default "
                        f"{DEFAULT_EPISODES}; {QUICK_EPISODES} with --quick)")
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None,
                   help="output dir (default reports; out/leaderboard_quick with --quick)")
    add_env_arguments(p)
    p.add_argument("--scenario", action="append", default=None,
                   help="scenario (repeatable; default: all of them; default and mismatch "
                        f"with --quick): {', '.join(SCENARIOS)}")
    p.add_argument("--policy", action="append", default=None,
                   help="policy spec (repeatable; default: every policy that fits the env, "
                        f"see the module docstring): {policy_kinds_help()}")
    p.add_argument("--results", type=Path, default=None,
                   help="episode results (JSON lines, resumable); default "
                        "runs/leaderboard.jsonl without --out and --quick, else "
                        "<out>/leaderboard.jsonl")
    p.add_argument("--fresh", action="store_true",
                   help="discard the results file first (e.g. after changing a policy)")
    p.add_argument("--bootstrap-reps", type=int_range(MIN_BOOTSTRAP_REPS), default=None,
                   help=f"bootstrap samples of the confidence intervals (default "
                        f"{DEFAULT_BOOTSTRAP_REPS}; {QUICK_BOOTSTRAP_REPS} with --quick)")
    p.add_argument("--quick", action="store_true", help="CI smoke run (see the docstring)")
    p.add_argument("--robustness", action="store_true",
                   help="run the robustness sweeps first (nmpc-gym robustness with "
                        "this run's envs, policies, episodes, workers, backend, zoo, --quick "
                        "and --fresh; results next to --results as robustness.jsonl) and put "
                        "their figure and summary into the reports")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar")
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The parsed command line, the defaults that depend on ``--quick`` filled in; every
    value is checked here (exit status 2 and the allowed range on a bad one), before any
    episode runs."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        import_modules(args.imports)
        args.env = [resolve_env_id(e) for e in args.env] if args.env else None
        for s in args.scenario if args.scenario is not None else []:
            get_scenario(s)
        for s in args.policy if args.policy is not None else []:
            parse_policy_spec(s)
    except ValueError as exc:
        p.error(str(exc))
    if args.zoo is not None and Path(args.zoo).exists() and not Path(args.zoo).is_dir():
        p.error(f"--zoo {args.zoo} is a file: a zoo is a folder of runs in rl_zoo3's layout "
                f"(a log folder of rl_zoo3.train or a copy of agents_zoo/)")
    quick = bool(args.quick)
    if args.episodes is None:
        args.episodes = QUICK_EPISODES if quick else DEFAULT_EPISODES
    if args.scenario is None:
        args.scenario = ["default", "mismatch"] if quick else list(SCENARIOS)
    if args.bootstrap_reps is None:
        args.bootstrap_reps = QUICK_BOOTSTRAP_REPS if quick else DEFAULT_BOOTSTRAP_REPS
    if args.out is None:
        args.out = Path("out/leaderboard_quick") if quick else Path("reports")
        if args.results is None and not quick:
            args.results = Path("runs/leaderboard.jsonl")
    if args.results is None:
        args.results = args.out / "leaderboard.jsonl"
    return args


@dataclass(frozen=True)
class _Plan:
    """What a leaderboard run evaluates: envs, their policies, episode cuts and tasks,
    and the notes on what was left out."""

    env_ids: list[str]
    per_env: dict[str, list[str]]
    policies: list[str]
    max_steps: dict[str, int] | None
    tasks: list[EpisodeTask]
    notes: list[str]


def _plan(args: argparse.Namespace) -> _Plan:
    """The envs, policies (per env and all of them, in order) and episode tasks; a
    shipped RL agent without a run for an env is left out of it with a note."""
    notes: list[str] = []

    def note(message: str) -> None:
        notes.append(message)
        _stderr_note(message)

    env_ids = args.env if args.env else list(nmpc_gym.ENV_IDS)
    per_env = ({e: list(args.policy) for e in env_ids} if args.policy
               else default_policies(env_ids, args.zoo, note))
    max_steps = {e: quick_steps(e) for e in env_ids} if args.quick else None
    tasks = []
    try:
        for e in env_ids:
            got = make_tasks([e], args.scenario, per_env[e], args.episodes, args.seed,
                             max_steps, imports=args.imports, zoo=args.zoo, missing=note)
            present = {t.policy for t in got}
            per_env[e] = [p for p in per_env[e] if p in present]
            tasks += got
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    policies = list(dict.fromkeys(p for e in env_ids for p in per_env[e]))
    return _Plan(env_ids, per_env, policies, max_steps, tasks, notes)


def _run_evaluations(args: argparse.Namespace, tasks: Sequence[EpisodeTask]
                     ) -> tuple[list[dict[str, Any]], int]:
    """Run the tasks not yet in the results file; the records of all tasks and how many
    of them were there before."""
    results = ResultsFile(args.results)
    try:
        with results.locked():  # held from --fresh to the last record written
            if args.fresh and results.path.is_file():
                results.path.unlink()
            done_before = {record_key(r) for r in results.load(lambda msg: None)}
            reused = sum(t.key in done_before for t in tasks)
            records = run_tasks(tasks, results, make_backend(args.backend, args.workers),
                                progress=args.progress, episode_timeout=args.episode_timeout)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    return records, reused


def _board(args: argparse.Namespace, argv: Sequence[str], plan: _Plan,
           entries: list[dict[str, Any]], figures: _Figures, curves: dict[str, Any],
           agents: list[dict[str, str]], reused: int, start: float) -> dict[str, Any]:
    """The leaderboard dict (the schema of the module docstring), JSON values only."""
    command = shlex.join(["nmpc-gym", "leaderboard", *argv])
    gaps, findings = gap_summary(entries, plan.env_ids, args.scenario)
    board = {
        "schema_version": 2,
        "meta": {
            "command": command,
            "date": datetime.now(UTC).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
            "versions": versions(),
            "wall_time_s": time.perf_counter() - start,
            "quick": bool(args.quick),
            "episodes": args.episodes,
            "seed": args.seed,
            "bootstrap_reps": args.bootstrap_reps,
            "results_file": args.results.as_posix(),
            "episodes_total": len(plan.tasks),
            "episodes_reused": reused,
            "workers": args.workers,
            "backend": args.backend,
            "imports": list(args.imports),
            "zoo": None if args.zoo is None else args.zoo.as_posix(),
            "notes": list(plan.notes),
        },
        "method": method_text(plan.env_ids),
        "envs": plan.env_ids,
        "scenarios": list(args.scenario),
        "scenario_descriptions": {s: get_scenario(s).description for s in args.scenario},
        "entries": entries,
        "gaps": gaps,
        "findings": findings,
        "figures": figures.figures,
        "agents": agents,
        "learning_curves": curves,
    }
    return jsonable(board)


def _write_reports(board: dict[str, Any], images: dict[str, bytes], out: Path) -> None:
    """Write the Markdown, HTML and JSON reports and the figures; print the tables and
    the paths written."""
    paths = report.write_reports(board, images, out)
    print(report.render_markdown(board).split("## Figures")[0])
    print(json.dumps({k: str(v) for k, v in paths.items()}), flush=True)


def _run_robustness(args: argparse.Namespace) -> None:
    """``nmpc-gym robustness`` with this run's options (``--robustness``)."""
    from nmpc_gym.evaluation import robustness

    argv = ["--episodes", str(args.episodes), "--workers", str(args.workers), "--backend",
            args.backend, "--out", args.out.as_posix(), "--results",
            args.results.with_name("robustness.jsonl").as_posix()]
    for env_id in args.env or []:
        argv += ["--env", env_id]
    for module in args.imports:
        argv += ["--import", module]
    for spec in args.policy or []:
        argv += ["--policy", spec]
    if args.zoo is not None:
        argv += ["--zoo", args.zoo.as_posix()]
    argv += ["--quick"] if args.quick else []
    argv += ["--fresh"] if args.fresh else []
    if args.episode_timeout is not None:
        argv += ["--episode-timeout", repr(args.episode_timeout)]
    robustness.main(argv)


def _robustness_summary(out: Path, figures: _Figures) -> dict[str, Any] | None:
    """The robustness sweeps' figure (added to ``figures``) and summary, when
    ``out/robustness.json`` (from ``nmpc-gym robustness``) is there."""
    path, png = out / "robustness.json", out / "figures" / "robustness.png"
    if not (path.is_file() and png.is_file()):
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    checks = data["checks"]
    ok = sum(c["nmpc_first_or_within_ci"] for c in checks)
    ended = sum(c["nmpc_terminations"] for c in checks)
    per_agent: dict[str, int] = {}
    for point in data["points"]:
        if point["nmpc"]:
            per_agent[point["agent"]] = per_agent.get(point["agent"], 0) + point["terminations"]
    ended_text = ", ".join(f"{a} {n}" for a, n in per_agent.items()) or "none"
    figures.images["figures/robustness.png"] = png.read_bytes()
    figures.figures.append({"path": "figures/robustness.png", "title": (
        f"Robustness sweeps: tracking-RMSE IQM against the model error "
        f"({data['meta']['episodes']} episodes per point; robustness.md)")})
    return {"command": data["meta"]["command"], "episodes": data["meta"]["episodes"],
            "points": len(checks), "nmpc_first_or_within_ci": ok,
            "nmpc_terminations": ended, "nmpc_terminations_by_agent": per_agent,
            "finding": (
                f"Robustness sweeps ({len(checks)} points of {_sweep_names(data)}; "
                f"robustness.md): an NMPC + EKF variant is first or within the "
                f"best agent's 95 % interval with no termination at {ok} of {len(checks)} "
                f"points; episodes ended early by the NMPC variants: {ended_text}.")}


def _sweep_names(data: dict[str, Any]) -> str:
    """The sweeps of a robustness report in words (``load, m2, friction, noise and
    unmodelled``)."""
    names = list(data["meta"].get("sweeps") or dict.fromkeys(p["sweep"] for p in data["points"]))
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _check_outputs(args: argparse.Namespace) -> None:
    """Fail before any episode runs when ``--out`` or ``--results`` cannot be written."""
    try:
        check_writable_dir(args.out, "the output folder (--out)")
        ResultsFile(args.results).check_writable()
    except (ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run everything; returns the leaderboard dict (also written to ``--out``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    start = time.perf_counter()
    _check_outputs(args)
    if args.robustness:
        _run_robustness(args)
    plan = _plan(args)
    records, reused = _run_evaluations(args, plan.tasks)
    entries = build_board(records, plan.env_ids, args.scenario, plan.policies,
                          args.bootstrap_reps)
    figures, curves, agents = _draw_figures(args, plan, entries)
    robust = _robustness_summary(args.out, figures)
    board = _board(args, argv, plan, entries, figures, curves, agents, reused, start)
    board["mixes"], mix_findings = mix_summary(records, entries, plan.env_ids, args.scenario)
    board["findings"] += mix_findings
    board = jsonable(board)
    if robust is not None:
        board["robustness"] = robust
        board["findings"].append(robust["finding"])
    _write_reports(board, figures.images, args.out)
    return board


if __name__ == "__main__":
    main()

"""The leaderboard: every policy on every env and scenario, ranked, with figures.

    python -m evaluate.leaderboard [--episodes 16] [--workers 2] [--out reports]
        [--env ID ...] [--import MODULE ...] [--scenario NAME ...] [--policy SPEC ...]
        [--backend local|ray] [--results PATH] [--fresh] [--quick]

Runs :mod:`evaluate.run` (seeded episodes, resumable JSON lines in ``--results``:
``runs/leaderboard.jsonl`` by default, not versioned, so a fresh clone computes every
episode; ``<out>/leaderboard.jsonl`` with ``--out``; ``--fresh`` discards it first, which
is needed after changing a policy, since finished episodes are never rerun) for the
policies ``nmpc``, ``nmpc-cg``, ``baseline`` (for the plants that have a classical
baseline), the shipped ``ppo``, ``sac`` and ``td3`` agents (those present in
``agents_zoo/`` for the env), ``random`` and ``zero`` on the three shipped envs (or the
``--env`` ones: any registered nmpc_gym tracking env, a user plant after ``--import
MODULE``) and the scenarios of :mod:`evaluate.scenarios`, then writes
(:mod:`evaluate.report`):

- ``<out>/leaderboard.md`` and ``<out>/leaderboard.html`` (self-contained: figures as
  base64 PNG): per env and scenario the agents ranked, the NMPC-vs-best-RL gap, figures,
  versions, machine and command;
- ``<out>/leaderboard.json`` (schema below);
- ``<out>/figures/``: paper-style episodes (:mod:`evaluate.plots`) of NMPC + EKF and of
  the best RL agent per env (default scenario, first seed), tracking error per scenario,
  RL learning curves, NMPC solve-time histograms.

``--quick`` (CI): 2 episodes, episodes cut to half the env's registered episode length,
at most 300 steps (:func:`quick_steps`: arm 200, crane and robot 300), the ``default`` and
``mismatch`` scenarios, 500 bootstrap samples, output in ``out/leaderboard_quick`` unless
``--out`` is given.

Every option is checked by the parser before any episode runs (``--episodes`` >= 1,
``--bootstrap-reps`` >= 10, ``--workers`` >= 0, ``--seed`` >= 0); ``--help`` shows the
defaults. The results file is locked while this run writes it: a second run on the same
file stops at once, naming the file and the first run's pid (:mod:`evaluate.records`).

Figures are drawn per plant by :func:`evaluate.plots.plot_episode` (the paper's figures
for its plants, a generic tracking figure for any other).

Ranking, per env and scenario: by the fraction of episodes that ended early
(terminations; fewer first), then by the tracking-RMSE IQM (lower first) -- an agent that
ends its episodes early has a short, not a good, error record.

JSON schema (``leaderboard.json``)::

    {
      "schema_version": 1,
      "meta": {"command", "date", "machine", "versions": {...}, "wall_time_s", "quick",
               "episodes", "seed", "bootstrap_reps", "results_file", "episodes_total",
               "episodes_reused", "workers", "backend", "imports"},
      "method": str,                       # how the numbers are computed
      "envs": [env_id, ...], "scenarios": [name, ...],
      "scenario_descriptions": {name: str},
      "entries": [                         # one per env, scenario and agent
        {"env", "scenario", "agent" (policy spec), "label", "kind" ("nmpc" | "classical"
         | "rl" | "reference"), "rank", "episodes", "error_unit",
         "tracking_rmse", "tracking_rmse_ci",            # IQM of the episodes' RMS
                                                         # tracking error, 95 % CI
         "tracking_rmse_mean", "tracking_rmse_mean_ci",
         "return_mean", "return_mean_ci", "return_iqm", "return_iqm_ci",
         "terminations", "termination_reasons", "max_error", "action_rms_mean",
         "effort_rms_mean", "input_saturation_steps_mean", "input_saturation_episodes",
         "input_saturation_max_excess", "state_steps_mean", "state_episodes",
         "state_max_excess", "state_constraint", "steps_mean", "train_seeds",
         "solver": null | {"steps", "p50_mean", "p99_max", "max", "mean", "deadline_s",
                           "deadline_misses", "failed", "histogram"}}
      ],
      "figures": [{"path": "figures/....png", "title"}],
      "agents": [{"agent", "env", "details"}],
      "learning_curves": {env_id: {algo: {"timesteps", "mean", "std"}}}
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
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from evaluate import plots, report
from evaluate.backends import make_backend
from evaluate.episodes import EpisodeTask, make_env, run_episode
from evaluate.metrics import aggregate
from evaluate.policies import (
    AGENTS_ZOO,
    RL_ALGOS,
    build_policy,
    parse_policy_spec,
    policy_unavailable,
)
from evaluate.records import ResultsFile, jsonable, record_key
from evaluate.run import add_run_arguments, make_tasks, run_tasks
from evaluate.scenarios import SCENARIOS, get_scenario
from nmpc_gym.cli import HelpFormatter, int_range
from nmpc_gym.envs.registry import (
    add_env_arguments,
    env_slug,
    import_modules,
    plant_of,
    resolve_env_id,
    short_name,
)

__all__ = ["build_board", "default_policies", "main", "method_text", "quick_steps"]

DEFAULT_EPISODES = 16
QUICK_EPISODES = 2
DEFAULT_BOOTSTRAP_REPS = 2000
QUICK_BOOTSTRAP_REPS = 500
#: Fewest bootstrap samples accepted (fewer give no usable percentile interval).
MIN_BOOTSTRAP_REPS = 10
#: Longest episode of a ``--quick`` run [steps].
QUICK_MAX_STEPS = 300
METHOD = (
    "Every agent runs the same seeded episodes (episode i: env.reset(seed=seed + i)). "
    "Tracking RMSE: RMS over an episode of the Euclidean norm of info['tracking_error'] "
    "(in the unit of the plant's tracked outputs); the table gives its "
    "interquartile mean (IQM) and mean over episodes with 95 % percentile confidence "
    "intervals from a stratified bootstrap (resampling episodes within each training "
    "seed). Ranked by terminations, then tracking-RMSE IQM. Controllers keep their "
    "nominal models in every scenario; RL agents were trained on the default plant. "
    "Input saturation: steps with an action component at the bound; state limit: the "
    "plant's state constraint ({constraints}). Solve times: per-step NMPC solve (p50 "
    "averaged over episodes, worst p99 and max); deadline misses: solves longer than the "
    "sample time (timings depend on the machine and its load)."
)


def method_text(env_ids: Sequence[str]) -> str:
    """:data:`METHOD` with the state constraint of each env's plant."""
    parts = []
    for env_id in env_ids:
        spec = plant_of(env_id)
        desc = spec.constraint[2] if spec.constraint_excess is not None else "none"
        parts.append(f"{short_name(env_id)}: {desc}")
    return METHOD.format(constraints="; ".join(parts))


def quick_steps(env_id: str) -> int:
    """Episode cut of a ``--quick`` run: half the env's registered episode length, at
    most :data:`QUICK_MAX_STEPS` (arm 200, crane 300, robot 300)."""
    limit = gym.registry[env_id].max_episode_steps
    return QUICK_MAX_STEPS if not limit else max(1, min(int(limit) // 2, QUICK_MAX_STEPS))


def _kind(spec: str) -> str:
    kind = parse_policy_spec(spec).kind
    if kind in RL_ALGOS:
        return "rl"
    if kind.startswith("nmpc"):
        return "nmpc"
    return "classical" if kind == "baseline" else "reference"


def default_policies(env_ids: Sequence[str]) -> dict[str, list[str]]:
    """Per env: nmpc, nmpc-cg, baseline (if its plant has one), the RL algorithms shipped
    for it, random, zero. What is left out is said on stderr."""
    out = {}
    for env_id in env_ids:
        plant = plant_of(env_id)
        policies = ["nmpc", "nmpc-cg"]
        why = policy_unavailable(parse_policy_spec("baseline"), plant)
        if why is None:
            policies.append("baseline")
        else:
            print(f"note: {env_id}: {why}; no baseline", file=sys.stderr)
        rl = [a for a in RL_ALGOS
              if (AGENTS_ZOO / a / short_name(env_id) / "model.zip").is_file()]
        missing = sorted(set(RL_ALGOS) - set(rl))
        if missing:
            print(f"note: no shipped agents for {missing} on {env_id}; left out",
                  file=sys.stderr)
        out[env_id] = [*policies, *rl, "random", "zero"]
    return out


def _versions() -> dict[str, str]:
    import scipy

    versions = {"nmpc_gym": nmpc_gym.__version__, "python": platform.python_version(),
                "numpy": np.__version__, "scipy": scipy.__version__,
                "gymnasium": gym.__version__}
    for name in ("stable_baselines3", "torch"):  # the rl extra, when installed
        try:
            versions[name] = __import__(name).__version__
        except ImportError:
            pass
    return versions


def _learning_curves(policies: Sequence[str], env_ids: Sequence[str]
                     ) -> tuple[dict[str, dict[str, dict[str, list[float]]]],
                                list[dict[str, str]]]:
    """Evaluation curves (``evaluations.npz``) and descriptions of the RL agents."""
    curves: dict[str, dict[str, dict[str, list[float]]]] = {}
    agents = []
    for spec_str in policies:
        spec = parse_policy_spec(spec_str)
        if not spec.is_rl:
            continue
        for env_id in env_ids:
            folder = spec.model_path(env_id).parent
            cfg_file = folder / "config.json"
            if cfg_file.is_file():
                cfg = json.loads(cfg_file.read_text(encoding="utf-8"))
                agents.append({"agent": spec_str, "env": env_id, "details": (
                    f"{cfg['algorithm'].upper()}, {cfg['n_timesteps']} env steps, seed "
                    f"{cfg['seed']}, {cfg['wall_time_s']:.0f} s training; "
                    f"`{cfg['command']}`")})
            npz = folder / "evaluations.npz"
            if npz.is_file():
                data = np.load(npz)
                curves.setdefault(env_id, {})[spec_str] = {
                    "timesteps": [int(t) for t in data["timesteps"]],
                    "mean": [float(v) for v in data["results"].mean(axis=1)],
                    "std": [float(v) for v in data["results"].std(axis=1)],
                }
    return curves, agents


def build_board(records: Sequence[dict[str, Any]], env_ids: Sequence[str],
                scenarios: Sequence[str], policies: Sequence[str], reps: int = 2000,
                seed: int = 0) -> list[dict[str, Any]]:
    """The ranked entries from the episode records."""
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
                    **{k: a[k] for k in (
                        "return_mean", "return_mean_ci", "return_iqm", "return_iqm_ci",
                        "episodes", "terminations", "termination_reasons", "max_error",
                        "action_rms_mean", "effort_rms_mean", "input_saturation_steps_mean",
                        "input_saturation_episodes", "input_saturation_max_excess",
                        "state_steps_mean", "state_episodes", "state_max_excess",
                        "steps_mean", "train_seeds", "solver")},
                    "state_constraint": recs[0]["constraints"]["state"]["limit"],
                })
            rows.sort(key=lambda e: (e["terminations"] / e["episodes"], e["tracking_rmse"]))
            for i, e in enumerate(rows, 1):
                e["rank"] = i
            entries += rows
    return entries


def _episode_figure(env_id: str, policy: str, seed: int, max_steps: int | None) -> bytes:
    """A paper-style figure of one episode of ``policy`` (default scenario)."""
    env = make_env(env_id, "default", max_steps)
    try:
        pol, _ = build_policy(parse_policy_spec(policy), env, env_id)
        ep = run_episode(env, pol, seed, record_trajectory=True)
        t = ep["trajectory"]
        spec = env.unwrapped.plant_spec
        label = parse_policy_spec(policy).label(spec.name)
        fig = plots.plot_episode(
            spec, t["time"], t["state"], t["reference"], t["input"], t["tracking_error"],
            env.unwrapped.reference_columns,
            title=f"{env_id}: {label}, default scenario, seed {seed}, RMS error "
                  f"{ep['rms_error']:.3g} {spec.tracked_units[0]}")
        return report.figure_png(fig, dpi=90)
    finally:
        env.close()


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m evaluate.leaderboard`` (see :func:`parse_args`
    for the defaults that depend on ``--quick``)."""
    p = argparse.ArgumentParser(prog="python -m evaluate.leaderboard",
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
                        "see the module docstring)")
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
    """What a leaderboard run evaluates: envs, their policies, episode cuts and tasks."""

    env_ids: list[str]
    per_env: dict[str, list[str]]
    policies: list[str]
    max_steps: dict[str, int] | None
    tasks: list[EpisodeTask]


def _plan(args: argparse.Namespace) -> _Plan:
    """The envs, policies (per env and all of them, in order) and episode tasks."""
    env_ids = args.env if args.env else list(nmpc_gym.ENV_IDS)
    per_env = ({e: list(args.policy) for e in env_ids} if args.policy
               else default_policies(env_ids))
    policies = list(dict.fromkeys(p for e in env_ids for p in per_env[e]))
    max_steps = {e: quick_steps(e) for e in env_ids} if args.quick else None
    try:
        tasks = [t for e in env_ids for t in make_tasks(
            [e], args.scenario, per_env[e], args.episodes, args.seed, max_steps,
            imports=args.imports)]
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    return _Plan(env_ids, per_env, policies, max_steps, tasks)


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
                                progress=args.progress)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    return records, reused


class _Figures:
    """The figures of the reports: PNG bytes by path (``figures/<name>.png``) and the
    ``figures`` list of the board, in the order added."""

    def __init__(self) -> None:
        self.images: dict[str, bytes] = {}
        self.figures: list[dict[str, str]] = []

    def add(self, name: str, title: str, png: bytes) -> None:
        path = f"figures/{name}.png"
        self.images[path] = png
        self.figures.append({"path": path, "title": title})


def _add_episode_figures(out: _Figures, plan: _Plan, entries: Sequence[dict[str, Any]],
                         seed: int) -> None:
    """Per env: an episode of NMPC + EKF and of the best RL agent (default scenario)."""
    for env_id in plan.env_ids:
        short = env_slug(env_id)
        plant = plant_of(env_id).name
        steps = None if plan.max_steps is None else plan.max_steps[env_id]
        default = [e for e in entries if e["env"] == env_id and e["scenario"] == "default"]
        shown = [p for p in ("nmpc",) if p in plan.per_env[env_id]]
        rl = sorted((e for e in default if e["kind"] == "rl"), key=lambda e: e["rank"])
        if rl:
            shown.append(rl[0]["agent"])
        for pol in shown:
            spec = parse_policy_spec(pol)
            label = spec.label(plant)
            out.add(f"{short}_{spec.kind}" + ("_user" if spec.path else ""),
                    f"{env_id}: {label} (default scenario, seed {seed})",
                    _episode_figure(env_id, pol, seed, steps))


def _solver_histograms(env_ids: Sequence[str], policies: Sequence[str],
                       entries: Sequence[dict[str, Any]]
                       ) -> tuple[dict[str, dict[str, list[int]]], dict[str, float]]:
    """Per env and policy label, the solve-time histogram summed over scenarios, and per
    env the solver deadline."""
    hist: dict[str, dict[str, list[int]]] = {}
    deadlines: dict[str, float] = {}
    for env_id in env_ids:
        plant = plant_of(env_id).name
        for pol in policies:
            merged = [e["solver"] for e in entries
                      if e["env"] == env_id and e["agent"] == pol and e["solver"]]
            if merged:
                hist.setdefault(env_id, {})[parse_policy_spec(pol).label(plant)] = list(
                    np.sum([s["histogram"] for s in merged], axis=0))
                deadlines[env_id] = merged[0]["deadline_s"]
    return hist, deadlines


def _draw_figures(args: argparse.Namespace, plan: _Plan, entries: Sequence[dict[str, Any]]
                  ) -> tuple[_Figures, dict[str, Any], list[dict[str, str]]]:
    """All figures, the RL learning curves and the RL agents' descriptions."""
    out = _Figures()
    if "default" in args.scenario:
        out.add("scenario_gap", "Tracking error per agent and scenario",
                report.figure_png(report.plot_scenario_gap(
                    entries, plan.env_ids, args.scenario,
                    [p for p in plan.policies if p not in ("random", "zero")]), dpi=90))
    _add_episode_figures(out, plan, entries, args.seed)
    curves, agents = _learning_curves(plan.policies, plan.env_ids)
    if curves:
        out.add("learning_curves", "RL learning curves", report.figure_png(
            report.plot_learning_curves(curves), dpi=90))
    hist, deadlines = _solver_histograms(plan.env_ids, plan.policies, entries)
    if hist:
        out.add("solver_times", "NMPC solve times", report.figure_png(
            report.plot_solver_times(hist, deadlines), dpi=90))
    return out, curves, agents


def _board(args: argparse.Namespace, argv: Sequence[str], plan: _Plan,
           entries: list[dict[str, Any]], figures: _Figures, curves: dict[str, Any],
           agents: list[dict[str, str]], reused: int, start: float) -> dict[str, Any]:
    """The leaderboard dict (the schema of the module docstring), JSON values only."""
    command = shlex.join(["python", "-m", "evaluate.leaderboard", *argv])
    board = {
        "schema_version": 1,
        "meta": {
            "command": command,
            "date": datetime.now(UTC).isoformat(timespec="seconds"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
            "versions": _versions(),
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
        },
        "method": method_text(plan.env_ids),
        "envs": plan.env_ids,
        "scenarios": list(args.scenario),
        "scenario_descriptions": {s: get_scenario(s).description for s in args.scenario},
        "entries": entries,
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


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run everything; returns the leaderboard dict (also written to ``--out``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    start = time.perf_counter()
    plan = _plan(args)
    records, reused = _run_evaluations(args, plan.tasks)
    entries = build_board(records, plan.env_ids, args.scenario, plan.policies,
                          args.bootstrap_reps)
    figures, curves, agents = _draw_figures(args, plan, entries)
    board = _board(args, argv, plan, entries, figures, curves, agents, reused, start)
    _write_reports(board, figures.images, args.out)
    return board


if __name__ == "__main__":
    main()

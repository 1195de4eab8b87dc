"""The leaderboard: every policy on every env and scenario, ranked, with figures.

    python -m evaluate.leaderboard [--episodes 16] [--workers 2] [--out reports]
        [--env ID ...] [--scenario NAME ...] [--policy SPEC ...] [--backend local|ray]
        [--results PATH] [--fresh] [--quick]

Runs :mod:`evaluate.run` (seeded episodes, resumable JSON lines in ``--results``:
``runs/leaderboard.jsonl`` by default, not versioned, so a fresh clone computes every
episode; ``<out>/leaderboard.jsonl`` with ``--out``; ``--fresh`` discards it first, which
is needed after changing a policy, since finished episodes are never rerun) for the
policies ``nmpc``, ``nmpc-cg``, ``baseline``, the shipped ``ppo``, ``sac`` and ``td3``
agents (those present in ``agents_zoo/``), ``random`` and ``zero`` on the three envs and
the scenarios of :mod:`evaluate.scenarios`, then writes (:mod:`evaluate.report`):

- ``<out>/leaderboard.md`` and ``<out>/leaderboard.html`` (self-contained: figures as
  base64 PNG): per env and scenario the agents ranked, the NMPC-vs-best-RL gap, figures,
  versions, machine and command;
- ``<out>/leaderboard.json`` (schema below);
- ``<out>/figures/``: paper-style episodes (:mod:`evaluate.plots`) of NMPC + EKF and of
  the best RL agent per env (default scenario, first seed), tracking error per scenario,
  RL learning curves, NMPC solve-time histograms.

``--quick`` (CI): 2 episodes, episodes cut to 200 (arm) / 300 (crane, robot) steps, the
``default`` and ``mismatch`` scenarios, 500 bootstrap samples, output in
``out/leaderboard_quick`` unless ``--out`` is given.

Ranking, per env and scenario: by the fraction of episodes that ended early
(terminations; fewer first), then by the tracking-RMSE IQM (lower first) -- an agent that
ends its episodes early has a short, not a good, error record.

JSON schema (``leaderboard.json``)::

    {
      "schema_version": 1,
      "meta": {"command", "date", "machine", "versions": {...}, "wall_time_s", "quick",
               "episodes", "seed", "bootstrap_reps", "results_file", "episodes_total",
               "episodes_reused", "workers", "backend"},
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
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from evaluate import plots, report
from evaluate.metrics import STATE_CONSTRAINTS, aggregate
from evaluate.run import (
    AGENTS_ZOO,
    RL_ALGOS,
    ResultsFile,
    build_policy,
    make_backend,
    make_env,
    make_tasks,
    parse_policy_spec,
    record_key,
    run_episode,
    run_tasks,
)
from evaluate.scenarios import SCENARIOS, get_scenario

__all__ = ["build_board", "default_policies", "main"]

DEFAULT_EPISODES = 16
QUICK_STEPS = {"nmpc_gym/Arm-v0": 200, "nmpc_gym/Crane-v0": 300,
               "nmpc_gym/MobileRobot-v0": 300}
PLOTS = {"nmpc_gym/Arm-v0": plots.plot_arm, "nmpc_gym/Crane-v0": plots.plot_crane,
         "nmpc_gym/MobileRobot-v0": plots.plot_mobile_robot}
METHOD = (
    "Every agent runs the same seeded episodes (episode i: env.reset(seed=seed + i)). "
    "Tracking RMSE: RMS over an episode of the Euclidean norm of info['tracking_error'] "
    "(rad for the arm, m for the crane's load and the robot); the table gives its "
    "interquartile mean (IQM) and mean over episodes with 95 % percentile confidence "
    "intervals from a stratified bootstrap (resampling episodes within each training "
    "seed). Ranked by terminations, then tracking-RMSE IQM. Controllers keep their "
    "nominal models in every scenario; RL agents were trained on the default plant. "
    "Input saturation: steps with an action component at the bound; state limit: arm "
    "joint speed > 7 rad/s, crane pushing-rope margin (L1^2+L2^2)/l^2 >= 0.98, robot "
    "position error > 0.5 m. Solve times: per-step NMPC solve (p50 averaged over "
    "episodes, worst p99 and max); deadline misses: solves longer than the sample time "
    "(timings depend on the machine and its load)."
)


def _kind(spec: str) -> str:
    kind = parse_policy_spec(spec).kind
    if kind in RL_ALGOS:
        return "rl"
    if kind.startswith("nmpc"):
        return "nmpc"
    return "classical" if kind == "baseline" else "reference"


def default_policies(env_ids: Sequence[str]) -> list[str]:
    """nmpc, nmpc-cg, baseline, the RL algorithms shipped for every env, random, zero."""
    rl = [a for a in RL_ALGOS
          if all((AGENTS_ZOO / a / e.split("/")[-1] / "model.zip").is_file() for e in env_ids)]
    missing = sorted(set(RL_ALGOS) - set(rl))
    if missing:
        print(f"note: no shipped agents for {missing} on every env; left out", file=sys.stderr)
    return ["nmpc", "nmpc-cg", "baseline", *rl, "random", "zero"]


def _versions() -> dict[str, str]:
    import scipy
    import stable_baselines3
    import torch

    return {"nmpc_gym": nmpc_gym.__version__, "python": platform.python_version(),
            "numpy": np.__version__, "scipy": scipy.__version__,
            "gymnasium": gym.__version__, "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__}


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
        env_name = {"nmpc_gym/Arm-v0": "ArmEnv", "nmpc_gym/Crane-v0": "CraneEnv",
                    "nmpc_gym/MobileRobot-v0": "MobileRobotEnv"}[env_id]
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
                    "state_constraint": STATE_CONSTRAINTS[env_name][2],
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
        fig = PLOTS[env_id](t["time"], t["state"], t["reference"], t["input"],
                            t["tracking_error"], env.unwrapped.reference_columns,
                            title=f"{env_id}: {parse_policy_spec(policy).label(env_id)}, "
                                  f"default scenario, seed {seed}, RMS error "
                                  f"{ep['rms_error']:.3g}")
        return report.figure_png(fig, dpi=90)
    finally:
        env.close()


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m evaluate.leaderboard",
                                description="Evaluate every policy and write the leaderboard.")
    p.add_argument("--episodes", type=int, default=None,
                   help=f"episodes per env, scenario and policy (default {DEFAULT_EPISODES})")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument("--out", type=Path, default=None, help="output dir (default reports)")
    p.add_argument("--env", action="append", default=None,
                   help="env id or short name (repeatable; default: all)")
    p.add_argument("--scenario", action="append", default=None)
    p.add_argument("--policy", action="append", default=None)
    p.add_argument("--results", type=Path, default=None,
                   help="episode results (JSON lines, resumable); default "
                        "runs/leaderboard.jsonl for --out reports, else <out>/leaderboard.jsonl")
    p.add_argument("--fresh", action="store_true",
                   help="discard the results file first (e.g. after changing a policy)")
    p.add_argument("--bootstrap-reps", type=int, default=None)
    p.add_argument("--quick", action="store_true", help="CI smoke run (see the docstring)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    args = p.parse_args(argv)
    from train.rl import resolve_env_id

    try:
        args.env = [resolve_env_id(e) for e in args.env] if args.env else None
        for s in args.scenario or []:
            get_scenario(s)
        for s in args.policy or []:
            parse_policy_spec(s)
    except ValueError as exc:
        p.error(str(exc))
    if args.quick:
        args.episodes = args.episodes or 2
        args.scenario = args.scenario or ["default", "mismatch"]
        args.out = args.out or Path("out/leaderboard_quick")
        args.bootstrap_reps = args.bootstrap_reps or 500
    args.episodes = args.episodes or DEFAULT_EPISODES
    args.scenario = args.scenario or list(SCENARIOS)
    if args.out is None:
        args.out = Path("reports")
        args.results = args.results or Path("runs/leaderboard.jsonl")
    args.results = args.results or args.out / "leaderboard.jsonl"
    args.bootstrap_reps = args.bootstrap_reps or 2000
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run everything; returns the leaderboard dict (also written to ``--out``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    start = time.perf_counter()
    env_ids = args.env or list(nmpc_gym.ENV_IDS)
    policies = args.policy or default_policies(env_ids)
    max_steps = QUICK_STEPS if args.quick else None
    tasks = make_tasks(env_ids, args.scenario, policies, args.episodes, args.seed, max_steps)
    results_file: Path = args.results
    if args.fresh and results_file.is_file():
        results_file.unlink()
    done_before = {record_key(r) for r in ResultsFile(results_file).load(lambda msg: None)}
    reused = sum(t.key in done_before for t in tasks)
    try:
        records = run_tasks(tasks, results_file, make_backend(args.backend, args.workers),
                            progress=args.progress)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    entries = build_board(records, env_ids, args.scenario, policies, args.bootstrap_reps)

    # ---- figures
    images: dict[str, bytes] = {}
    figures: list[dict[str, str]] = []

    def add(name: str, title: str, png: bytes) -> None:
        path = f"figures/{name}.png"
        images[path] = png
        figures.append({"path": path, "title": title})

    if "default" in args.scenario:
        add("scenario_gap", "Tracking error per agent and scenario",
            report.figure_png(report.plot_scenario_gap(
                entries, env_ids, args.scenario,
                [p for p in policies if p not in ("random", "zero")]), dpi=90))
    for env_id in env_ids:
        short = env_id.split("/")[-1].split("-")[0].lower()
        steps = None if max_steps is None else max_steps[env_id]
        default = [e for e in entries if e["env"] == env_id and e["scenario"] == "default"]
        shown = [p for p in ("nmpc",) if p in policies]
        rl = sorted((e for e in default if e["kind"] == "rl"), key=lambda e: e["rank"])
        if rl:
            shown.append(rl[0]["agent"])
        for pol in shown:
            spec = parse_policy_spec(pol)
            label = spec.label(env_id)
            add(f"{short}_{spec.kind}" + ("_user" if spec.path else ""),
                f"{env_id}: {label} (default scenario, seed {args.seed})",
                _episode_figure(env_id, pol, args.seed, steps))
    curves, agents = _learning_curves(policies, env_ids)
    if curves:
        add("learning_curves", "RL learning curves", report.figure_png(
            report.plot_learning_curves(curves), dpi=90))
    hist: dict[str, dict[str, list[int]]] = {}
    deadlines: dict[str, float] = {}
    for env_id in env_ids:
        for pol in policies:
            merged = [e["solver"] for e in entries
                      if e["env"] == env_id and e["agent"] == pol and e["solver"]]
            if merged:
                hist.setdefault(env_id, {})[parse_policy_spec(pol).label(env_id)] = list(
                    np.sum([s["histogram"] for s in merged], axis=0))
                deadlines[env_id] = merged[0]["deadline_s"]
    if hist:
        add("solver_times", "NMPC solve times", report.figure_png(
            report.plot_solver_times(hist, deadlines), dpi=90))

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
            "results_file": results_file.as_posix(),
            "episodes_total": len(tasks),
            "episodes_reused": reused,
            "workers": args.workers,
            "backend": args.backend,
        },
        "method": METHOD,
        "envs": env_ids,
        "scenarios": list(args.scenario),
        "scenario_descriptions": {s: get_scenario(s).description for s in args.scenario},
        "entries": entries,
        "figures": figures,
        "agents": agents,
        "learning_curves": curves,
    }
    from evaluate.run import jsonable

    board = jsonable(board)
    paths = report.write_reports(board, images, args.out)
    print(report.render_markdown(board).split("## Figures")[0])
    print(json.dumps({k: str(v) for k, v in paths.items()}), flush=True)
    return board


if __name__ == "__main__":
    main()

"""Robustness sweeps: tracking-RMSE IQM against the size of a model error, one curve per
agent, with 95 % bootstrap confidence bands.

    nmpc-gym robustness [--sweep load --sweep m2 --sweep friction --sweep noise]
        [--env ID ...] [--policy nmpc --policy nmpc-adaptive --policy baseline ...]
        [--episodes 8] [--seed 0] [--workers 2] [--backend local|ray] [--batch-envs 16]
        [--results runs/robustness.jsonl] [--out reports] [--fresh] [--quick]

Each sweep (:func:`nmpc_gym.evaluation.scenarios.sweeps`: those every plant gets and
those the plants declare) varies one thing of the plant on top of the env defaults
(friction, input disturbance and noise on): the friction levels x0.5-x2 and the
measurement noise x1-x5 of every plant, and the declared ones (the crane's load mass
0.05-0.2 kg, the arm's ``m2`` from -30 % to +50 %, a user plant's), on every env it
applies to (default envs: the shipped ones, ``nmpc_gym.ENV_IDS``; a user plant's with
``--import MODULE --env ID``). The controllers keep their nominal
models (:mod:`nmpc_gym.evaluation.scenarios`), the RL agents were trained on the default plant.
Every point runs the same seeded episodes (``seed + i``) for every agent, through the
same code as the leaderboard (:func:`nmpc_gym.evaluation.run.make_tasks`, resumable JSON lines in
``--results``; ``--fresh`` discards them). An NMPC policy's episodes of one point run
together in one vector env with batched predicts (``--batch-envs``, as in
:mod:`nmpc_gym.evaluation.run`: the same records).

Default agents: NMPC + EKF (the paper's), NMPC + adaptive EKF, the plant's classical
baseline and the shipped ``ppo-residual`` agent (the best RL agent of every env on the
shipped leaderboard), where each exists.

Writes ``<out>/robustness.json`` (every point: IQM and CI, completed episodes,
terminations; per point whether an NMPC + EKF variant is first or within the CI of the
best agent with no termination), ``<out>/robustness.md`` (the same as tables) and
``<out>/figures/robustness.png``. ``--quick``: 2 episodes cut to 100 samples, the
end points of each grid (a smoke run).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import nmpc_gym
from nmpc_gym.cli import float_range, int_range
from nmpc_gym.envs.registry import import_modules, plant_of, resolve_env_id
from nmpc_gym.evaluation import scenarios
from nmpc_gym.evaluation.board_text import MIX_AGENTS
from nmpc_gym.evaluation.metrics import aggregate
from nmpc_gym.evaluation.policies import parse_policy_spec, policy_kinds_help, policy_unavailable
from nmpc_gym.evaluation.records import ResultsFile
from nmpc_gym.evaluation.run import DEFAULT_BATCH_ENVS, make_tasks, run_tasks
from nmpc_gym.evaluation.scenarios import sweep_applies, sweep_scenario
from nmpc_gym.jobs import check_writable_dir, make_backend

__all__ = ["DEFAULT_POLICIES", "build_points", "check_points", "main"]

DEFAULT_POLICIES = ("nmpc", "nmpc-adaptive", "baseline", "ppo-residual")
#: The policies a sweep runs beside :data:`DEFAULT_POLICIES` (where they are available):
#: the mixes of NMPC and learning on the unmodelled effect's sweep.
SWEEP_POLICIES = {"unmodelled": ("nmpc-learned", "nmpc-learned-nf", "nmpc-tuned",
                                 "nmpc-residual", "nmpc-distilled")}
QUICK_STEPS = 100


def _policies_for(env_id: str, policies: Sequence[str], zoo: str | None) -> list[str]:
    from nmpc_gym.evaluation.policies import agent_runs

    out = []
    for p in policies:
        spec = parse_policy_spec(p)
        if policy_unavailable(spec, plant_of(env_id), zoo) is not None:
            continue
        if spec.is_shipped and not agent_runs(spec, env_id, zoo):
            continue
        out.append(p)
    return out


def _grid(name: str, quick: bool) -> tuple[float, ...]:
    values = scenarios.sweep(name).values
    return (values[0], values[-1]) if quick else values


def build_points(records: Sequence[dict[str, Any]], plan: dict[str, dict[str, list]]
                 ) -> list[dict[str, Any]]:
    """One entry per (env, sweep, value, agent) of ``plan`` (``env -> sweep -> [values,
    agents]``) with the aggregates of its records."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["env_id"], r["scenario"], r["agent"]), []).append(r)
    points = []
    for env_id, sweeps in plan.items():
        for sweep, (values, agents) in sweeps.items():
            for value in values:
                scenario = sweep_scenario(sweep, value).name
                for agent in agents:
                    recs = groups.get((env_id, scenario, agent))
                    if not recs:
                        continue
                    agg = aggregate(recs)
                    points.append({
                        "env": env_id, "sweep": sweep, "value": float(value),
                        "scenario": scenario, "agent": agent,
                        "label": parse_policy_spec(agent).label(plant_of(env_id).name),
                        # the plain NMPC + EKF variants (not the mixes with learning)
                        "nmpc": parse_policy_spec(agent).kind.startswith("nmpc")
                        and agent not in MIX_AGENTS,
                        "tracking_rmse_iqm": agg["tracking_rmse_iqm"],
                        "tracking_rmse_iqm_ci": agg["tracking_rmse_iqm_ci"],
                        "episodes": agg["episodes"], "completed": agg["completed"],
                        "terminations": agg["terminations"],
                        "termination_reasons": agg["termination_reasons"],
                        "training_seeds": agg["training_seeds"],
                    })
    return points


def check_points(points: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (env, sweep, value): the best agent (fewest terminations, then lowest IQM) and
    whether an NMPC + EKF variant with no termination is first or has its IQM within the
    best agent's confidence interval."""
    by_point: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for p in points:
        by_point.setdefault((p["env"], p["sweep"], p["value"]), []).append(p)
    checks = []
    for (env_id, sweep, value), ps in by_point.items():
        ranked = sorted(ps, key=lambda p: (p["terminations"], p["tracking_rmse_iqm"]))
        best = ranked[0]
        nmpcs = [p for p in ps if p["nmpc"] and p["terminations"] == 0]
        ok = any(p is best or p["tracking_rmse_iqm"] <= best["tracking_rmse_iqm_ci"][1]
                 for p in nmpcs)
        best_nmpc = min(nmpcs, key=lambda p: p["tracking_rmse_iqm"]) if nmpcs else None
        checks.append({
            "env": env_id, "sweep": sweep, "value": value, "best_agent": best["agent"],
            "best_iqm": best["tracking_rmse_iqm"],
            "best_nmpc_agent": None if best_nmpc is None else best_nmpc["agent"],
            "best_nmpc_iqm": None if best_nmpc is None else best_nmpc["tracking_rmse_iqm"],
            "nmpc_first_or_within_ci": bool(ok),
            "nmpc_terminations": int(sum(p["terminations"] for p in ps if p["nmpc"])),
        })
    return checks


def _figure(points: Sequence[dict[str, Any]], plan: dict[str, dict[str, list]]) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(e, s) for e, sweeps in plan.items() for s in sweeps]
    ncols = min(4, max(1, len(panels)))
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.3 * nrows),
                             squeeze=False, constrained_layout=True)
    colours: dict[str, Any] = {}
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (env_id, name) in zip(axes.flat, panels):
        unit = plant_of(env_id).tracked.units[0]
        for agent in plan[env_id][name][1]:
            ps = sorted((p for p in points if p["env"] == env_id and p["sweep"] == name
                         and p["agent"] == agent), key=lambda p: p["value"])
            if not ps:
                continue
            c = colours.setdefault(agent, cycle[len(colours) % len(cycle)])
            x = [p["value"] for p in ps]
            y = [p["tracking_rmse_iqm"] for p in ps]
            lo = [p["tracking_rmse_iqm_ci"][0] for p in ps]
            hi = [p["tracking_rmse_iqm_ci"][1] for p in ps]
            ax.plot(x, y, "o-", color=c, label=ps[0]["label"], ms=3)
            ax.fill_between(x, lo, hi, color=c, alpha=0.2, lw=0)
            for p in ps:
                if p["terminations"]:
                    ax.plot(p["value"], p["tracking_rmse_iqm"], "x", color=c, ms=8)
        ax.axvline(scenarios.sweep(name).nominal, color="0.6", lw=0.8, ls=":")
        ax.set_yscale("log")
        ax.set_xlabel(scenarios.sweep(name).label)
        ax.set_ylabel(f"tracking RMSE IQM [{unit}]")
        ax.set_title(env_id.split("/")[-1], fontsize=10)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    handles, labels = [], []
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncols=min(4, len(labels)),
               fontsize=8)
    fig.suptitle("Robustness: tracking RMSE IQM (95 % CI) against the model error; "
                 "x: a termination", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _markdown(points: Sequence[dict[str, Any]], checks: Sequence[dict[str, Any]],
              meta: dict[str, Any]) -> str:
    lines = ["# Robustness sweeps", "",
             f"{meta['episodes']} seeded episodes per point and agent (seeds "
             f"{meta['seed']}..{meta['seed'] + meta['episodes'] - 1}); tracking-RMSE IQM "
             "with its 95 % stratified-bootstrap CI; `n/N`: completed episodes. Command: "
             f"`{meta['command']}`.", ""]
    ok = sum(c["nmpc_first_or_within_ci"] for c in checks)
    lines.append(f"An NMPC + EKF variant is first, or within the CI of the best agent with "
                 f"no termination, at {ok} of {len(checks)} points.")
    lines.append("")
    keys = sorted({(p["env"], p["sweep"]) for p in points})
    for env_id, name in keys:
        ps = [p for p in points if p["env"] == env_id and p["sweep"] == name]
        values = sorted({p["value"] for p in ps})
        agents = list(dict.fromkeys(p["agent"] for p in ps))
        unit = plant_of(env_id).tracked.units[0]
        lines += [f"## {env_id}: {scenarios.sweep(name).label}", "",
                  "| agent | " + " | ".join(f"{v:g}" for v in values) + " |",
                  "|---|" + "---|" * len(values)]
        for agent in agents:
            cells = []
            for v in values:
                p = next((q for q in ps if q["agent"] == agent and q["value"] == v), None)
                cells.append("" if p is None else
                             f"{p['tracking_rmse_iqm']:.3g} [{p['tracking_rmse_iqm_ci'][0]:.2g}, "
                             f"{p['tracking_rmse_iqm_ci'][1]:.2g}] {p['completed']}/"
                             f"{p['episodes']}")
            lines.append(f"| {agent} | " + " | ".join(cells) + " |")
        first = []
        for v in values:
            c = next(c for c in checks if c["env"] == env_id and c["sweep"] == name
                     and c["value"] == v)
            first.append("yes" if c["nmpc_first_or_within_ci"] else f"no ({c['best_agent']})")
        lines.append("| NMPC first or within CI | " + " | ".join(first) + " |")
        lines += ["", f"(RMSE in {unit})", ""]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nmpc-gym robustness",
        description="Tracking-RMSE IQM of NMPC, baselines and RL against the size of a "
                    "model error (robustness sweeps).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--sweep", action="append",
                   help="sweep (repeatable; default: all): friction, noise and those the "
                        "plants declare (load, m2, a user plant's)")
    p.add_argument("--env", action="append", help="env id or short name (repeatable; "
                   "default: the shipped envs)")
    p.add_argument("--policy", action="append",
                   help=f"policy spec (repeatable; default: {', '.join(DEFAULT_POLICIES)} "
                        f"where they exist): {policy_kinds_help()}")
    p.add_argument("--import", dest="imports", action="append", default=[],
                   metavar="MODULE", help="import MODULE first (a user plant)")
    p.add_argument("--episodes", type=int, default=8, help="episodes per point and agent")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--zoo", default=None, help="zoo of the shipped agents (default "
                   "agents_zoo/)")
    p.add_argument("--results", default="runs/robustness.jsonl",
                   help="resumable results file (JSON lines)")
    p.add_argument("--out", default="reports", help="report folder")
    p.add_argument("--fresh", action="store_true", help="discard --results first")
    p.add_argument("--episode-timeout", type=float_range(0.0, low_open=True), default=None,
                   metavar="SECONDS", help="stop an episode that runs longer than this "
                   "(reported as failed, not recorded; the run ends with an error naming it)")
    p.add_argument("--quick", action="store_true",
                   help=f"2 episodes of {QUICK_STEPS} samples, grid end points only")
    p.add_argument("--batch-envs", type=int_range(1), default=DEFAULT_BATCH_ENVS,
                   metavar="N",
                   help="run up to N episodes of an NMPC policy at one point that differ "
                        "only in their seeds together in one vector env with batched "
                        "predicts (the same records; 1: one episode at a time)")
    return p


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = build_parser()
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.seed < 0:
        p.error(f"--seed must be >= 0, got {args.seed}")
    if args.workers < 0:
        p.error(f"--workers must be >= 0, got {args.workers}")
    if args.quick:
        args.episodes = min(args.episodes, 2)
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    import_modules(tuple(args.imports))
    try:
        envs = [resolve_env_id(e) for e in (args.env or nmpc_gym.ENV_IDS)]
        for name in args.sweep or ():
            scenarios.sweep(name)  # an unknown name is an error naming the known ones
    except ValueError as exc:
        raise SystemExit(f"error: {exc}") from None
    names = args.sweep or list(scenarios.sweeps())
    policies = args.policy or list(DEFAULT_POLICIES)
    plan: dict[str, dict[str, list]] = {}
    tasks = []
    steps = QUICK_STEPS if args.quick else None
    try:
        for env_id in envs:
            agents = _policies_for(env_id, policies, args.zoo) if not args.policy else policies
            for name in names:
                if not sweep_applies(name, env_id):
                    continue
                values = _grid(name, args.quick)
                extra = [] if args.policy else _policies_for(
                    env_id, SWEEP_POLICIES.get(name, ()), args.zoo)
                plan.setdefault(env_id, {})[name] = [list(values), [*agents, *extra]]
                tasks += make_tasks([env_id], [sweep_scenario(name, v).name for v in values],
                                    [*agents, *extra], args.episodes, args.seed, steps,
                                    tuple(args.imports), args.zoo)
        if not tasks:
            raise ValueError(f"no sweep of {names} applies to the envs {envs}")
        check_writable_dir(args.out, "the report folder (--out)")
        results = ResultsFile(args.results)
        with results.locked():
            if args.fresh and results.path.is_file():
                results.path.unlink()
        records = run_tasks(tasks, results, make_backend(args.backend, args.workers),
                            progress=sys.stderr.isatty(), episode_timeout=args.episode_timeout,
                            batch_envs=args.batch_envs)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        raise SystemExit(f"error: {exc}") from None
    points = build_points(records, plan)
    checks = check_points(points)
    meta = {
        "command": "nmpc-gym robustness " + " ".join(
            argv if argv is not None else sys.argv[1:]),
        "episodes": args.episodes, "seed": args.seed, "quick": args.quick,
        "max_episode_steps": steps, "machine": f"{platform.machine()}, "
        f"{platform.python_version()}", "time": _dt.datetime.now(_dt.UTC)
        .isoformat(timespec="seconds"),
        "sweeps": {s: list(scenarios.sweep(s).values) for s in names},
    }
    report = {"schema": 1, "meta": meta, "points": points, "checks": checks}
    out = Path(args.out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "robustness.md").write_text(_markdown(points, checks, meta))
    (out / "figures" / "robustness.png").write_bytes(_figure(points, plan))
    ok = sum(c["nmpc_first_or_within_ci"] for c in checks)
    print(f"robustness: {len(points)} points of {len(checks)} (env, sweep, value); an NMPC "
          f"variant first or within the best's CI at {ok}; wrote {out}/robustness.md, "
          f"{out}/robustness.json, {out}/figures/robustness.png")
    return report


if __name__ == "__main__":
    main()

"""The leaderboard's figures: an episode of NMPC + EKF and of the best RL agent per env,
the tracking error per scenario, the RL learning curves (band over training seeds) and
the NMPC solve-time histograms.

Part of ``nmpc-gym leaderboard`` (:mod:`nmpc_gym.evaluation.leaderboard`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.envs.registry import env_slug, plant_of
from nmpc_gym.evaluation import plots, report
from nmpc_gym.evaluation.board_text import _run_details
from nmpc_gym.evaluation.episodes import make_env, run_episode
from nmpc_gym.evaluation.policies import agent_runs, build_policy, parse_policy_spec

if TYPE_CHECKING:
    from nmpc_gym.evaluation.leaderboard import _Plan

__all__ = ["CURVE_POINTS", "learning_curve_band"]

#: Points of the common timestep grid of the learning curves.
CURVE_POINTS = 60


def learning_curve_band(curves: Sequence[tuple[np.ndarray, np.ndarray]],
                        points: int = CURVE_POINTS) -> dict[str, list[float]]:
    """Mean, min and max over training seeds of their learning curves (``(timesteps,
    mean eval return)`` each), linearly interpolated onto a common grid of ``points``
    timesteps from the latest first to the earliest last evaluation of the seeds (the
    range every seed covers; log-spaced when it spans more than a decade). A seed's own
    points are not extrapolated."""
    curves = [(np.asarray(t, dtype=float), np.asarray(v, dtype=float))
              for t, v in curves if len(t)]
    if not curves:
        return {"timesteps": [], "mean": [], "min": [], "max": []}
    lo = max(float(t[0]) for t, _ in curves)
    hi = min(float(t[-1]) for t, _ in curves)
    if hi <= lo:  # one evaluation each, or no overlap: the seeds' last values
        grid = np.array([hi])
        vals = np.array([[v[-1]] for _, v in curves])
    else:
        grid = (np.geomspace(lo, hi, points) if lo > 0 and hi / lo > 10
                else np.linspace(lo, hi, points))
        vals = np.array([np.interp(grid, t, v) for t, v in curves])
    return {"timesteps": [float(x) for x in grid], "mean": list(map(float, vals.mean(0))),
            "min": list(map(float, vals.min(0))), "max": list(map(float, vals.max(0)))}


def _npz_curve(folder: Path) -> tuple[np.ndarray, np.ndarray] | None:
    npz = folder / "evaluations.npz"
    if not npz.is_file():
        return None
    data = np.load(npz)
    return np.asarray(data["timesteps"]), np.asarray(data["results"]).mean(axis=1)


def _run_curve(run: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """The learning curve of an :class:`nmpc_gym.evaluation.policies.AgentRun` (``None``: none), its
    returns per sample of dt: an env step of an agent with ``control_steps`` n reports
    the mean reward of its n samples, so its returns are multiplied by n."""
    if run.zoo_run is not None:
        from nmpc_gym.agents.store import learning_curve

        try:
            curve = learning_curve(run.zoo_run)
        except (FileNotFoundError, OSError, KeyError, ValueError):
            return None
    else:
        curve = _npz_curve(run.folder)
    if curve is None or not len(curve[0]):
        return None
    n = int(dict(run.env_kwargs).get("control_steps", 1))
    return np.asarray(curve[0]), n * np.asarray(curve[1], dtype=float)


def _learning_curves(per_env: dict[str, list[str]], zoo: Path | None
                     ) -> tuple[dict[str, dict[str, dict[str, Any]]], list[dict[str, str]]]:
    """Learning curves (band over training seeds) and descriptions of the RL agents."""
    curves: dict[str, dict[str, dict[str, Any]]] = {}
    agents = []
    for env_id, policies in per_env.items():
        for spec_str in policies:
            spec = parse_policy_spec(spec_str)
            if not spec.is_rl:
                continue
            try:
                runs = agent_runs(spec, env_id, zoo)
            except (FileNotFoundError, RuntimeError):
                continue
            if not runs:
                continue
            agents.append({"agent": spec_str, "env": env_id,
                           "details": _run_details(spec_str, runs)})
            own = [(r.train_seed, c) for r in runs if (c := _run_curve(r)) is not None]
            if not own:
                continue
            band = learning_curve_band([c for _, c in own])
            band["seeds"] = [s for s, _ in own]
            band["runs"] = [{"seed": s, "timesteps": [float(x) for x in c[0]],
                             "mean": [float(x) for x in c[1]]} for s, c in own]
            curves.setdefault(env_id, {})[spec_str] = band
    return curves, agents


def _episode_figure(env_id: str, policy: str, seed: int, max_steps: int | None,
                    zoo: Path | None = None) -> tuple[bytes, int | None]:
    """A paper-style figure of one episode of ``policy`` (default scenario; a learned
    policy with its lowest training seed, in its own env interface) and that seed."""
    spec = parse_policy_spec(policy)
    run = agent_runs(spec, env_id, zoo)[0] if spec.is_rl else None
    env = make_env(env_id, "default", max_steps, None if run is None else dict(run.env_kwargs))
    try:
        pol, train_seed = build_policy(spec, env, env_id, run, zoo)
        ep = run_episode(env, pol, seed, record_trajectory=True)
        t = ep["trajectory"]
        plant = env.unwrapped.plant_spec
        label = spec.label(plant.name)
        trained = "" if train_seed is None else f" (training seed {train_seed})"
        fig = plots.plot_episode(
            plant, t["time"], t["state"], t["reference"], t["input"], t["tracking_error"],
            env.unwrapped.reference_columns,
            title=f"{env_id}: {label}{trained}, default scenario, seed {seed}, RMS error "
                  f"{ep['rms_error']:.3g} {plant.tracked.units[0]}")
        return report.figure_png(fig, dpi=90), train_seed
    finally:
        env.close()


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
                         seed: int, zoo: Path | None) -> None:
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
            png, train_seed = _episode_figure(env_id, pol, seed, steps, zoo)
            trained = "" if train_seed is None else f", training seed {train_seed}"
            out.add(f"{short}_{spec.agent.replace('-', '_')}" + ("_user" if spec.path else ""),
                    f"{env_id}: {label} (default scenario, seed {seed}{trained})", png)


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


def _add_mixed_figures(out: _Figures, args: argparse.Namespace, plan: _Plan,
                       entries: Sequence[dict[str, Any]]) -> None:
    """The mixes' figures (:mod:`nmpc_gym.evaluation.mixed_figures`): data efficiency on
    the ``unmodelled`` scenario, RMSE against compute per step on the ``default`` one
    (not with ``--quick``: it times an episode of every policy)."""
    from nmpc_gym.evaluation import mixed_figures as mixed

    pairs = [(env_id, a) for env_id in plan.env_ids for a in plan.per_env[env_id]
             if a not in ("random", "zero")]
    if "unmodelled" in args.scenario:
        steps = {(env_id, a): mixed.data_steps(a, env_id, args.zoo) for env_id, a in pairs}
        out.add("data_efficiency", "Data efficiency: tracking error on the unmodelled scenario "
                "against the env steps each learned part used",
                report.figure_png(mixed.plot_data_efficiency(entries, plan.env_ids, steps),
                                  dpi=90))
    if "default" in args.scenario and not getattr(args, "quick", False):
        compute = {(env_id, a): mixed.compute_per_step(env_id, a, args.seed, zoo=args.zoo)
                   for env_id, a in pairs}
        out.add("compute", "Tracking error against compute per step (default scenario)",
                report.figure_png(mixed.plot_compute(entries, plan.env_ids, compute), dpi=90))


def _draw_figures(args: argparse.Namespace, plan: _Plan, entries: Sequence[dict[str, Any]]
                  ) -> tuple[_Figures, dict[str, Any], list[dict[str, str]]]:
    """All figures, the RL learning curves and the RL agents' descriptions."""
    out = _Figures()
    if "default" in args.scenario:
        out.add("scenario_gap", "Tracking error per agent and scenario",
                report.figure_png(report.plot_scenario_gap(
                    entries, plan.env_ids, args.scenario,
                    [p for p in plan.policies if p not in ("random", "zero")]), dpi=90))
    _add_mixed_figures(out, args, plan, entries)
    _add_episode_figures(out, plan, entries, args.seed, args.zoo)
    curves, agents = _learning_curves(plan.per_env, args.zoo)
    if curves:
        out.add("learning_curves", "RL learning curves (band: min-max over training seeds)",
                report.figure_png(report.plot_learning_curves(curves), dpi=90))
    hist, deadlines = _solver_histograms(plan.env_ids, plan.policies, entries)
    if hist:
        out.add("solver_times", "NMPC solve times", report.figure_png(
            report.plot_solver_times(hist, deadlines), dpi=90))
    return out, curves, agents

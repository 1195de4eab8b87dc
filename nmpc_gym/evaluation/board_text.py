"""The leaderboard's prose: the method text, the gap of the best RL agent to NMPC + EKF
per cell and the findings generated from it, and the RL agents' descriptions (budget,
training seeds, env interface, where their hyperparameters are saved).

Part of ``nmpc-gym leaderboard`` (:mod:`nmpc_gym.evaluation.leaderboard`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.envs.registry import plant_of, short_name
from nmpc_gym.evaluation.policies import parse_policy_spec

__all__ = ["ADAPTIVE", "METHOD", "MIX_AGENTS", "NMPC", "ZERO", "gap_summary", "method_text",
           "mix_summary"]

#: The reference policies of the normalised score.
ZERO, NMPC = "zero", "nmpc"
#: The reference of the mixes of NMPC and learning, and the mixes (docs/mixed.md).
ADAPTIVE = "nmpc-adaptive"
MIX_AGENTS = ("nmpc-learned", "nmpc-learned-nf", "nmpc-tuned", "nmpc-residual",
              "nmpc-distilled")
METHOD = (
    "Every agent runs the same seeded episodes (episode i: env.reset(seed=seed + i)); an "
    "RL agent runs them with each of its training seeds. Tracking RMSE: RMS over an "
    "episode's samples of dt of the Euclidean norm of info['tracking_error'] (in the unit "
    "of the plant's tracked outputs; an agent that holds its action for several samples, "
    "control_steps > 1, is measured on every sample, the same time grid as the NMPC). Per "
    "env, scenario and agent the episodes' RMSE form a matrix of training seeds x episodes "
    "(one row for a policy that is not learned); the tables give its interquartile mean "
    "(IQM, rliable's aggregate_iqm) and mean with 95 % percentile confidence intervals "
    "from rliable's stratified bootstrap (get_interval_estimates with task_bootstrap=True: "
    "episodes resampled, and training seeds within each). Normalised score per env and "
    "scenario: log(RMSE_zero / RMSE_agent) / log(RMSE_zero / RMSE_NMPC) with the RMSE IQMs "
    "of the agent, the zero policy and NMPC+EKF (Gauss-Newton): 0 = no better than doing "
    "nothing, 1 = NMPC+EKF, above 1 better than it, below 0 worse than doing nothing; on a "
    "log scale because the errors span decades (its interval maps the agent's RMSE "
    "interval, the two references held fixed). Completed: episodes that reached the time "
    "limit, of all the agent's episodes. Ranked by terminations, then tracking-RMSE IQM. "
    "Controllers keep their nominal models in every scenario; RL agents were trained on "
    "the default plant, each with its own env interface (observation, action, "
    "control_steps) and meets the scenario's plant. "
    "Input saturation: samples with a physical input at its bound; state limit: the "
    "plant's state constraint ({constraints}). Solve times: per-step NMPC solve (p50 "
    "averaged over episodes, worst p99 and max); deadline misses: solves longer than the "
    "control period (timings depend on the machine and its load)."
)


def method_text(env_ids: Sequence[str]) -> str:
    """:data:`METHOD` with the state constraint of each env's plant."""
    parts = []
    for env_id in env_ids:
        spec = plant_of(env_id)
        desc = spec.report.description if spec.report.has_constraint else "none"
        parts.append(f"{short_name(env_id)}: {desc}")
    return METHOD.format(constraints="; ".join(parts))


def _run_details(spec_str: str, runs: Sequence[Any]) -> str:
    cfgs = [dict(r.config) for r in runs]
    spec = parse_policy_spec(spec_str)
    budget = sorted({int(c["n_timesteps"]) for c in cfgs if c.get("n_timesteps")})
    if not budget and runs and runs[0].zoo_run is not None:
        budget = sorted({int(r.zoo_run.n_timesteps) for r in runs})
    walls = [float(c["wall_time_s"]) for c in cfgs if c.get("wall_time_s") is not None]
    seeds = [r.train_seed for r in runs if r.train_seed is not None]
    kwargs = dict(runs[0].env_kwargs) if runs else {}
    parts = [spec.kind.upper() + (f" ({spec.variant})" if spec.variant else ""),
             (f"{'/'.join(map(str, budget))} env steps" if budget else "budget unknown"),
             f"training seeds {', '.join(map(str, seeds)) if seeds else 'unknown'}"]
    if kwargs:
        parts.append("env " + ", ".join(f"{k}={v!r}" for k, v in kwargs.items()))
    stacks = sorted({int(c.get("frame_stack") or 1) for c in cfgs})
    if stacks and stacks != [1]:
        parts.append(f"the last {'/'.join(map(str, stacks))} observations stacked")
    if walls:
        parts.append(f"{np.mean(walls):.0f} s training per seed")
    return "; ".join(parts) + _hyperparameters_note(runs)


def _hyperparameters_note(runs: Sequence[Any]) -> str:
    """Where a reader finds what the runs were trained with: each run's own saved
    hyperparameters (rl_zoo3's ``config.yml`` in its folder, always shipped with the run),
    not the hyperparameter file its command named (which may have been a local copy)."""
    files = []
    for run in runs:
        saved = Path(run.folder) / Path(run.model_file).stem / "config.yml"
        if saved.is_file():
            files.append(_display_path(saved))
    if not files:
        return ""
    shown = files[0] if len(files) == 1 else f"{files[0]} (and {len(files) - 1} more seeds)"
    return f"; hyperparameters as saved with each run: `{shown}`"


def _display_path(path: Path) -> str:
    """``path`` relative to the working directory where it lies below it, else as given."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def _is_hard(scenario: str) -> bool:
    """The scenarios the findings discuss: plant mismatch and measurement noise."""
    return scenario.startswith(("mismatch", "noise"))


def gap_summary(entries: Sequence[dict[str, Any]], env_ids: Sequence[str],
                scenarios: Sequence[str]) -> tuple[list[dict[str, Any]], list[str]]:
    """Per env and scenario with NMPC+EKF and an RL agent: the best RL agent (rank:
    terminations, then RMSE IQM), its RMSE against NMPC+EKF's and its score; and the
    findings, generated from those numbers: per env whether RL closes the gap (the best RL
    agent's RMSE IQM at or below NMPC+EKF's with every episode completed) in the default
    scenario and under the mismatch and noise scenarios."""
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for e in entries:
        by.setdefault((e["env"], e["scenario"]), []).append(e)
    gaps = []
    for env_id in env_ids:
        for scenario in scenarios:
            cell = by.get((env_id, scenario), [])
            nmpc = next((e for e in cell if e["agent"] == NMPC), None)
            rl = sorted((e for e in cell if e["kind"] == "rl"), key=lambda e: e["rank"])
            if nmpc is None or not rl:
                continue
            best = rl[0]
            ratio = best["ratio_to_nmpc"]
            gaps.append({
                "env": env_id, "scenario": scenario,
                "nmpc_rmse": nmpc["tracking_rmse"], "nmpc_rmse_ci": nmpc["tracking_rmse_ci"],
                "best_rl": best["agent"], "best_rl_label": best["label"],
                "best_rl_rmse": best["tracking_rmse"],
                "best_rl_rmse_ci": best["tracking_rmse_ci"],
                "best_rl_completed": best["completed"], "best_rl_episodes": best["episodes"],
                "ratio": ratio, "score": best["score"], "score_ci": best["score_ci"],
                "closes_gap": bool(ratio is not None and ratio <= 1.0
                                   and best["completed"] == best["episodes"]),
            })
    return gaps, _findings(gaps, env_ids)


def _num(v: Any, digits: int = 3) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{digits}g}"


def _gap_phrase(g: dict[str, Any]) -> str:
    return (f"{g['scenario']}: {g['best_rl_label']}, RMSE IQM {_num(g['best_rl_rmse'])} "
            f"({_num(g['ratio'])}x NMPC+EKF's {_num(g['nmpc_rmse'])}), score "
            f"{_num(g['score'], 2)}, completed {g['best_rl_completed']}/"
            f"{g['best_rl_episodes']}")


def _findings(gaps: Sequence[dict[str, Any]], env_ids: Sequence[str]) -> list[str]:
    """One statement per env (see :func:`gap_summary`), then one over all envs."""
    out = []
    hard_closed = hard_total = 0
    for env_id in env_ids:
        mine = [g for g in gaps if g["env"] == env_id]
        if not mine:
            continue
        name = short_name(env_id)
        hard = [g for g in mine if _is_hard(g["scenario"])]
        closed = [g for g in hard if g["closes_gap"]]
        open_ = [g for g in hard if not g["closes_gap"]]
        hard_closed += len(closed)
        hard_total += len(hard)
        default = next((g for g in mine if g["scenario"] == "default"), None)
        parts = []
        if default is not None:
            parts.append(f"in the default scenario the best RL agent "
                         f"{'matches or beats' if default['closes_gap'] else 'trails'} "
                         f"NMPC+EKF ({_gap_phrase(default)})")
        if closed:
            parts.append("RL closes the gap under " + "; ".join(_gap_phrase(g) for g in closed))
        if open_:
            parts.append("RL does not close the gap under "
                         + "; ".join(_gap_phrase(g) for g in open_))
        if not hard:
            parts.append("no mismatch or noise scenario was evaluated")
        worse = [g for g in mine if g["score"] is not None and g["score"] < 0]
        if worse:
            parts.append("the best RL agent tracks worse than the zero policy in "
                         + ", ".join(g["scenario"] for g in worse))
        out.append(f"{name}: " + "; ".join(parts) + ".")
    if hard_total:
        out.append(f"Over all envs, RL closes the gap to NMPC+EKF in {hard_closed} of "
                   f"{hard_total} mismatch and noise cells (closing: the best RL agent's "
                   "tracking-RMSE IQM at or below NMPC+EKF's, every episode completed).")
    return out


def _per_seed(records: Sequence[dict[str, Any]], env_id: str, scenario: str, agent: str
              ) -> dict[int, float]:
    """Episode seed -> RMS tracking error (the mean over training seeds of a learned
    agent's)."""
    by: dict[int, list[float]] = {}
    for r in records:
        if r["env_id"] == env_id and r["scenario"] == scenario and r["agent"] == agent:
            value = r.get("rms_error")
            # a diverged episode (no finite error) counts as worse than any finite one
            by.setdefault(int(r["seed"]), []).append(
                float(value) if value is not None and np.isfinite(value) else np.inf)
    return {k: float(np.mean(v)) for k, v in by.items()}


def _finite(x: Any) -> bool:
    return x is not None and bool(np.isfinite(x))


def mix_summary(records: Sequence[dict[str, Any]], entries: Sequence[dict[str, Any]],
                env_ids: Sequence[str], scenarios: Sequence[str]
                ) -> tuple[list[dict[str, Any]], list[str]]:
    """Per env, scenario and mix of :data:`MIX_AGENTS` on the board: its RMSE IQM against
    NMPC + adaptive EKF's (:data:`ADAPTIVE`), both intervals, and in how many episodes it
    is better (the same seeds; a learned mix's episode error averaged over its training
    seeds); and the findings: per env, the best mix on the ``unmodelled`` and ``default``
    scenarios against NMPC + adaptive EKF."""
    by = {(e["env"], e["scenario"], e["agent"]): e for e in entries}
    rows = []
    for env_id in env_ids:
        for scenario in scenarios:
            ref = by.get((env_id, scenario, ADAPTIVE))
            if ref is None:
                continue
            ref_ep = _per_seed(records, env_id, scenario, ADAPTIVE)
            for agent in MIX_AGENTS:
                e = by.get((env_id, scenario, agent))
                if e is None:
                    continue
                ep = _per_seed(records, env_id, scenario, agent)
                common = sorted(set(ep) & set(ref_ep))
                better = sum(ep[k] < ref_ep[k] for k in common)
                rows.append({
                    "env": env_id, "scenario": scenario, "agent": agent, "label": e["label"],
                    "rmse": e["tracking_rmse"], "rmse_ci": e["tracking_rmse_ci"],
                    "adaptive_rmse": ref["tracking_rmse"],
                    "adaptive_rmse_ci": ref["tracking_rmse_ci"],
                    "ratio": (e["tracking_rmse"] / ref["tracking_rmse"]
                              if _finite(e["tracking_rmse"]) and _finite(ref["tracking_rmse"])
                              and ref["tracking_rmse"] > 0 else None),
                    "better_episodes": int(better), "episodes": len(common),
                    "completed": e["completed"], "agent_episodes": e["episodes"],
                })
    findings = []
    for env_id in env_ids:
        short = short_name(env_id)
        for scenario in ("unmodelled", "default"):
            cell = [r for r in rows if r["env"] == env_id and r["scenario"] == scenario
                    and _finite(r["rmse"]) and _finite(r["adaptive_rmse"])]
            if not cell:
                continue
            best = min(cell, key=lambda r: r["rmse"])
            lo, hi = best["adaptive_rmse_ci"]
            beats = best["rmse"] < best["adaptive_rmse"] and \
                2 * best["better_episodes"] > best["episodes"]
            within = lo is not None and hi is not None and lo <= best["rmse"] <= hi
            verdict = ("beats it (IQM below, better in most episodes)" if beats
                       else "is within its interval" if within else "does not beat it")
            findings.append(
                f"{short}, {scenario}: the best mix, {best['label']}, has RMSE IQM "
                f"{_num(best['rmse'])} against NMPC+adaptive EKF's {_num(best['adaptive_rmse'])} "
                f"[{_num(lo)}, {_num(hi)}], better in {best['better_episodes']} of "
                f"{best['episodes']} episodes: it {verdict}.")
    return rows, findings

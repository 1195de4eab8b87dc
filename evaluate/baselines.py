"""Evaluate NMPC + EKF and the classical baselines on every nmpc_gym env, on the same
seeded episodes.

    python -m evaluate.baselines [--episodes 3] [--seed 0] [--out reports/baselines] [--quick]

Each registered env runs with its defaults (friction, input disturbance and measurement
noise on, random reference) and episode ``i`` starts with ``env.reset(seed=seed + i)``, so
every policy of an env sees the same plant, reference and disturbance draws. Policies:

- every env: ``nmpc-ekf``, the paper's controller (:class:`~nmpc_gym.agents.NMPCPolicy`
  with its default settings: Gauss-Newton solver, horizon 10);
- ``nmpc_gym/Arm-v0``: ``computed-torque-pd`` (:class:`ComputedTorquePD`);
- ``nmpc_gym/Crane-v0``: ``flatness-pd`` (:class:`FlatnessFeedforward`: flatness torques,
  friction feedforward, rope-length PD) and ``flatness-open-loop`` (the paper's pure
  flatness feedforward, which may terminate with the disturbance on);
- ``nmpc_gym/MobileRobot-v0``: ``kanayama`` (:class:`ReferenceFeedforward` with Kanayama's
  feedback) and ``reference-feedforward-open-loop`` (the reference's v, omega only).

Written to ``--out``:

- ``results.jsonl``: one JSON object per episode (return, termination, RMS and max
  tracking error, also per component, RMS control effort, wall time);
- ``summary.json``: per env and policy the mean and std over episodes, plus versions,
  platform, command line and date;
- ``summary.md``: the same as markdown tables (also printed to stdout);
- ``arm.png``, ``crane.png``, ``mobile_robot.png``: the first episode of each env under
  NMPC + EKF, drawn like Fig. 1, 3 and 4 of the paper (:mod:`evaluate.plots`).

The tracking error of a step is the Euclidean norm of ``info["tracking_error"]`` after the
step (rad for the arm, m for the crane's load and the robot); "RMS" is over the episode's
steps, std is the population std over episodes. ``--quick`` (CI smoke test): one episode
per policy, crane and robot episodes truncated to 300 steps. The last line printed is the
summary as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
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
from evaluate import plots
from nmpc_gym.agents import (
    ComputedTorquePD,
    FlatnessFeedforward,
    NMPCPolicy,
    ReferenceFeedforward,
)

try:
    from tqdm import tqdm
except ImportError:  # optional: fall back to one printed line per episode
    tqdm = None

QUICK_STEPS = 300


@dataclass(frozen=True)
class PolicySpec:
    """A named way to build a policy (with ``predict``) for an env."""

    name: str
    make: Callable[[gym.Env], Any]


@dataclass(frozen=True)
class EnvSpec:
    """What the program needs to know about one env: its policies (the first one, NMPC +
    EKF, is drawn in the figure), units and figure."""

    short_name: str
    error_unit: str
    effort_unit: str
    policies: tuple[PolicySpec, ...]
    plot: Callable[..., Any]
    truncate_in_quick: bool


ENVS: dict[str, EnvSpec] = {
    "nmpc_gym/Arm-v0": EnvSpec(
        "arm", "rad", "N·m",
        (
            PolicySpec("nmpc-ekf", NMPCPolicy.for_env),
            PolicySpec("computed-torque-pd", ComputedTorquePD.for_env),
        ),
        plots.plot_arm, truncate_in_quick=False,
    ),
    "nmpc_gym/Crane-v0": EnvSpec(
        "crane", "m", "N·m",
        (
            PolicySpec("nmpc-ekf", NMPCPolicy.for_env),
            PolicySpec("flatness-pd", FlatnessFeedforward.for_env),
            PolicySpec("flatness-open-loop", FlatnessFeedforward.open_loop),
        ),
        plots.plot_crane, truncate_in_quick=True,
    ),
    "nmpc_gym/MobileRobot-v0": EnvSpec(
        "mobile_robot", "m", "m/s, rad/s",
        (
            PolicySpec("nmpc-ekf", NMPCPolicy.for_env),
            PolicySpec("kanayama", ReferenceFeedforward.for_env),
            PolicySpec(
                "reference-feedforward-open-loop",
                lambda env: ReferenceFeedforward.for_env(env, feedback=False),
            ),
        ),
        plots.plot_mobile_robot, truncate_in_quick=True,
    ),
}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m evaluate.baselines",
        description="Evaluate NMPC + EKF and the classical baselines on every nmpc_gym env.",
    )
    parser.add_argument("--episodes", type=int, default=3, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    parser.add_argument("--out", type=Path, default=Path("reports/baselines"),
                        help="output directory")
    parser.add_argument("--quick", action="store_true",
                        help=f"1 episode per policy, crane/robot truncated to {QUICK_STEPS} steps")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    if args.quick:
        args.episodes = 1
    return args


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


def run_episode(env: gym.Env, policy: Any, seed: int) -> dict[str, Any]:
    """One episode; returns its trajectory (arrays) and the raw episode outcome.

    ``time``, ``state``, ``reference`` and ``tracking_error`` hold the reset sample and
    then one sample after each step; ``input`` holds the physical input of each step."""
    start_time = time.perf_counter()
    obs, info = env.reset(seed=seed)
    keys = ("time", "state", "reference", "tracking_error")
    samples: dict[str, list] = {k: [np.copy(info[k])] for k in keys}
    inputs: list[np.ndarray] = []
    episode_return, first = 0.0, True
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([first]), deterministic=True)
        first = False
        obs, reward, terminated, truncated, info = env.step(action)
        episode_return += float(reward)
        for k in keys:
            samples[k].append(np.copy(info[k]))
        inputs.append(np.copy(info["input"]))
        if terminated or truncated:
            break
    trajectory = {k: np.asarray(v, dtype=np.float64) for k, v in samples.items()}
    trajectory["input"] = np.asarray(inputs, dtype=np.float64)
    return {
        "trajectory": trajectory,
        "return": episode_return,
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "termination": info["termination"],
        "wall_time_s": time.perf_counter() - start_time,
    }


def episode_record(env_id: str, policy_name: str, seed: int, episode: dict[str, Any],
                   env: gym.Env) -> dict[str, Any]:
    """The results.jsonl row of one episode."""
    base = env.unwrapped
    traj = episode["trajectory"]
    error = traj["tracking_error"][1:]  # after each step
    norm = np.linalg.norm(error, axis=1)
    tracked = [base.reference_columns[c] for c in base.tracking_columns]
    steps = error.shape[0]
    return {
        "env_id": env_id,
        "policy": policy_name,
        "seed": seed,
        "steps": steps,
        "sim_time_s": steps * base.dt,
        "terminated": episode["terminated"],
        "truncated": episode["truncated"],
        "termination": episode["termination"],
        "return": episode["return"],
        "error_unit": ENVS[env_id].error_unit,
        "rms_error": float(np.sqrt(np.mean(norm**2))),
        "max_error": float(np.max(norm)),
        "final_error": float(norm[-1]),
        "rms_error_components": dict(zip(tracked, np.sqrt(np.mean(error**2, axis=0)))),
        "max_error_components": dict(zip(tracked, np.max(np.abs(error), axis=0))),
        "effort_rms": dict(
            zip(base.model.input_names, np.sqrt(np.mean(traj["input"] ** 2, axis=0)))
        ),
        "wall_time_s": episode["wall_time_s"],
    }


def summarize(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and std over the episodes of one env and policy."""
    returns = np.array([r["return"] for r in records])
    rms = np.array([r["rms_error"] for r in records])
    reasons: dict[str, int] = {}
    for r in records:
        if r["terminated"]:
            reasons[r["termination"]] = reasons.get(r["termination"], 0) + 1
    names = list(records[0]["effort_rms"])
    return {
        "episodes": len(records),
        "error_unit": records[0]["error_unit"],
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "rms_error_mean": float(np.mean(rms)),
        "rms_error_std": float(np.std(rms)),
        "max_error": float(max(r["max_error"] for r in records)),
        "effort_rms_mean": {n: float(np.mean([r["effort_rms"][n] for r in records]))
                            for n in names},
        "steps_mean": float(np.mean([r["steps"] for r in records])),
        "terminations": sum(reasons.values()),
        "termination_reasons": reasons,
        "wall_time_s": float(sum(r["wall_time_s"] for r in records)),
    }


def markdown(summary: dict[str, Any]) -> str:
    """The summary as one markdown table per env (the error units differ)."""
    lines = [
        "# NMPC + EKF and classical baselines",
        "",
        f"nmpc_gym {summary['versions']['nmpc_gym']}, {summary['date']}, "
        f"seeds {summary['seeds'][0]}..{summary['seeds'][-1]}"
        + (" (quick)" if summary["quick"] else ""),
        f"command: `{summary['command']}`",
        "",
        "Tracking error: Euclidean norm of the tracked-output error after each step, RMS "
        "over the episode; mean ± std over episodes (std: population).",
    ]
    for env_id, by_policy in summary["results"].items():
        spec = ENVS[env_id]
        unit = spec.error_unit
        effort_names = ", ".join(next(iter(by_policy.values()))["effort_rms_mean"])
        steps = summary["max_episode_steps"][env_id]
        lines += [
            "",
            f"## {env_id} (errors in {unit}, episodes of up to {steps} steps)",
            "",
            f"| policy | episodes | return | RMS error [{unit}] | max error [{unit}] "
            f"| effort RMS {effort_names} [{spec.effort_unit}] | terminations |",
            "|---|---:|---:|---:|---:|---:|---|",
        ]
        for name, s in by_policy.items():
            effort = ", ".join(f"{v:.3g}" for v in s["effort_rms_mean"].values())
            terms = f"{s['terminations']}/{s['episodes']}"
            if s["termination_reasons"]:
                terms += " (" + ", ".join(
                    f"{k}: {v}" for k, v in s["termination_reasons"].items()) + ")"
            lines.append(
                f"| {name} | {s['episodes']} | {s['return_mean']:.1f} ± {s['return_std']:.1f} "
                f"| {s['rms_error_mean']:.3g} ± {s['rms_error_std']:.2g} | {s['max_error']:.3g} "
                f"| {effort} | {terms} |"
            )
    return "\n".join(lines) + "\n"


class Progress:
    """A tqdm bar when tqdm is installed, else one line per finished episode (stderr)."""

    def __init__(self, total: int) -> None:
        self.total, self.done = total, 0
        self.bar = tqdm(total=total, file=sys.stderr, unit="episode") if tqdm else None

    def update(self, record: dict[str, Any]) -> None:
        self.done += 1
        end = record["termination"] if record["terminated"] else "ok"
        text = (f"{record['env_id']} {record['policy']} seed {record['seed']}: "
                f"{record['steps']} steps, RMS error {record['rms_error']:.3g} "
                f"{record['error_unit']}, {end}")
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(1)
        else:
            print(f"[{self.done}/{self.total}] {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the evaluation; returns the summary (also written and printed)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    program_start = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    missing = [env_id for env_id in nmpc_gym.ENV_IDS if env_id not in ENVS]
    if missing:
        raise SystemExit(f"no baseline for the registered envs {missing}")
    seeds = [args.seed + i for i in range(args.episodes)]
    progress = Progress(sum(len(ENVS[e].policies) for e in nmpc_gym.ENV_IDS) * len(seeds))

    # ---- run every policy on the same seeded episodes of every env
    results: dict[str, dict[str, dict[str, Any]]] = {}
    max_steps: dict[str, int] = {}
    with open(out / "results.jsonl", "w", encoding="utf-8") as jsonl:
        for env_id in nmpc_gym.ENV_IDS:
            spec = ENVS[env_id]
            make_kwargs = {"max_episode_steps": QUICK_STEPS} if (
                args.quick and spec.truncate_in_quick) else {}
            env = gym.make(env_id, **make_kwargs)
            max_steps[env_id] = int(env.spec.max_episode_steps)
            results[env_id] = {}
            for i_policy, policy_spec in enumerate(spec.policies):
                policy = policy_spec.make(env)
                records = []
                for i_seed, seed in enumerate(seeds):
                    episode = run_episode(env, policy, seed)
                    record = episode_record(env_id, policy_spec.name, seed, episode, env)
                    jsonl.write(json.dumps(jsonable(record)) + "\n")
                    jsonl.flush()
                    records.append(record)
                    progress.update(record)
                    # ---- the figure: first episode of the env's first policy (NMPC + EKF)
                    if i_policy == 0 and i_seed == 0:
                        traj = episode["trajectory"]
                        fig = spec.plot(
                            traj["time"], traj["state"], traj["reference"], traj["input"],
                            traj["tracking_error"], env.unwrapped.reference_columns,
                            title=f"{env_id}: {policy_spec.name}, seed {seed}",
                        )
                        plots.save_figure(fig, out / f"{spec.short_name}.png", dpi=110)
                results[env_id][policy_spec.name] = summarize(records)
            env.close()
    progress.close()

    # ---- summary: json, markdown, stdout
    summary = {
        "program": "evaluate.baselines",
        "versions": {
            "nmpc_gym": nmpc_gym.__version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "gymnasium": gym.__version__,
        },
        "platform": platform.platform(),
        "command": shlex.join(["python", "-m", "evaluate.baselines", *argv]),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "quick": bool(args.quick),
        "episodes_per_policy": args.episodes,
        "seeds": seeds,
        "max_episode_steps": max_steps,
        "wall_time_s": time.perf_counter() - program_start,
        "results": results,
    }
    summary = jsonable(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    table = markdown(summary)
    (out / "summary.md").write_text(table, encoding="utf-8")
    print(table)
    print(json.dumps(summary), flush=True)
    return summary


if __name__ == "__main__":
    main()

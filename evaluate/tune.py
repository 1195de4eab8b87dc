"""Reproducible tuning of the adaptive EKF's cautious start on the default scenario.

    python -m evaluate.tune [--env ID ...] [--scales 1 2 4 8] [--episodes 8]
        [--seed 1000] [--workers 2] [--out reports/tuning.json]

For each env (default: the shipped three) and each candidate ``initial_noise_scale``
``k`` (:class:`~nmpc_gym.agents.estimator_settings.EstimatorSettings`), NMPC + adaptive
EKF (the plant's :func:`~nmpc_gym.agents.estimator_settings.adaptive_settings` with that
``k``) runs ``--episodes`` seeded episodes of the **default scenario** on **training
seeds** ``seed + i`` (default from 1000: disjoint from the leaderboard's and the
robustness sweeps' seeds 0-15), and the ``k`` with the lowest tracking-RMSE IQM is
reported (ties within 2 % go to the smaller ``k``). The scenarios with mismatch and
noise are not looked at, so the leaderboard's cells that test robustness are not tuned
on. The chosen values are the ``initial_noise_scale`` of each plant's
``adaptive_estimator`` in its spec; this command reproduces the choice and writes every
candidate's IQM to ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["choose", "main", "run_candidate"]

DEFAULT_ENVS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")
TIE = 0.02


def _settings(plant: str, scale: float):
    from nmpc_gym.agents.estimator_settings import adaptive_settings

    base = adaptive_settings(plant)
    lo, hi = base.noise_bounds
    return replace(base, initial_noise_scale=scale,
                   noise_bounds=(min(lo, scale), max(hi, scale)))


def run_candidate(task: tuple[str, float, int]) -> tuple[str, float, int, float, bool]:
    """One default-scenario episode: ``(env_id, scale, seed, rms_error, terminated)``."""
    import gymnasium as gym

    import nmpc_gym  # noqa: F401  (registers the envs)
    from evaluate.episodes import run_episode
    from nmpc_gym.agents import NMPCPolicy

    env_id, scale, seed = task
    env = gym.make(env_id)
    policy = NMPCPolicy.for_env(env.unwrapped, estimator=_settings(
        env.unwrapped.plant_spec.name, scale))
    m = run_episode(env, policy, seed)
    env.close()
    return env_id, scale, seed, float(m["rms_error"]), bool(m["terminated"])


def _iqm(x: Sequence[float]) -> float:
    from evaluate.metrics import iqm

    return float(iqm(np.asarray(x, dtype=np.float64)))


def choose(results: dict[float, list[float]]) -> float:
    """The scale with the lowest IQM; within ``TIE`` of it, the smallest scale."""
    scores = {k: _iqm(v) for k, v in results.items()}
    best = min(scores.values())
    return min(k for k, s in scores.items() if s <= (1.0 + TIE) * best)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(prog="python -m evaluate.tune", description=__doc__.split(
        "\n\n")[1], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", action="append", help="env id or short name (repeatable; "
                   "default: the shipped three)")
    p.add_argument("--scales", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0],
                   help="candidate initial_noise_scale values")
    p.add_argument("--episodes", type=int, default=8, help="training episodes per candidate")
    p.add_argument("--seed", type=int, default=1000, help="training episode i uses seed + i")
    p.add_argument("--workers", type=int, default=2, help="worker processes (0: serial)")
    p.add_argument("--out", default="reports/tuning.json", help="results (JSON)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 0 or args.workers < 0:
        p.error("--episodes must be >= 1, --seed and --workers >= 0")
    if any(not s > 0 for s in args.scales):
        p.error(f"--scales must be positive, got {args.scales}")
    from nmpc_gym.envs.registry import resolve_env_id

    try:
        envs = [resolve_env_id(e) for e in (args.env or DEFAULT_ENVS)]
    except ValueError as exc:
        p.error(str(exc))
    tasks = [(e, float(k), args.seed + i) for e in envs for k in args.scales
             for i in range(args.episodes)]
    if args.workers == 0:
        rows = [run_candidate(t) for t in tasks]
    else:
        from evaluate.backends import _init_worker

        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"),
                                 initializer=_init_worker, initargs=(os.getpid(),)) as pool:
            rows = list(pool.map(run_candidate, tasks))
    report: dict[str, Any] = {
        "command": "python -m evaluate.tune " + " ".join(
            argv if argv is not None else sys.argv[1:]),
        "scenario": "default", "seeds": [args.seed, args.seed + args.episodes - 1],
        "machine": f"{platform.machine()}, Python {platform.python_version()}", "envs": {}}
    for e in envs:
        per = {k: [r[3] for r in rows if r[0] == e and r[1] == k] for k in args.scales}
        ends = {k: sum(r[4] for r in rows if r[0] == e and r[1] == k) for k in args.scales}
        pick = choose(per)
        report["envs"][e] = {"chosen": pick, "candidates": [
            {"initial_noise_scale": k, "tracking_rmse_iqm": _iqm(v), "terminations": ends[k]}
            for k, v in per.items()]}
        cells = "  ".join(f"k={k:g}: {_iqm(v):.4g}" + (f" ({ends[k]} ended)" if ends[k] else "")
                          for k, v in per.items())
        print(f"{e}: {cells}  -> initial_noise_scale = {pick:g}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    main()

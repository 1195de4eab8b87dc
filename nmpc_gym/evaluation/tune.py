"""Reproducible tuning of the NMPC's state weights and the adaptive EKF's cautious start
on the default scenario.

    nmpc-gym tune [--stage noise|weights] [--env ID ...] [--scales ...]
        [--episodes 8] [--seed 1000] [--workers 2] [--out FILE]
    nmpc-gym tune --stage optuna [--env ID ...] [--budget-steps 1000000] [--storage URL]
        [--study-name NAME] ...

``--stage optuna``: the tuned NMPC (``nmpc-tuned``), a black-box search (Optuna's TPE)
of factors of every NMPC weight and adaptive-EKF covariance on an env-step budget,
distributed over processes sharing a storage; its options and output are
:mod:`nmpc_gym.evaluation.tune_optuna`'s (``nmpc-gym tune --stage optuna --help``).

``--stage weights`` (``--out`` default ``reports/tuning_weights.json``, ``--scales``
default 0.1 0.3 1 3 10): for each env, the paper's NMPC + EKF (policy ``nmpc``) with the
plant's state weights (``state_weight`` and ``terminal_state_weight`` of the NMPC
settings its tuning declares, ``nmpc_gym/plants/<name>/tuning.py``, every NMPC
variant's) multiplied by each candidate scale, on the same
training episodes as below; the scale with the lowest IQM is reported (ties within 2 %
go to the scale nearest 1, the shipped weights). The shipped weights are the grid's
choice where this stage picks 1.

``--stage noise`` (the default; ``--out`` default ``reports/tuning.json``, ``--scales``
default 1 2 4 8): for each env (default: the shipped ones, ``nmpc_gym.ENV_IDS``) and each
candidate
``initial_noise_scale`` ``k``
(:class:`~nmpc_gym.agents.estimator_settings.EstimatorSettings`), NMPC + adaptive EKF (the
plant's :func:`~nmpc_gym.agents.estimator_settings.adaptive_settings` with that
``k``) runs ``--episodes`` seeded episodes of the **default scenario** on **training
seeds** ``seed + i`` (default from 1000: disjoint from the leaderboard's and the
robustness sweeps' seeds 0-15), and the ``k`` with the lowest tracking-RMSE IQM is
reported (ties within 2 % go to the smaller ``k``). The scenarios with mismatch and
noise are not looked at, so the leaderboard's cells that test robustness are not tuned
on. The chosen values are the ``initial_noise_scale`` of each plant's
adaptive EKF in its declared tuning; this command reproduces the choice and writes every
candidate's IQM to ``--out`` (JSON). Run the weights stage first: the noise stage uses
the shipped weights.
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

__all__ = ["STAGES", "choose", "main", "run_candidate"]

TIE = 0.02
#: stage -> (what a scale multiplies, default candidates, default output)
STAGES = {
    "noise": ("initial_noise_scale", (1.0, 2.0, 4.0, 8.0), "reports/tuning.json"),
    "weights": ("state_weight_scale", (0.1, 0.3, 1.0, 3.0, 10.0),
                "reports/tuning_weights.json"),
}


def _settings(plant: str, scale: float):
    from nmpc_gym.agents.estimator_settings import adaptive_settings

    base = adaptive_settings(plant)
    lo, hi = base.noise_bounds
    return replace(base, initial_noise_scale=scale,
                   noise_bounds=(min(lo, scale), max(hi, scale)))


def weight_settings(plant: str, scale: float):
    """The plant's NMPC settings with its state weights (stage and terminal) times
    ``scale``."""
    from nmpc_gym.agents.ocp import settings_for

    base = settings_for(plant)
    return base.replace(
        state_weight=tuple(scale * w for w in base.state_weight),
        terminal_state_weight=tuple(scale * w for w in base.terminal_state_weight))


def run_candidate(task: tuple[str, float, int, str]) -> tuple[str, float, int, float, bool]:
    """One default-scenario episode of ``(env_id, scale, seed, stage)``: ``(env_id,
    scale, seed, rms_error, terminated)``."""
    import gymnasium as gym

    import nmpc_gym  # noqa: F401  (registers the envs)
    from nmpc_gym.agents import NMPCPolicy
    from nmpc_gym.evaluation.episodes import run_episode

    env_id, scale, seed, stage = task
    env = gym.make(env_id)
    plant = env.unwrapped.plant_spec.name
    if stage == "weights":
        policy = NMPCPolicy.for_env(env.unwrapped, settings=weight_settings(plant, scale))
    else:
        policy = NMPCPolicy.for_env(env.unwrapped, estimator=_settings(plant, scale))
    m = run_episode(env, policy, seed)
    env.close()
    return env_id, scale, seed, float(m["rms_error"]), bool(m["terminated"])


def _iqm(x: Sequence[float]) -> float:
    from nmpc_gym.evaluation.metrics import iqm

    return float(iqm(np.asarray(x, dtype=np.float64)))


def choose(results: dict[float, list[float]], prefer: str = "smallest",
           terminations: dict[float, int] | None = None) -> float:
    """The scale with the lowest IQM among those with the fewest ``terminations`` (episodes
    that ended early, as the leaderboard ranks: an early end's short RMSE is no better
    tracking); within ``TIE`` of it, the smallest scale (``prefer="smallest"``) or the one
    nearest 1 on a log scale (``"nearest_one"``)."""
    if prefer not in ("smallest", "nearest_one"):
        raise ValueError(f"prefer must be 'smallest' or 'nearest_one', got {prefer!r}")
    if terminations:
        fewest = min(terminations.get(k, 0) for k in results)
        results = {k: v for k, v in results.items() if terminations.get(k, 0) == fewest}
    scores = {k: _iqm(v) for k, v in results.items()}
    best = min(scores.values())
    tied = [k for k, s in scores.items() if s <= (1.0 + TIE) * best]
    if prefer == "smallest":
        return min(tied)
    return min(tied, key=lambda k: (abs(np.log(k)), k))


def _check_out(parser: argparse.ArgumentParser, out: Path) -> None:
    """Stop with a usage error, before any episode runs, when ``--out`` is a folder or its
    folder cannot be written."""
    from nmpc_gym.jobs import check_writable_dir

    if out.is_dir():
        parser.error(f"--out {out} is a folder: give a file name (e.g. {out / 'tuning.json'})")
    try:
        check_writable_dir(out.parent, "the folder of --out")
    except ValueError as exc:
        parser.error(str(exc))


def _stage(argv: Sequence[str]) -> str | None:
    """The ``--stage`` of ``argv`` (None where it has none or it is malformed: the full
    parser reports that)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--stage")
    try:
        known, _ = pre.parse_known_args(argv)
    except SystemExit:
        return None
    return known.stage


def _without_stage(argv: Sequence[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--stage":
            skip = True
        elif not a.startswith("--stage="):
            out.append(a)
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    if _stage(argv) == "optuna":
        from nmpc_gym.evaluation import tune_optuna

        return tune_optuna.main(_without_stage(argv))
    p = argparse.ArgumentParser(prog="nmpc-gym tune", description=__doc__.split(
        "\n\n")[1], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", action="append", help="env id or short name (repeatable; "
                   "default: the shipped three)")
    p.add_argument("--stage", choices=(*STAGES, "optuna"), default="noise",
                   help="what to tune: the adaptive EKF's initial_noise_scale (noise), "
                   "a scale of the NMPC's state weights (weights), or every NMPC weight "
                   "and EKF covariance by Optuna on an env-step budget (optuna: its own "
                   "options, see --stage optuna --help)")
    p.add_argument("--scales", type=float, nargs="+", default=None,
                   help="candidate scales (default: 1 2 4 8 for noise, 0.1 0.3 1 3 10 "
                   "for weights)")
    p.add_argument("--episodes", type=int, default=8, help="training episodes per candidate")
    p.add_argument("--seed", type=int, default=1000, help="training episode i uses seed + i")
    p.add_argument("--workers", type=int, default=2, help="worker processes (0: serial)")
    p.add_argument("--out", default=None, help="results (JSON; default "
                   "reports/tuning.json, reports/tuning_weights.json for weights)")
    args = p.parse_args(argv)
    what, default_scales, default_out = STAGES[args.stage]
    args.scales = list(default_scales) if args.scales is None else args.scales
    args.out = default_out if args.out is None else args.out
    if args.episodes < 1 or args.seed < 0 or args.workers < 0:
        p.error("--episodes must be >= 1, --seed and --workers >= 0")
    if any(not s > 0 for s in args.scales):
        p.error(f"--scales must be positive, got {args.scales}")
    import nmpc_gym
    from nmpc_gym.envs.registry import resolve_env_id

    try:
        envs = [resolve_env_id(e) for e in (args.env or nmpc_gym.ENV_IDS)]
    except ValueError as exc:
        p.error(str(exc))
    _check_out(p, Path(args.out))
    tasks = [(e, float(k), args.seed + i, args.stage) for e in envs for k in args.scales
             for i in range(args.episodes)]
    if args.workers == 0:
        rows = [run_candidate(t) for t in tasks]
    else:
        from nmpc_gym.jobs import init_worker

        with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn"),
                                 initializer=init_worker, initargs=(os.getpid(),)) as pool:
            rows = list(pool.map(run_candidate, tasks))
    report: dict[str, Any] = {
        "command": "nmpc-gym tune " + " ".join(argv),
        "stage": args.stage, "tuned": what,
        "policy": "nmpc" if args.stage == "weights" else "nmpc-adaptive",
        "scenario": "default", "seeds": [args.seed, args.seed + args.episodes - 1],
        "machine": f"{platform.machine()}, Python {platform.python_version()}", "envs": {}}
    for e in envs:
        per = {k: [r[3] for r in rows if r[0] == e and r[1] == k] for k in args.scales}
        ends = {k: sum(r[4] for r in rows if r[0] == e and r[1] == k) for k in args.scales}
        pick = choose(per, "nearest_one" if args.stage == "weights" else "smallest", ends)
        report["envs"][e] = {"chosen": pick, "candidates": [
            {what: k, "tracking_rmse_iqm": _iqm(v), "terminations": ends[k]}
            for k, v in per.items()]}
        cells = "  ".join(f"k={k:g}: {_iqm(v):.4g}" + (f" ({ends[k]} ended)" if ends[k] else "")
                          for k, v in per.items())
        print(f"{e}: {cells}  -> {what} = {pick:g}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    return report


if __name__ == "__main__":
    main()

"""Compute per step and tracking error of NMPC + adaptive EKF and of its distilled MLP.

    python benchmarks/distilled.py [--env ENV ...] [--seeds 0 1 2 3] [--train-seed 0]
                                   [--zoo agents_zoo]

For each env: NMPC + adaptive EKF (``nmpc-adaptive``), the distilled NMPC of training
seed ``--train-seed`` (``nmpc_gym.agents.distilled.make_distilled_policy``, SB3's
``predict`` through the agent store, as the evaluation runs it) and the same network in
numpy (:class:`~nmpc_gym.agents.distilled.NumpyActor`, the same actions without torch's
per-call overhead). Each runs one warm-up episode (seed 9999, not a board seed), then the
board's default-scenario episodes ``--seeds`` (held out: the distilled policy's data
used seeds from 2000 on) in one env; every ``predict()`` of the first of them is timed
with ``time.perf_counter`` (median and p95, microseconds); the tracking RMSE of each
episode is the board's (RMS over the samples of the Euclidean norm of
``info["tracking_error"]``, in the plant's output unit). Prints a table with the machine
and, last, one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.distilled import NumpyActor, make_distilled_policy
from nmpc_gym.agents.registry import make_policy

ENVS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")
WARMUP_SEED = 9999


def cpu_name() -> str:
    """The processor's model name (Linux), else :func:`platform.processor`."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def episode(env: gym.Env, policy, seed: int, timed: bool) -> tuple[float, list[float]]:
    """``(tracking RMSE, predict times in s)`` of one episode of ``policy``."""
    obs, _ = env.reset(seed=seed)
    start, err2, n, times = True, 0.0, 0, []
    while True:
        t0 = time.perf_counter()
        action, _ = policy.predict(obs, episode_start=np.array([start]), deterministic=True)
        if timed:
            times.append(time.perf_counter() - t0)
        start = False
        obs, _, term, trunc, info = env.step(action)
        err2 += float(np.sum(np.square(info["tracking_error"])))
        n += 1
        if term or trunc:
            return float(np.sqrt(err2 / n)), times


def measure(env_id: str, seeds: list[int], train_seed: int, zoo: str | None) -> dict:
    env = gym.make(env_id)
    distilled = make_distilled_policy(env, seed=train_seed, zoo=zoo)
    policies = {"nmpc-adaptive": make_policy("nmpc-adaptive", env),
                "distilled (SB3 predict)": distilled,
                "distilled (numpy)": NumpyActor(distilled)}
    out = {}
    for name, policy in policies.items():
        episode(env, policy, WARMUP_SEED, False)
        rmse, times = [], []
        for i, seed in enumerate(seeds):
            r, t = episode(env, policy, seed, i == 0)
            rmse.append(r)
            times += t
        us = np.asarray(times) * 1e6
        out[name] = {"predict_us_median": float(np.median(us)),
                     "predict_us_p95": float(np.percentile(us, 95)),
                     "rmse": rmse, "rmse_median": float(np.median(rmse))}
    env.close()
    return out


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", action="append", help="env id (repeatable; default: all three)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                   help="board episode seeds for the RMSE (default: 0 1 2 3)")
    p.add_argument("--train-seed", type=int, default=0, help="distilled run's training seed")
    p.add_argument("--zoo", default=None, help="agent zoo (default: agents_zoo/)")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    machine = (f"{platform.machine()}, {os.cpu_count()} CPUs, {cpu_name()}, "
               f"Python {platform.python_version()}, torch {torch.__version__} (1 thread)")
    report = {"benchmark": "distilled", "machine": machine, "seeds": args.seeds,
              "train_seed": args.train_seed, "results": {}}
    print(f"machine: {machine}")
    print(f"{'env':<24} {'policy':<24} {'predict median us':>18} {'p95 us':>8} "
          f"{'RMSE median':>12} {'NMPC/policy time':>17}")
    for env_id in args.env or ENVS:
        res = measure(env_id, args.seeds, args.train_seed, args.zoo)
        report["results"][env_id] = res
        ref = res["nmpc-adaptive"]["predict_us_median"]
        for name, r in res.items():
            print(f"{env_id:<24} {name:<24} {r['predict_us_median']:>18.1f} "
                  f"{r['predict_us_p95']:>8.1f} {r['rmse_median']:>12.4g} "
                  f"{ref / r['predict_us_median']:>16.1f}x")
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()

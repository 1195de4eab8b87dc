"""Whole ``predict()`` of NMPC + EKF per step (EKF update, problem set-up, solve, glue).

    python benchmarks/predict.py [--episodes 2] [--seed 1] [--env ENV ...]

For each env, NMPC + EKF (the paper's) and NMPC + adaptive EKF run ``--episodes`` seeded
closed-loop episodes after one warm-up episode (compiled code loaded, caches warm); every
``predict()`` call is timed with ``time.perf_counter`` and so is the solve inside it
(``last_stats[0]["solve_time"]``). Prints p50 / p99 / max of both per policy and what
the solve is of the whole call; the last line is JSON. The issue tracker's target for
the crane is a ``predict()`` p99 of at most 0.15 ms on an idle 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.registry import make_policy

ENVS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")
CRANE_TARGET_P99_MS = 0.15


def time_episodes(env_id: str, kind: str, seeds: list[int]) -> dict:
    env = gym.make(env_id)
    policy = make_policy(kind, env)  # nmpc or nmpc-adaptive (the policy registry)
    calls, solves = [], []
    for i, seed in enumerate([seeds[0] - 1, *seeds]):  # the first one warms up
        obs, _ = env.reset(seed=seed)
        start = True
        while True:
            t0 = time.perf_counter()
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            dt = time.perf_counter() - t0
            start = False
            if i > 0:
                calls.append(dt)
                solves.append(policy.last_stats[0]["solve_time"])
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    env.close()
    c, s = np.asarray(calls) * 1e3, np.asarray(solves) * 1e3
    return {"calls": int(c.size), "predict_p50_ms": float(np.percentile(c, 50)),
            "predict_p99_ms": float(np.percentile(c, 99)), "predict_max_ms": float(c.max()),
            "solve_p50_ms": float(np.percentile(s, 50)),
            "solve_p99_ms": float(np.percentile(s, 99)),
            "solve_share_of_mean": float(s.mean() / c.mean())}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2, help="timed episodes per env and policy")
    p.add_argument("--seed", type=int, default=1,
                   help="timed episode i uses seed + i (seed - 1 warms up)")
    p.add_argument("--env", action="append", help="env id (repeatable; default: the three)")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 1:
        p.error("--episodes must be >= 1 and --seed >= 1 (seed - 1 is the warm-up)")
    seeds = [args.seed + i for i in range(args.episodes)]
    out = {"benchmark": "predict", "machine": f"{platform.machine()}, "
           f"{platform.python_version()}", "seeds": seeds, "results": {}}
    print(f"{'env':<26}{'policy':<15}{'calls':>7}{'predict p50':>13}{'p99':>8}{'max':>8}"
          f"{'solve p50':>11}{'p99':>8}{'solve share':>13}   [ms]")
    for env_id in args.env or ENVS:
        for kind in ("nmpc", "nmpc-adaptive"):
            r = time_episodes(env_id, kind, seeds)
            out["results"][f"{env_id} {kind}"] = r
            print(f"{env_id:<26}{kind:<15}{r['calls']:>7}{r['predict_p50_ms']:>13.4f}"
                  f"{r['predict_p99_ms']:>8.4f}{r['predict_max_ms']:>8.3f}"
                  f"{r['solve_p50_ms']:>11.4f}{r['solve_p99_ms']:>8.4f}"
                  f"{r['solve_share_of_mean']:>13.2f}")
    crane = out["results"].get("nmpc_gym/Crane-v0 nmpc")
    if crane is not None:
        ok = crane["predict_p99_ms"] <= CRANE_TARGET_P99_MS
        out["crane_target"] = {"p99_ms": crane["predict_p99_ms"],
                               "target_ms": CRANE_TARGET_P99_MS, "met": ok}
        print(f"crane predict() p99 {crane['predict_p99_ms']:.4f} ms, target "
              f"<= {CRANE_TARGET_P99_MS} ms: {'met' if ok else 'missed'}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

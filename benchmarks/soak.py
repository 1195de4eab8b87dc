"""Soak test of the environments: many bang-bang and random steps under a strong
disturbance and noise, counting what must never happen.

    python benchmarks/soak.py [--steps 1000000] [--seed 0] [--env ENV ...]

Per env (``gym.make`` with ``disturbance_scale=4``, ``noise_scale=3``, friction on) two
action sequences of ``--steps`` steps each, resets included: "bang-bang" (every action
component -1 or +1, switching at random with probability 0.1 per step) and "random"
(uniform in [-1, 1]). Counted: exceptions raised by ``step``/``reset``, non-finite
observations or rewards, and non-physical states (``info["state"]`` outside the plant
description's ``state_bounds``), plus the termination reasons. The last line printed is
one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import Counter

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.envs.registry import add_env_arguments, import_modules, resolve_env_id


def soak(env_id: str, steps: int, mode: str, seed: int) -> dict:
    env = gym.make(env_id, disturbance_scale=4.0, noise_scale=3.0)
    base = env.unwrapped
    bounds = np.asarray(base.plant_spec.safety.state_bounds)
    rng = np.random.default_rng(seed)
    nu = env.action_space.shape[0]
    counts: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    episodes = 0
    obs, _ = env.reset(seed=seed)
    a = np.where(rng.random(nu) < 0.5, -1.0, 1.0)
    t0 = time.perf_counter()
    for _ in range(steps):
        if mode == "bang-bang":
            flip = rng.random(nu) < 0.1
            a = np.where(flip, -a, a)
        else:
            a = rng.uniform(-1.0, 1.0, nu)
        try:
            obs, reward, terminated, truncated, info = env.step(a)
        except Exception as exc:  # counted, never expected
            counts[f"exception:{type(exc).__name__}"] += 1
            terminated, truncated, info = True, False, {"termination": "exception"}
            reward = 0.0
        else:
            if not (np.all(np.isfinite(obs)) and np.isfinite(reward)):
                counts["non_finite"] += 1
            if not np.all(np.abs(info["state"]) <= bounds):
                counts["non_physical_state"] += 1
        if terminated or truncated:
            reasons[str(info["termination"]) if terminated else "time_limit"] += 1
            episodes += 1
            try:
                obs, _ = env.reset(seed=seed + episodes)
            except Exception as exc:
                counts[f"reset_exception:{type(exc).__name__}"] += 1
    seconds = time.perf_counter() - t0
    env.close()
    return {"env_id": env_id, "mode": mode, "steps": steps, "episodes": episodes,
            "steps_per_second": round(steps / seconds), "problems": dict(counts),
            "terminations": dict(reasons)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="per env and mode")
    parser.add_argument("--seed", type=int, default=0)
    add_env_arguments(parser, everywhere=False)
    args = parser.parse_args()
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    import_modules(args.imports)
    env_ids = [resolve_env_id(e) for e in (args.env or nmpc_gym.ENV_IDS)]
    results = []
    for env_id in env_ids:
        for mode in ("bang-bang", "random"):
            r = soak(env_id, args.steps, mode, args.seed)
            results.append(r)
            print(f"{env_id:26s} {mode:9s} {r['steps']:>9d} steps {r['episodes']:>7d} "
                  f"episodes {r['steps_per_second']:>7d}/s problems {r['problems'] or 0}",
                  flush=True)
    total = sum(sum(r["problems"].values()) for r in results)
    print(f"{'PASS' if total == 0 else 'FAIL'}: 0 exceptions, non-finite or non-physical "
          f"observations (got {total})")
    print(json.dumps({"benchmark": "soak", "machine": f"{platform.machine()}, "
                      f"{os.cpu_count()} cores", "python": platform.python_version(),
                      "disturbance_scale": 4.0, "noise_scale": 3.0, "results": results,
                      "problems_total": total}))


if __name__ == "__main__":
    main()

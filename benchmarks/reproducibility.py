"""Do seeded NMPC episodes repeat bit for bit across processes, with and without numba's
disk cache?

    python benchmarks/reproducibility.py [--steps 300] [--seeds 0 1]

Runs the same seeded closed-loop episodes (every env, NMPC + EKF with Gauss-Newton and
with the paper's CG) in three child processes on a fresh, private cache directory
(``NUMBA_CACHE_DIR``): the first compiles everything (and writes the cache), the second and
third load the cache. Each child prints a SHA-256 of every episode's actions (float64 of
the float32 actions, all steps). Cached runs that agree with each other show that an
episode repeats bit for bit; a compiling run that disagrees shows numba's freshly compiled
and cache-loaded machine code rounding differently (numba issue #10617). Prints, per
episode, whether the runs agree and the first step at which the compiling run's actions
part from the cached runs'; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import hashlib, json, sys
import gymnasium as gym
import numpy as np
import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
steps, seeds = int(sys.argv[1]), [int(s) for s in sys.argv[2].split(",")]
out = {}
for env_id in nmpc_gym.ENV_IDS:
    for method in ("gauss-newton", "cg"):
        for seed in seeds:
            env = gym.make(env_id)
            policy = NMPCPolicy.for_env(env, method=method)
            obs, _ = env.reset(seed=seed)
            actions = []
            for k in range(steps):
                a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
                actions.append(np.asarray(a, dtype=np.float64))
                obs, _, terminated, truncated, _ = env.step(a)
                if terminated or truncated:
                    break
            A = np.array(actions)
            out[f"{env_id} {method} seed {seed}"] = {
                "sha256": hashlib.sha256(A.tobytes()).hexdigest()[:16],
                "actions": A.tolist(),
            }
print(json.dumps(out))
"""


def run_child(cache_dir: str, steps: int, seeds: list[int]) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(steps), ",".join(map(str, seeds))],
                          env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def first_difference(a: list, b: list) -> int | None:
    """The first step whose actions differ (None: equal, also in length)."""
    for k, (x, y) in enumerate(zip(a, b)):
        if x != y:
            return k
    return None if len(a) == len(b) else min(len(a), len(b))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = ap.parse_args()
    if args.steps < 1:
        raise SystemExit("--steps must be at least 1")
    with tempfile.TemporaryDirectory() as cache_dir:
        compiled = run_child(cache_dir, args.steps, args.seeds)
        cached = [run_child(cache_dir, args.steps, args.seeds) for _ in range(2)]
    rows = {}
    print(f"{'episode':44s} {'cached runs':>12s} {'compiling run':>14s}")
    for key in compiled:
        c0, c1 = cached[0][key], cached[1][key]
        same_cached = c0["sha256"] == c1["sha256"]
        k = first_difference(compiled[key]["actions"], c0["actions"])
        rows[key] = {"cached_runs_equal": same_cached, "compiled_equals_cached": k is None,
                     "first_differing_step": k, "steps": len(c0["actions"])}
        print(f"{key:44s} {'equal' if same_cached else 'DIFFER':>12s} "
              f"{'equal' if k is None else f'parts at {k}':>14s}")
    n_cached = sum(r["cached_runs_equal"] for r in rows.values())
    n_compiled = sum(r["compiled_equals_cached"] for r in rows.values())
    print(f"cached runs equal in {n_cached} of {len(rows)} episodes; the compiling run equals "
          f"them in {n_compiled}")
    print(json.dumps({"benchmark": "reproducibility", "steps": args.steps,
                      "seeds": args.seeds, "episodes": rows}))


if __name__ == "__main__":
    main()

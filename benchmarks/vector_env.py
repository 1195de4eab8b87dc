"""Steps per second of the native vector env (``vectorization_mode="vector_entry_point"``,
:mod:`nmpc_gym.envs.vector`) next to Gymnasium's ``SyncVectorEnv`` of single envs
(``vectorization_mode="sync"``), same envs, seeds and uniform random actions.

    python benchmarks/vector_env.py [--num-envs 16] [--steps 2000] [--repeats 3]

A "step" is one ``step()`` call of the vector env (``num_envs`` env steps); autoresets are
included. Actions are drawn up front: "random", uniform random actions (episodes of the arm
and the mobile robot end often, so the resets, which run in Python per sub-env in both
modes, take much of the time), and "hold", zero actions (few resets: the step itself).
The last line printed is one JSON object with all figures (vector steps/s; env steps/s
are that times ``num_envs``).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import nmpc_gym


def steps_per_s(env_id: str, mode: str, num_envs: int, steps: int, repeats: int,
                scale: float) -> float:
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
    rng = np.random.default_rng(0)
    actions = (scale * rng.uniform(-1, 1, size=(steps, *envs.action_space.shape))
               ).astype(np.float32)
    envs.reset(seed=0)
    for a in actions[:20]:  # compile / warm up
        envs.step(a)
    best = 0.0
    for _ in range(repeats):
        envs.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:
            envs.step(a)
        best = max(best, steps / (time.perf_counter() - t0))
    envs.close()
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--env", action="append", help="env id (repeatable; default: all)")
    args = ap.parse_args()
    results = {}
    for env_id in args.env or nmpc_gym.ENV_IDS:
        for actions, scale in (("random", 1.0), ("hold", 0.0)):
            native = steps_per_s(env_id, "vector_entry_point", args.num_envs, args.steps,
                                 args.repeats, scale)
            sync = steps_per_s(env_id, "sync", args.num_envs, args.steps, args.repeats,
                               scale)
            results[f"{env_id} {actions}"] = {"native": native, "sync": sync,
                                              "speedup": native / sync}
            print(f"{env_id:24s} {actions:6s} native {native:7.0f} vec-steps/s "
                  f"({native * args.num_envs:8.0f} env-steps/s)  sync {sync:6.0f} vec-steps/s"
                  f"  speedup {native / sync:4.1f}x", flush=True)
    print(json.dumps({"num_envs": args.num_envs, "steps": args.steps, "results": results}))


if __name__ == "__main__":
    main()

"""Steps per second of the native vector env (``vectorization_mode="vector_entry_point"``,
:mod:`nmpc_gym.envs.vector`) next to Gymnasium's ``SyncVectorEnv`` of single envs
(``vectorization_mode="sync"``), same envs, seeds and uniform random actions.

    python benchmarks/vector_env.py [--num-envs 2 8 16] [--steps 2000] [--repeats 3]
                                    [--threads N] [--env ID ...]

A "step" is one ``step()`` call of the vector env (``num_envs`` env steps); autoresets are
included. Actions are drawn up front: "random", uniform random actions (episodes of the arm
and the mobile robot end often, so the resets, which run in Python per sub-env in both
modes, take much of the time), and "hold", zero actions (few resets: the step itself).
Each ``--num-envs`` count is timed (default 2, 8 and 16); the target is a speedup of at
least :data:`TARGET` with 16 envs, and a summary line per env says whether it is met.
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

#: The target: native steps/s at least this multiple of the sync vector env's, 16 envs.
TARGET = 5.0
TARGET_ENVS = 16


def steps_per_s(env_id: str, mode: str, num_envs: int, steps: int, repeats: int,
                scale: float, threads: int | None = None) -> float:
    """Best of ``repeats`` timings of ``steps`` vector steps with actions ``scale`` times
    uniform random ones (``threads``: the native env's, ``None`` its default)."""
    kwargs = {} if mode == "sync" or threads is None else {"threads": threads}
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **kwargs)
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
    ap.add_argument("--num-envs", type=int, nargs="+", default=[2, 8, TARGET_ENVS])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None,
                    help="the native env's threads (default: its own choice)")
    ap.add_argument("--env", action="append", help="env id (repeatable; default: all)")
    args = ap.parse_args()
    results = {}
    for env_id in args.env or nmpc_gym.ENV_IDS:
        for n in args.num_envs:
            for actions, scale in (("random", 1.0), ("hold", 0.0)):
                native = steps_per_s(env_id, "vector_entry_point", n, args.steps,
                                     args.repeats, scale, args.threads)
                sync = steps_per_s(env_id, "sync", n, args.steps, args.repeats, scale)
                results[f"{env_id} {n} {actions}"] = {
                    "env": env_id, "num_envs": n, "actions": actions, "native": native,
                    "sync": sync, "speedup": native / sync}
                print(f"{env_id:24s} {n:3d} envs {actions:6s} native {native:7.0f} "
                      f"vec-steps/s ({native * n:8.0f} env-steps/s)  sync {sync:6.0f} "
                      f"vec-steps/s  speedup {native / sync:4.1f}x", flush=True)
    if TARGET_ENVS in args.num_envs:
        print(f"target: native >= {TARGET:g}x sync with {TARGET_ENVS} envs")
        for env_id in args.env or nmpc_gym.ENV_IDS:
            got = {a: results[f"{env_id} {TARGET_ENVS} {a}"]["speedup"]
                   for a in ("random", "hold")}
            status = "met" if min(got.values()) >= TARGET else "missed"
            print(f"  {env_id:24s} random {got['random']:4.1f}x  hold {got['hold']:4.1f}x"
                  f"  {status}")
    print(json.dumps({"num_envs": args.num_envs, "steps": args.steps,
                      "target_speedup": TARGET, "results": results}))


if __name__ == "__main__":
    main()

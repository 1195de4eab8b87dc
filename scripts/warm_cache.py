"""Compile nmpc_gym's numba kernels into the on-disk cache, so that later processes (the
main job, the tests) load them instead of compiling.

    python scripts/warm_cache.py [--jobs 2] [ENV_ID ...]

For each env (default: every ``nmpc_gym`` env) one process makes the env, steps it with
the classical baseline and with NMPC + EKF (Gauss-Newton, CG and the adaptive EKF where
the plant has one), which compiles the
plant's env step, solver, estimator and feedforward kernels, then steps the native vector
env. A second run finds
everything in the cache and takes a few seconds.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor


def warm(env_id: str) -> tuple[str, float]:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    t0 = time.perf_counter()
    import gymnasium as gym
    import numpy as np

    import nmpc_gym  # noqa: F401
    from nmpc_gym.agents import NMPCPolicy
    from nmpc_gym.agents.baselines import baseline_for

    env = gym.make(env_id)
    entry = baseline_for(env.unwrapped.plant)
    policies = [NMPCPolicy.for_env(env), NMPCPolicy.for_env(env, method="cg")]
    from nmpc_gym.plants import plant_info

    tuning = plant_info(env.unwrapped.plant).tuning
    if tuning is not None and tuning.adaptive is not None:
        from nmpc_gym.agents.estimator_settings import adaptive_settings

        policies.append(NMPCPolicy.for_env(env, estimator=adaptive_settings(
            env.unwrapped.plant_spec)))
    if entry is not None:
        policies.append(entry[1](env))
    for policy in policies:
        obs, _ = env.reset(seed=0)
        start = True
        for _ in range(3):
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            start = False
            obs, *_ = env.step(action)
    env.close()
    # the native vector env's batch step (its compiled code holds both steppers, serial
    # and on threads, whichever the env runs)
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    for _ in range(2):
        envs.step(envs.action_space.sample())
    envs.close()
    return env_id, time.perf_counter() - t0


def main() -> None:
    import nmpc_gym

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env_ids", nargs="*", default=list(nmpc_gym.ENV_IDS))
    parser.add_argument("--jobs", type=int, default=2, help="processes (default: 2)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for env_id, seconds in pool.map(warm, args.env_ids):
            print(f"warm_cache: {env_id} ready in {seconds:.1f} s", flush=True)
    print(f"warm_cache: done in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

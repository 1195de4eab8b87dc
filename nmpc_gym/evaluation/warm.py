"""Compile every plant's kernels into numba's on-disk cache, so that later processes (an
evaluation, training, the tests) load them instead of compiling on first use.

    nmpc-gym compile [--jobs N] [ENV_ID ...]

For each env (default: every registered ``nmpc_gym`` env, user plants included) one
process makes the env, steps it with the plant's classical baseline and with NMPC + EKF
(Gauss-Newton, CG and the adaptive EKF where the plant has one), which compiles the
plant's env step, solver, estimator and feedforward kernels, then steps the native vector
env and runs the batched NMPC on it. Run it once after installing (a CI job on a clean
machine: as its first step); a second run finds everything in the cache and takes a few
seconds per env.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

import gymnasium as gym


def warm(env_id: str) -> tuple[str, float]:
    """Compile (or load) what an evaluation of ``env_id`` runs; ``(env_id, seconds)``."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    t0 = time.perf_counter()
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
    # and the batched NMPC call the evaluation runs on such a vector env (the rows of the
    # first call start their estimators; the later ones run batched)
    obs, _ = envs.reset(seed=0)
    batch = NMPCPolicy.for_env(env)
    for k in range(3):
        actions, _ = batch.predict(obs, episode_start=np.full(2, k == 0))
        # float32 actions (a policy's) and float64 ones (the evaluation's): the batch step
        # is compiled for each
        obs, *_ = envs.step(actions if k % 2 else np.asarray(actions, dtype=np.float64))
    envs.close()
    return env_id, time.perf_counter() - t0


def _report(results) -> None:
    for env_id, seconds in results:
        print(f"nmpc-gym compile: {env_id} ready in {seconds:.1f} s", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    import nmpc_gym

    parser = argparse.ArgumentParser(
        prog="nmpc-gym compile", description=__doc__.splitlines()[0])
    parser.add_argument("env_ids", nargs="*", default=list(nmpc_gym.ENV_IDS),
                        help="env ids (default: every registered nmpc_gym env)")
    parser.add_argument("--jobs", type=int, default=max(1, min(os.cpu_count() or 1, 4)),
                        help="processes, one env each at a time (default: the CPU count, "
                             "at most 4)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    unknown = [e for e in args.env_ids if e not in gym.registry]
    if unknown:
        parser.error(f"unknown env ids {unknown}; registered nmpc_gym envs: "
                     f"{list(nmpc_gym.ENV_IDS)}")
    t0 = time.perf_counter()
    # each env's process compiles its NMPC set-up in a second process of its own as well
    # (nmpc_gym._background)
    if args.jobs == 1 or len(args.env_ids) == 1:  # in this process
        _report(map(warm, args.env_ids))
    else:  # fresh interpreters (a forked worker would inherit this process's threads)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            _report(pool.map(warm, args.env_ids))
    print(f"nmpc-gym compile: done in {time.perf_counter() - t0:.1f} s "
          f"(numba's cache: {os.environ.get('NUMBA_CACHE_DIR') or 'next to the package sources'})")
    return 0



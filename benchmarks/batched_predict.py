"""Throughput of batched NMPC ``predict()`` against one single-env call per env.

    python benchmarks/batched_predict.py [--steps 200] [--warmup 5] [--seed 1]
        [--envs 1 2 8 16] [--threads 1 2] [--env ENV ...]

For each plant and each number of envs ``n``, one NMPC + EKF policy controls a native
vector env of ``n`` envs (seeds ``seed, seed + 1, ...``) with one batched ``predict()``
per step (the rows' EKF steps, set-ups and solves in one call on numba's threads,
:mod:`nmpc_gym.agents.batched`); at every step ``n`` single-env policies get the same
observations one row each, as ``n`` separate ``predict()`` calls. Both are timed with
``time.perf_counter`` over ``--steps`` steps after ``--warmup`` steps (the episode start
and the kernels' loading); the actions are checked to be equal bit for bit. Prints the
control steps per second (env rows controlled per second of ``predict()``) of both and
their ratio, per number of numba threads of the batched call (``--threads``, the
policy's ``batch_threads``; default 1 and numba's thread count, the CPU count unless
``NUMBA_NUM_THREADS`` says otherwise); the last line is JSON. On a machine whose cores are
busy with other processes, more than one thread waits for the slowest (numba's OpenMP
threads get their share of the cores late): compare with ``uptime``'s load.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numba
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents import NMPCPolicy

ENVS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")


def measure(env_id: str, n: int, steps: int, warmup: int, seed: int, threads: int) -> dict:
    """Control steps per second of the batched (on ``threads`` of numba's threads) and of
    the per-env predicts, ``n`` envs."""
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    batched = NMPCPolicy.for_env(venv)
    batched.batch_threads = threads
    singles = [NMPCPolicy.for_env(venv) for _ in range(n)]
    obs, _ = venv.reset(seed=[seed + k for k in range(n)])
    start = np.ones(n, dtype=bool)
    ended = np.zeros(n, dtype=bool)
    t_batch = t_single = 0.0
    rows_batched = 0
    for step in range(warmup + steps):
        t0 = time.perf_counter()
        actions, _ = batched.predict(obs, episode_start=start)
        t1 = time.perf_counter()
        for k in range(n):
            a, _ = singles[k].predict(obs[k], episode_start=start[k:k + 1])
            if not np.array_equal(a, actions[k]):
                raise RuntimeError(f"{env_id}: the batched action of env {k} differs from "
                                   f"its single-env action at step {step}")
        t2 = time.perf_counter()
        if step >= warmup:
            t_batch += t1 - t0
            t_single += t2 - t1
            rows_batched += len(batched.last_batched)
        obs, _, terminated, truncated, _ = venv.step(actions)
        # an env that ended is reset by the next step (Gymnasium's next-step auto-reset):
        # its episode starts at the predict after that one
        start, ended = ended, terminated | truncated
    venv.close()
    return {"envs": n, "threads": threads, "steps": steps,
            "batched_steps_per_s": n * steps / t_batch,
            "single_steps_per_s": n * steps / t_single,
            "speedup": t_single / t_batch,
            "batched_rows_share": rows_batched / (n * steps)}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200, help="timed steps per configuration")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first")
    p.add_argument("--seed", type=int, default=1, help="env k uses seed + k")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 2, 8, 16],
                   help="numbers of envs per batch")
    p.add_argument("--threads", type=int, nargs="+", default=None,
                   help="numba threads of the batched call (default: 1 and numba's count)")
    p.add_argument("--env", action="append", help="env id (repeatable; default: the three)")
    args = p.parse_args(argv)
    threads = args.threads or sorted({1, numba.config.NUMBA_NUM_THREADS})
    if (args.steps < 1 or args.warmup < 1 or args.seed < 0 or min(args.envs) < 1
            or min(threads) < 1):
        p.error("--steps and --warmup must be >= 1, --seed >= 0, every --envs and "
                "--threads >= 1")
    out = {"benchmark": "batched_predict", "machine": f"{platform.machine()}, "
           f"{platform.python_version()}", "numba_threads": numba.get_num_threads(),
           "steps": args.steps, "seed": args.seed, "results": {}}
    print(f"{'env':<26}{'envs':>5}{'threads':>8}{'batched [steps/s]':>19}"
          f"{'single [steps/s]':>18}{'speed-up':>10}{'batched rows':>14}")
    for env_id in args.env or ENVS:
        configs = [(n, k) for n in args.envs for k in (threads if n > 1 else threads[:1])]
        for n, k in configs:
            r = measure(env_id, n, args.steps, args.warmup, args.seed, k)
            out["results"][f"{env_id} {n} {k}"] = r
            print(f"{env_id:<26}{n:>5}{k:>8}{r['batched_steps_per_s']:>19.0f}"
                  f"{r['single_steps_per_s']:>18.0f}{r['speedup']:>10.2f}"
                  f"{r['batched_rows_share']:>14.2f}", flush=True)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

"""First-call cost of the compiled code in a new process, with and without numba's disk
cache: a process that finds the cache loads the machine code instead of compiling it.

    python benchmarks/compile_cache.py [--profile ENV_ID [--top 25]]

Runs two child processes one after the other on a fresh, private cache directory
(``NUMBA_CACHE_DIR``): the first compiles and writes the cache, the second reads it. Each
child imports nmpc_gym, makes the three envs, steps each once and runs two NMPC + EKF
control steps per env (the first starts the estimator; the second is the first that runs
the per-sample set-up and the solver), and reports the wall time of that first use, each
control step separately. The last line is one JSON object.

``--profile ENV_ID`` instead runs one child on an empty cache for that env only (env step,
two NMPC steps) under numba's compile event recorder and prints the functions that took
the most compile time, exclusive of the functions they compile in turn (``--top``
rows), and the total; the last line is one JSON object.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

CHILD = r"""
import json, time
t0 = time.perf_counter()
import gymnasium as gym
import numpy as np
import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
t_import = time.perf_counter() - t0
out = {"import_s": t_import}
for env_id in nmpc_gym.ENV_IDS:
    t = time.perf_counter()
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    t_env = time.perf_counter() - t
    t = time.perf_counter()
    policy = NMPCPolicy.for_env(env)
    action, _ = policy.predict(obs, episode_start=np.array([True]))
    t_first = time.perf_counter() - t
    obs, *_ = env.step(action)
    t = time.perf_counter()
    policy.predict(obs, episode_start=np.array([False]))
    t_second = time.perf_counter() - t
    out[env_id] = {"env_first_step_s": t_env, "nmpc_first_step_s": t_first,
                   "nmpc_second_step_s": t_second,
                   "nmpc_first_two_steps_s": t_first + t_second}
out["total_s"] = time.perf_counter() - t0
print(json.dumps(out))
"""


PROFILE_CHILD = r"""
import collections, json, sys, time
from numba.core import event
import gymnasium as gym
import numpy as np
import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
env_id = sys.argv[1]
with event.install_recorder("numba:compile") as rec:
    t0 = time.perf_counter()
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    env.step(env.action_space.sample())
    policy = NMPCPolicy.for_env(env)
    for k in range(2):
        action, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        obs, *_ = env.step(action)
    wall = time.perf_counter() - t0
exclusive = collections.Counter()
stack = []
for ts, ev in rec.buffer:
    d = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
    name = (f"{d.py_func.__module__}.{d.py_func.__qualname__}" if d is not None
            else str(ev.data))
    if ev.is_start:
        stack.append([name, ts, 0.0])
    else:
        name, t_start, children = stack.pop()
        exclusive[name] += ts - t_start - children
        if stack:
            stack[-1][2] += ts - t_start
print(json.dumps({"wall_s": wall, "exclusive_s": dict(exclusive.most_common())}))
"""


def run_profile(env_id: str, top: int) -> None:
    with tempfile.TemporaryDirectory() as cache_dir:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
        proc = subprocess.run([sys.executable, "-c", PROFILE_CHILD, env_id], env=env,
                              capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    ex = result["exclusive_s"]
    print(f"{env_id}: env step and two NMPC steps on an empty cache, {result['wall_s']:.1f} s; "
          f"compile time by function, exclusive of its callees' compilation [s]:")
    for name, t in list(ex.items())[:top]:
        print(f"{t:8.2f}  {name}")
    print(f"{sum(ex.values()):8.2f}  total compile time")
    print(json.dumps({"benchmark": "compile_cache_profile", "env_id": env_id, **result}))


def run_child(cache_dir: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                          text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["process_wall_s"] = time.perf_counter() - t
    return result


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", metavar="ENV_ID", help="compile-time profile of one env")
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    if args.profile:
        run_profile(args.profile, args.top)
        return
    with tempfile.TemporaryDirectory() as cache_dir:
        cold = run_child(cache_dir)
        warm = run_child(cache_dir)
    print(f"{'':28s} {'cold cache':>12s} {'warm cache':>12s}")
    print(f"{'import nmpc_gym + agents':28s} {cold['import_s']:11.2f}s {warm['import_s']:11.2f}s")
    for env_id in (k for k in cold if k.startswith("nmpc_gym/")):
        for key, label in (("env_first_step_s", "first env step"),
                           ("nmpc_first_step_s", "first NMPC step"),
                           ("nmpc_second_step_s", "second NMPC step")):
            print(f"{env_id.split('/')[1] + ' ' + label:28s} {cold[env_id][key]:11.2f}s "
                  f"{warm[env_id][key]:11.2f}s")
    print(f"{'whole process':28s} {cold['process_wall_s']:11.2f}s "
          f"{warm['process_wall_s']:11.2f}s")
    print(json.dumps({"benchmark": "compile_cache", "cold": cold, "warm": warm}))


if __name__ == "__main__":
    main()

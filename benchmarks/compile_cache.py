"""First-call cost of the compiled code in a new process, with and without numba's disk
cache: a process that finds the cache loads the machine code instead of compiling it.

    python benchmarks/compile_cache.py [--serial] [--env ENV_ID ...]
    python benchmarks/compile_cache.py --profile ENV_ID [--top 25]

Runs two child processes one after the other on a fresh, private cache directory
(``NUMBA_CACHE_DIR``): the first compiles and writes the cache, the second reads it
(``--serial``: first a third, on another empty cache, with background compiles off,
``NMPC_GYM_COMPILE_JOBS=1``: everything compiled in the one process, as before they
existed; ``--env``: only these envs, each in a process of its own). Each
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
import sys
for env_id in (sys.argv[1:] or nmpc_gym.ENV_IDS):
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
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, NMPC_GYM_CACHE_DIR=cache_dir,
                   NMPC_GYM_COMPILE_JOBS="1")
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


def run_child(cache_dir: str, env_ids=(), jobs: str | None = None) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, NMPC_GYM_CACHE_DIR=cache_dir)
    if jobs is not None:
        env["NMPC_GYM_COMPILE_JOBS"] = jobs
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CHILD, *env_ids], env=env,
                          capture_output=True, text=True, check=True)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["process_wall_s"] = time.perf_counter() - t
    return result


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", metavar="ENV_ID", help="compile-time profile of one env")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--serial", action="store_true",
                    help="also a cold run with background compiles off")
    ap.add_argument("--env", nargs="+", default=[], metavar="ENV_ID",
                    help="these envs, one process each (default: all in one process)")
    args = ap.parse_args()
    if args.profile:
        run_profile(args.profile, args.top)
        return
    groups = [[e] for e in args.env] or [[]]
    results = []
    for env_ids in groups:
        runs = {}
        if args.serial:
            with tempfile.TemporaryDirectory() as cache_dir:
                runs["cold, one process"] = run_child(cache_dir, env_ids, jobs="1")
        with tempfile.TemporaryDirectory() as cache_dir:
            runs["cold"] = run_child(cache_dir, env_ids)
            runs["warm"] = run_child(cache_dir, env_ids)
        results.append(runs)
        names = list(runs)
        print(f"{'':28s}" + "".join(f"{n:>20s}" for n in names))
        first = runs[names[0]]
        print(f"{'import nmpc_gym + agents':28s}"
              + "".join(f"{runs[n]['import_s']:19.2f}s" for n in names))
        for env_id in (k for k in first if k.startswith("nmpc_gym/")):
            for key, label in (("env_first_step_s", "first env step"),
                               ("nmpc_first_step_s", "first NMPC step"),
                               ("nmpc_second_step_s", "second NMPC step"),
                               ("nmpc_first_two_steps_s", "both NMPC steps")):
                print(f"{env_id.split('/')[1] + ' ' + label:28s}"
                      + "".join(f"{runs[n][env_id][key]:19.2f}s" for n in names))
        print(f"{'whole process':28s}"
              + "".join(f"{runs[n]['process_wall_s']:19.2f}s" for n in names))
    print(json.dumps({"benchmark": "compile_cache", "cpus": os.cpu_count(),
                      "runs": results}))


if __name__ == "__main__":
    main()

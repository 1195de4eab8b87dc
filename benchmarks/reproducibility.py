"""Do seeded NMPC episodes repeat bit for bit across processes, with and without numba's
disk cache?

    python benchmarks/reproducibility.py [--steps 300] [--seeds 0 1]

    python benchmarks/reproducibility.py --episode-hashes [--steps 60] [--seeds 0 1]
                                         [--record FILE | --check FILE]

``--episode-hashes`` runs, in this process, every env's seeded episodes with ``nmpc``,
``nmpc-adaptive`` (:func:`nmpc_gym.agents.registry.make_policy`) and random actions (the
action space seeded with the episode's seed) and prints a SHA-256 of the observations, the
rewards and the actions of each (float64 bytes, all steps); ``--record FILE`` writes them
as JSON, ``--check FILE`` compares them with a recorded file and exits with status 1 when
any differs (a refactoring that must not change the numbers is checked this way).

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


HASH_POLICIES = ("nmpc", "nmpc-adaptive", "random")


def episode_hashes(steps: int, seeds: list[int]) -> dict[str, dict[str, str]]:
    """``"ENV POLICY seed S" -> {"obs", "rewards", "actions": sha256 hex, "steps"}`` of
    seeded episodes of at most ``steps`` steps (see the module docstring)."""
    import hashlib

    import gymnasium as gym
    import numpy as np

    import nmpc_gym
    from nmpc_gym.agents.registry import make_policy

    def digest(rows: list) -> str:
        return hashlib.sha256(np.asarray(rows, dtype=np.float64).tobytes()).hexdigest()

    out: dict[str, dict[str, str]] = {}
    for env_id in nmpc_gym.ENV_IDS:
        for kind in HASH_POLICIES:
            for seed in seeds:
                env = gym.make(env_id)
                policy = None if kind == "random" else make_policy(kind, env)
                env.action_space.seed(seed)
                obs, _ = env.reset(seed=seed)
                observations, rewards, actions = [np.asarray(obs, np.float64)], [], []
                for k in range(steps):
                    if policy is None:
                        a = env.action_space.sample()
                    else:
                        a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
                    obs, reward, terminated, truncated, _ = env.step(a)
                    actions.append(np.asarray(a, np.float64))
                    observations.append(np.asarray(obs, np.float64))
                    rewards.append(float(reward))
                    if terminated or truncated:
                        break
                env.close()
                out[f"{env_id} {kind} seed {seed}"] = {
                    "obs": digest(observations), "rewards": digest(rewards),
                    "actions": digest(actions), "steps": str(len(actions))}
    return out


def run_episode_hashes(steps: int, seeds: list[int], record: str | None,
                       check: str | None) -> None:
    """The ``--episode-hashes`` mode: print, record or check the hashes."""
    got = episode_hashes(steps, seeds)
    for key, h in got.items():
        print(f"{key:48s} obs {h['obs'][:12]} rewards {h['rewards'][:12]} "
              f"actions {h['actions'][:12]} ({h['steps']} steps)")
    if record:
        with open(record, "w") as fh:
            json.dump({"steps": steps, "seeds": seeds, "episodes": got}, fh, indent=1)
    differ = []
    if check:
        with open(check) as fh:
            want = json.load(fh)
        if want["steps"] != steps or want["seeds"] != seeds:
            raise SystemExit(f"{check} holds {want['steps']} steps of seeds {want['seeds']}; "
                             f"run with --steps {want['steps']} --seeds "
                             f"{' '.join(map(str, want['seeds']))}")
        differ = [k for k in want["episodes"] if want["episodes"][k] != got.get(k)]
        for key in differ:
            print(f"DIFFERS: {key}")
        print(f"{len(want['episodes']) - len(differ)} of {len(want['episodes'])} episodes "
              f"equal to {check}")
    print(json.dumps({"benchmark": "reproducibility-hashes", "steps": steps, "seeds": seeds,
                      "differ": differ, "episodes": got}))
    if differ:
        raise SystemExit(1)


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
    ap.add_argument("--episode-hashes", action="store_true",
                    help="hash nmpc, nmpc-adaptive and random episodes in this process")
    ap.add_argument("--record", help="with --episode-hashes: write the hashes to this file")
    ap.add_argument("--check", help="with --episode-hashes: compare with this file")
    args = ap.parse_args()
    if args.steps < 1:
        raise SystemExit("--steps must be at least 1")
    if args.episode_hashes:
        run_episode_hashes(args.steps, args.seeds, args.record, args.check)
        return
    if args.record or args.check:
        raise SystemExit("--record and --check go with --episode-hashes")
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

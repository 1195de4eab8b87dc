"""Steps per second of each nmpc_gym env (made with ``gym.make``, all effects on) next to
Gymnasium's ``Pendulum-v1`` in the same run; ratios >= 1 mean "at least as fast".

    python benchmarks/env_speed.py [--steps 20000] [--repeats 3]

Actions are fixed up front, so no policy runs in the timed loop. Pendulum-v1 gets uniform
random actions. Each nmpc_gym env gets two sequences: "tracking", the actions the classical
baseline of its plant (``nmpc_gym.agents.baselines.baseline_for``) chose in a seeded
episode (replayed with the same seed, the env tracks its reference to the time limit, as in
evaluation and late training; left out for a plant without a baseline); and "random", uniform
random actions (episodes end early by termination, so the figure includes many resets, as
in early training), replayed like the tracking ones: every episode starts with
``reset(seed=0)`` and the same actions, so each env repeats one short episode (the arm's
lasts 9 steps) and pays a reseeding per episode. "stream" is what a training loop does: one
seeded reset, then a fresh uniform random action every step and ``reset()`` without a seed
at each episode end (Pendulum-v1 timed the same way for its ratio). Resets are included in
the timing; each env's reset alone
(``reset(seed=0)`` through ``gym.make``'s wrappers, best of the repeats, mean over 500
calls) is printed too. The last line printed is one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.agents.policy_specs import policy_unavailable
from nmpc_gym.agents.registry import make_policy

#: The target: steps/s with random actions at least this multiple of Pendulum-v1's.
TARGET = 1.0


def tracking_actions(env_id: str, seed: int) -> np.ndarray | None:
    """The actions of the plant's classical baseline over one seeded episode (``None``
    for a plant without one)."""
    env = gym.make(env_id)
    if policy_unavailable("baseline", env.unwrapped.plant_spec) is not None:
        return None
    policy = make_policy("baseline", env)
    obs, _ = env.reset(seed=seed)
    actions, start = [], True
    while True:
        a, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            return np.array(actions, dtype=np.float32)


def steps_per_second(env_id: str, actions: np.ndarray, steps: int, repeats: int,
                     seed: int = 0) -> float:
    """Best of ``repeats`` timings of ``steps`` steps, replaying ``actions`` from a reset
    with ``seed`` at every episode start."""
    env = gym.make(env_id)
    n = len(actions)

    def run(count):
        env.reset(seed=seed)
        i = 0
        for _ in range(count):
            _, _, term, trunc, _ = env.step(actions[i])
            i += 1
            if term or trunc or i == n:
                env.reset(seed=seed)
                i = 0

    run(300)  # warm-up: compilation, caches
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(steps)
        best = max(best, steps / (time.perf_counter() - t0))
    env.close()
    return best


def stream_steps_per_second(env_id: str, actions: np.ndarray, repeats: int,
                            seed: int = 0) -> float:
    """Best of ``repeats`` timings of ``len(actions)`` steps taking the actions in turn
    (never replayed) after one ``reset(seed=seed)``, and ``reset()`` without a seed at
    every episode end, as a training loop does."""
    env = gym.make(env_id)

    def run(acts):
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

    env.reset(seed=seed)
    run(actions[:300])  # warm-up: compilation, caches
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=seed)
        t0 = time.perf_counter()
        run(actions)
        best = max(best, len(actions) / (time.perf_counter() - t0))
    env.close()
    return best


def reset_us(env_id: str, repeats: int, calls: int = 500) -> float:
    """Best of ``repeats`` means of ``calls`` ``reset(seed=0)`` calls [us]."""
    env = gym.make(env_id)
    for _ in range(50):  # warm-up
        env.reset(seed=0)
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            env.reset(seed=0)
        best = min(best, (time.perf_counter() - t0) / calls * 1e6)
    env.close()
    return best


def random_actions(env_id: str, steps: int, seed: int = 0) -> np.ndarray:
    shape = gym.make(env_id).action_space.shape
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(steps,) + shape).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    # Pendulum is timed again right before every nmpc_gym figure and the best of all its
    # timings is the reference, so that a busy machine slows both sides alike.
    pend_actions = random_actions("Pendulum-v1", args.steps)
    pend_runs = []
    tracking, rand = {}, {}
    for env_id in nmpc_gym.ENV_IDS:
        for name, actions in (("tracking", tracking_actions(env_id, 0)),
                              ("random", random_actions(env_id, args.steps))):
            if actions is None:
                continue
            best_env = 0.0
            for _ in range(args.repeats):
                pend_runs.append(steps_per_second("Pendulum-v1", pend_actions, args.steps, 1))
                best_env = max(best_env, steps_per_second(env_id, actions, args.steps, 1))
            (tracking if name == "tracking" else rand)[env_id] = best_env
    pend = max(pend_runs)
    # "stream": a fresh random action every step, unseeded resets (Pendulum the same way)
    pend_stream, stream = 0.0, {}
    for env_id in nmpc_gym.ENV_IDS:
        acts = random_actions(env_id, args.steps, seed=1)
        best_env = 0.0
        for _ in range(args.repeats):
            pend_stream = max(pend_stream, stream_steps_per_second(
                "Pendulum-v1", random_actions("Pendulum-v1", args.steps, seed=1), 1))
            best_env = max(best_env, stream_steps_per_second(env_id, acts, 1))
        stream[env_id] = best_env
    resets = {env_id: reset_us(env_id, args.repeats)
              for env_id in ("Pendulum-v1", *nmpc_gym.ENV_IDS)}
    print(f"Pendulum-v1 (random actions): {pend:.0f} steps/s, "
          f"reset {resets['Pendulum-v1']:.0f} us")
    print(f"Pendulum-v1 (stream of random actions, unseeded resets): {pend_stream:.0f} "
          "steps/s")
    print(f"{'env':26s} {'tracking':>10s} {'ratio':>7s} {'random':>10s} {'ratio':>7s} "
          f"{'stream':>10s} {'ratio':>7s} {'reset us':>9s}")
    for env_id in nmpc_gym.ENV_IDS:
        tr = tracking.get(env_id, float("nan"))
        print(f"{env_id:26s} {tr:10.0f} {tr / pend:7.2f} "
              f"{rand[env_id]:10.0f} {rand[env_id] / pend:7.2f} "
              f"{stream[env_id]:10.0f} {stream[env_id] / pend_stream:7.2f} "
              f"{resets[env_id]:9.0f}")
    print(f"target: random actions (replayed and stream) >= {TARGET:g}x Pendulum-v1")
    for env_id in nmpc_gym.ENV_IDS:
        worst = min(rand[env_id] / pend, stream[env_id] / pend_stream)
        print(f"  {env_id:26s} {'met' if worst >= TARGET else 'missed'} "
              f"(lowest ratio {worst:.2f})")
    summary = {
        "benchmark": "env_speed",
        "steps": args.steps,
        "repeats": args.repeats,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "pendulum_steps_per_second": round(pend, 1),
        "tracking_steps_per_second": {k: round(v, 1) for k, v in tracking.items()},
        "random_steps_per_second": {k: round(v, 1) for k, v in rand.items()},
        "tracking_ratio_to_pendulum": {k: round(v / pend, 3) for k, v in tracking.items()},
        "random_ratio_to_pendulum": {k: round(v / pend, 3) for k, v in rand.items()},
        "pendulum_stream_steps_per_second": round(pend_stream, 1),
        "stream_steps_per_second": {k: round(v, 1) for k, v in stream.items()},
        "stream_ratio_to_pendulum": {k: round(v / pend_stream, 3) for k, v in stream.items()},
        "reset_seeded_us": {k: round(v, 1) for k, v in resets.items()},
        "target_ratio": TARGET,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

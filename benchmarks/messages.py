"""Cost of the real-time control path's messages: encode + decode of a measurement and a
command as binary records (what the processes send) and as JSON (the first format), for
each env's observation size.

    python benchmarks/messages.py [--repeats 2000]

Prints microseconds per encode + decode (best of 5 rounds of ``--repeats`` each); the
last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.cli import int_range
from nmpc_gym.realtime.messages import decode, encode, make_message


def _best_us(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t) / repeats)
    return best * 1e6


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int_range(1), default=2000)
    args = p.parse_args(argv)
    rows = {}
    for env_id in nmpc_gym.ENV_IDS:
        n = gym.make(env_id).observation_space.shape[0]
        obs = np.random.default_rng(0).standard_normal(n)
        meas = make_message("measurement", "plant", seq=10, obs=obs, episode=0,
                            episode_start=False, sim_time=0.02, safe=False)
        as_list = dict(meas, obs=obs.tolist())
        cmd = make_message("command", "controller", seq=10, action=[0.1, -0.2],
                           solve_time=5e-5, compute_time=1e-4, status="converged")
        kind = b"measurement"
        rows[env_id] = {
            "obs_dim": n,
            "measurement_binary_us": _best_us(lambda: decode(encode(meas)), args.repeats),
            "measurement_json_us": _best_us(
                lambda: decode([kind, json.dumps(as_list).encode()]), args.repeats),
            "command_binary_us": _best_us(lambda: decode(encode(cmd)), args.repeats),
            "command_json_us": _best_us(
                lambda: decode([b"command", json.dumps(cmd).encode()]), args.repeats),
        }
    print(f"{'env':26s} {'obs':>4s} {'meas bin':>9s} {'meas json':>9s} {'cmd bin':>8s} "
          f"{'cmd json':>8s}  [us per encode + decode]")
    for env_id, r in rows.items():
        print(f"{env_id:26s} {r['obs_dim']:4d} {r['measurement_binary_us']:9.1f} "
              f"{r['measurement_json_us']:9.1f} {r['command_binary_us']:8.1f} "
              f"{r['command_json_us']:8.1f}")
    result = {"benchmark": "messages", "repeats": args.repeats, "envs": rows}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()

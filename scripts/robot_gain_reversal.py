"""Why every NMPC variant loses the robot at twice the unmodelled effect (``unmodelled@2``).

Prints (1) the turn rate the simulated robot realises for constant turn-rate commands
(no disturbance, no noise) on the default plant, at the scenario's size and at twice it:
at twice the size it peaks below the input limit and falls after it; (2) NMPC + EKF and
NMPC + adaptive EKF on ``unmodelled@2``, development seeds 5000-5007 (not the board's),
as they are and with the turn-rate command capped at the peak (the EKF told the capped
input, ``NMPCPolicy.set_applied_action``). Usage::

    python scripts/robot_gain_reversal.py [--episodes 8] [--seed 5000] [--cap 1.6]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.registry import make_policy
from nmpc_gym.evaluation.episodes import make_env
from nmpc_gym.evaluation.scenarios import get_scenario

ROBOT = "nmpc_gym/MobileRobot-v0"


def realised_turn_rate(scenario: str, commands: np.ndarray) -> np.ndarray:
    """The turn rate [rad/s] each constant command (an action in [0, 1]) realises."""
    kwargs = get_scenario(scenario).make_kwargs(ROBOT)
    kwargs.update(disturbance=False, measurement_noise=False)
    env = gym.make(ROBOT, **kwargs)
    base, out = env.unwrapped, []
    for a in commands:
        env.reset(seed=0)
        theta0 = base.state[2]
        for _ in range(5):
            env.step(np.array([0.0, a], dtype=np.float32))
        out.append((base.state[2] - theta0) / (5 * base.dt))
    env.close()
    return np.array(out)


def episode_rms(policy: str, seed: int, cap: float | None) -> float:
    """Tracking RMSE [m] of one ``unmodelled@2`` episode, the turn-rate action capped at
    ``cap`` (a fraction of the limit; None: not capped)."""
    env = make_env(ROBOT, "unmodelled@2", None, {})
    pol = make_policy(policy, env)
    obs, _ = env.reset(seed=seed)
    start, se, n = True, 0.0, 0
    while True:
        a, _ = pol.predict(obs, episode_start=np.array([start]))
        a = np.asarray(a, dtype=np.float64).copy()
        if cap is not None and abs(a[1]) > cap:
            a[1] = np.clip(a[1], -cap, cap)
            pol.set_applied_action(a)
        obs, _, terminated, truncated, info = env.step(a.astype(np.float32))
        e = np.asarray(info["tracking_error"])
        se, n, start = se + float(e @ e), n + 1, False
        if terminated or truncated:
            env.close()
            return float(np.sqrt(se / n))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--cap", type=float, default=1.6, help="turn-rate cap [rad/s]")
    args = p.parse_args()
    if args.seed < 16:
        p.error("--seed: the board's seeds 0-15 are not for analyses like this one")
    actions = np.linspace(0.0, 1.0, 11)
    env = gym.make(ROBOT)
    limit = float(env.unwrapped.u_high[1])  # the turn-rate limit (symmetric) [rad/s]
    env.close()
    print("turn-rate command [rad/s]:", " ".join(f"{limit * a:5.2f}" for a in actions))
    for scenario in ("default", "unmodelled", "unmodelled@2"):
        rates = realised_turn_rate(scenario, actions)
        print(f"realised, {scenario:<13}", " ".join(f"{r:5.2f}" for r in rates))
    seeds = range(args.seed, args.seed + args.episodes)
    print(f"\nunmodelled@2, seeds {seeds.start}-{seeds.stop - 1}, tracking RMSE [mm]:")
    for policy in ("nmpc", "nmpc-adaptive"):
        for cap in (None, args.cap / limit):
            rms = [episode_rms(policy, s, cap) for s in seeds]
            what = "as it is" if cap is None else f"turn rate capped at {args.cap:g} rad/s"
            print(f"{policy:<14} {what:<32}", " ".join(f"{1e3 * r:6.1f}" for r in rms),
                  f"  median {1e3 * float(np.median(rms)):.1f}", flush=True)


if __name__ == "__main__":
    main()

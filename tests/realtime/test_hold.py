"""The plant's safe "hold" action holds the crane's load against the input disturbance
(what the plant process applies after a controller falls silent)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.realtime.safety import safe_action

HOLD_SECONDS = 10.0
TOLERANCE = 5e-3  # m of load motion


@pytest.mark.parametrize("seed", range(10))
def test_crane_hold_keeps_the_load_for_ten_seconds(seed):
    env = gym.make("nmpc_gym/Crane-v0", max_episode_steps=10**6)
    base = env.unwrapped
    obs, info = env.reset(seed=seed)  # default disturbance: offset, slope and noise on
    # the controller dies at once: from here on only the safe action acts
    hold = base.state.copy()
    load0 = base._tracked(hold)
    worst = 0.0
    for _ in range(int(HOLD_SECONDS / base.dt)):
        action = safe_action(base, base.state, "hold", hold)
        obs, _, terminated, truncated, info = env.step(action)
        assert not terminated, info["termination"]
        worst = max(worst, float(np.linalg.norm(base._tracked(base.state) - load0)))
    assert worst < TOLERANCE, f"load moved {1e3 * worst:.2f} mm"


def test_without_feedback_the_static_torques_let_the_ropes_drift():
    """The check is not vacuous: the static torques alone (no rope feedback) do not hold."""
    env = gym.make("nmpc_gym/Crane-v0", max_episode_steps=10**6)
    base = env.unwrapped
    env.reset(seed=0)
    load0 = base._tracked(base.state)
    drift = 0.0
    for _ in range(int(HOLD_SECONDS / base.dt)):
        u = base.model.static_input(base.state)
        a = np.clip(2 * (u - base.u_low) / (base.u_high - base.u_low) - 1, -1, 1)
        _, _, terminated, _, _ = env.step(a)
        drift = max(drift, float(np.linalg.norm(base._tracked(base.state) - load0)))
        if terminated:
            drift = np.inf
            break
    assert drift > TOLERANCE

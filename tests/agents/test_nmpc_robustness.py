"""NMPCPolicy.predict never raises on a well-formed observation: broken sensors and model
singularities end in a fallback action and a status in ``last_stats``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.agents import NMPCPolicy


@pytest.mark.parametrize("stuck_value", [0.0, -1e6])
def test_crane_stuck_sensor_does_not_raise(stuck_value):
    env = gym.make("nmpc_gym/Crane-v0")
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    sl = env.unwrapped.measurement_slice
    statuses = set()
    start = True
    for k in range(120):
        seen = obs.copy()
        if 20 <= k < 60:  # all encoders stuck at one finite value for 40 samples
            seen[sl] = stuck_value
        action, _ = policy.predict(seen, episode_start=np.array([start]))
        start = False
        assert action.shape == (2,) and np.all(np.isfinite(action))
        assert np.all(np.abs(action) <= 1.0)
        statuses.add(policy.last_stats[0]["estimator"])
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    # the stuck sensor was noticed: outliers rejected or the filter restarted
    assert statuses & {"rejected_outlier", "reinitialised", "restarted_from_reference"}


def test_start_from_an_impossible_measurement_uses_the_reference():
    env = gym.make("nmpc_gym/Crane-v0")
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=3)
    bad = obs.copy()
    bad[env.unwrapped.measurement_slice] = 0.0  # no crane geometry has L1 = L2 + L3 = 0
    action, _ = policy.predict(bad, episode_start=np.array([True]))
    assert np.all(np.isfinite(action))
    assert policy.last_stats[0]["estimator"] == "restarted_from_reference"


def test_settings_of_another_plant_are_refused():
    from nmpc_gym.agents.ocp import settings_for

    env = gym.make("nmpc_gym/Arm-v0")
    with pytest.raises(ValueError, match="settings are sized for"):
        NMPCPolicy.for_env(env, settings=settings_for("mobile_robot"))

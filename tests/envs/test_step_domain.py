"""A step whose integration fails ends the episode with a reason instead of raising."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import nmpc_gym


def _raise(*args):
    raise ZeroDivisionError("float division by zero")


def test_a_failed_integration_ends_the_episode_as_divergence():
    for env_id in nmpc_gym.ENV_IDS:
        env = gym.make(env_id).unwrapped
        obs, _ = env.reset(seed=1)
        env.step(np.zeros(2))  # binds the compiled step
        x_before = env.state.copy()
        env._step_kernel = _raise  # what a model singularity inside the kernel does
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        assert terminated and not truncated
        assert info["termination"] == "numerical_divergence"
        np.testing.assert_array_equal(info["state"], x_before)
        assert obs.shape == env.observation_space.shape and np.all(np.isfinite(obs))
        assert reward <= -env.termination_penalty
        np.testing.assert_allclose(info["reference"], env._ref_table[env._k])

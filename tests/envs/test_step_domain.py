"""A step whose integration fails ends the episode with a reason instead of raising."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym


def _raise(*args):
    raise ZeroDivisionError("float division by zero")


@pytest.mark.parametrize("mode", ["dense", "cost"])
def test_a_failed_integration_ends_the_episode_as_divergence(mode):
    for env_id in nmpc_gym.ENV_IDS:
        env = gym.make(env_id, reward=mode).unwrapped
        obs, _ = env.reset(seed=1)
        env.step(np.zeros(2))  # binds the compiled step
        x_before = env.state.copy()
        env._step_kernels = {np.dtype(np.float64): _raise}  # what a model singularity does
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        assert terminated and not truncated
        assert info["termination"] == "numerical_divergence"
        np.testing.assert_array_equal(info["state"], x_before)
        assert obs.shape == env.observation_space.shape and np.all(np.isfinite(obs))
        if mode == "cost":
            assert reward <= -env.termination_penalty
        else:  # no cliff: the effort term only
            assert -0.01 <= reward <= 0.0
        np.testing.assert_allclose(info["reference"], env._ref_table[env._k])


def test_states_never_leave_the_model_domain_under_bang_bang_and_random_actions():
    """A short soak (benchmarks/soak.py runs 1e6 steps per env and mode): strong
    disturbance and noise, saturated and random actions, resets included."""
    from benchmarks.soak import soak

    for env_id in nmpc_gym.ENV_IDS:
        for mode in ("bang-bang", "random"):
            result = soak(env_id, 3000, mode, seed=7)
            assert result["problems"] == {}, (env_id, mode, result)
            assert result["episodes"] >= 1


def test_a_state_beyond_the_bounds_ends_the_episode_at_the_last_state_inside():
    env = gym.make("nmpc_gym/Crane-v0").unwrapped
    env.reset(seed=0)
    x0 = env.state.copy()
    # tighten the packed state bounds (they sit just before the params, see
    # nmpc_gym.envs._kernels.pack_static) to the rest state's rope lengths: released
    # winches pay the ropes out beyond them within one step
    nx, n_p = x0.size, env._p.size
    env._static[-(n_p + nx):-n_p] = np.concatenate([np.abs(x0[:3]) + 1e-9, [10.0] * 3])
    obs, _, terminated, _, info = env.step(-np.ones(2))
    assert terminated and info["termination"] == "numerical_divergence"
    np.testing.assert_array_equal(info["state"], x0)


def test_env_friction_vocabulary():
    from nmpc_gym.plants.spec import DEFAULT

    for env_id in nmpc_gym.ENV_IDS:
        default = gym.make(env_id, friction=DEFAULT).unwrapped
        true_ = gym.make(env_id, friction=True).unwrapped
        assert default.friction_params is not None
        assert default.friction_params == true_.friction_params
        np.testing.assert_array_equal(default._fp, true_._fp)
        for off in (None, False):
            env = gym.make(env_id, friction=off).unwrapped
            assert env.friction_params is None and not env.friction_enabled

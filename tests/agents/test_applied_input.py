"""The applied-input hook of NMPCPolicy: an EKF told the input really applied does not
take a change of the NMPC's action for a disturbance (the residual-on-NMPC mix needs it)."""

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.scaling import action_to_input

ARM = "nmpc_gym/Arm-v0"
STEPS = 150
OFFSET = np.array([0.08, -0.08])  # a constant residual on the action, of 2 in [-1, 1]


def _mean_disturbance(offset, hook: bool) -> np.ndarray:
    env = gym.make(ARM, disturbance=False, measurement_noise=False)
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=3)
    start = True
    d_hat = []
    for k in range(STEPS):
        a, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        applied = np.clip(a + offset, -1.0, 1.0)
        if hook:
            policy.set_applied_action(applied)
        obs, *_ = env.step(applied.astype(np.float32))
        if k >= STEPS // 2:
            d_hat.append(policy.estimator().d_hat.copy())
    env.close()
    return np.mean(d_hat, axis=0)


def test_a_constant_residual_does_not_move_the_disturbance_estimate():
    env = gym.make(ARM)
    lo, hi = env.unwrapped.plant_spec.u_low, env.unwrapped.plant_spec.u_high
    env.close()
    r = action_to_input(OFFSET, lo, hi) - action_to_input(np.zeros(2), lo, hi)  # N*m
    base = _mean_disturbance(np.zeros(2), hook=True)
    told = _mean_disturbance(OFFSET, hook=True)
    untold = _mean_disturbance(OFFSET, hook=False)
    # untold: the EKF explains the residual as a disturbance of the residual's size
    assert np.all(np.abs((untold - base) - r) < 0.3 * np.abs(r)), (untold - base, r)
    # told: the estimate stays where it is without a residual
    assert np.all(np.abs(told - base) < 0.1 * np.abs(r)), (told - base, r)


def test_the_hook_checks_its_input():
    env = gym.make(ARM)
    policy = NMPCPolicy.for_env(env)
    with pytest.raises(ValueError, match="call predict"):
        policy.set_applied_action(np.zeros(2))
    obs, _ = env.reset(seed=0)
    policy.predict(obs, episode_start=np.array([True]))
    with pytest.raises(ValueError, match="2 finite numbers"):
        policy.set_applied_action(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        policy.set_applied_input(np.array([np.nan, 0.0]))
    with pytest.raises(TypeError, match="must be an int"):
        policy.set_applied_input(np.zeros(2), i=0.5)
    policy.set_applied_input(np.array([1e6, -1e6]))  # clipped to the limits
    u = policy._memory[0]["u"]
    assert np.allclose(u, [env.unwrapped.plant_spec.u_high[0], env.unwrapped.plant_spec.u_low[1]])
    env.close()

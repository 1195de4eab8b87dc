"""The closed-loop claims of the NMPC over more seeds (``scripts/test.sh -m slow``)."""

import gymnasium as gym
import numpy as np
import pytest

from nmpc_gym.agents import NMPCPolicy
from tests.agents.test_nmpc import closed_loop, rms

SEEDS = range(2, 10)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_arm_rms_below_10_mrad_after_the_first_second(seed):
    env = gym.make("nmpc_gym/Arm-v0")
    infos, _, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    skip = int(round(1.0 / env.unwrapped.dt))
    assert not terminated
    assert rms([i["tracking_error"] for i in infos[skip:]]) < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_crane_ends_within_2_mm_without_overshoot(seed):
    env = gym.make("nmpc_gym/Crane-v0")
    infos, _, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    assert not terminated
    ref = env.unwrapped.reference
    start, goal = np.array(ref.start), np.array(ref.goal)
    distance = np.linalg.norm(goal - start)
    load = np.array([i["reference"][:2] + i["tracking_error"] for i in infos])
    assert ((load - start) @ (goal - start) / distance).max() - distance < 0.01 * distance
    assert np.linalg.norm(load[-1] - goal) < 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_mobile_robot_rms_below_2_cm(seed):
    env = gym.make("nmpc_gym/MobileRobot-v0")
    infos, _, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    assert not terminated
    assert rms([i["tracking_error"] for i in infos]) < 0.02

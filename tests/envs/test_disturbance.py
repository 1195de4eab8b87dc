"""The input disturbance's per-episode draws: the paper's uniform ranges, drawn exactly as
numpy's ``Generator.uniform`` draws them (so a seeded episode is the same episode)."""

from __future__ import annotations

import numpy as np
import pytest

from nmpc_gym.envs.disturbance import DisturbanceSpec, InputDisturbance

SPEC = DisturbanceSpec((1.0e-3, 1.5e-3, 2.0), (2e-4, 3e-4, 0.5), (1e-4, 1e-4, 0.1))


@pytest.mark.parametrize("seed", range(20))
def test_draws_are_numpys_uniform_draws(seed):
    dist = InputDisturbance(SPEC)
    rng, ref = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(50):
        dist.reset(rng)
        d0, d1 = np.array(SPEC.offset_max), np.array(SPEC.slope_max)
        np.testing.assert_array_equal(dist.offset, ref.uniform(-d0, d0))
        np.testing.assert_array_equal(dist.slope, ref.uniform(-d1, d1))
    # the generators are in the same state afterwards
    assert rng.random() == ref.random()


def test_draws_stay_in_their_ranges_and_cover_them():
    dist = InputDisturbance(SPEC)
    rng = np.random.default_rng(1)
    draws = []
    for _ in range(4000):
        dist.reset(rng)
        draws.append(np.concatenate([dist.offset, dist.slope]))
    draws = np.array(draws)
    bound = np.concatenate([SPEC.offset_max, SPEC.slope_max])
    assert np.all(np.abs(draws) <= bound)
    assert np.all(draws.max(0) > 0.95 * bound) and np.all(draws.min(0) < -0.95 * bound)
    np.testing.assert_allclose(draws.mean(0) / bound, 0.0, atol=0.05)


def test_given_values_and_a_disabled_disturbance():
    dist = InputDisturbance(SPEC)
    dist.reset(np.random.default_rng(0), offset=[1.0, 2.0, 3.0], slope=[0.0, -1.0, 0.5])
    np.testing.assert_array_equal(dist.offset, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(dist.slope, [0.0, -1.0, 0.5])
    off = InputDisturbance(SPEC, enabled=False)
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    off.reset(rng)
    np.testing.assert_array_equal(off.offset, np.zeros(3))
    np.testing.assert_array_equal(off.slope, np.zeros(3))
    assert rng.bit_generator.state == state  # nothing drawn


@pytest.mark.parametrize("seed", range(10))
def test_env_draws_with_array_bounds_are_numpys_uniform_draws(seed):
    """The crane's random workspace points and the robot's start offset draw what
    ``np_random.uniform`` with array bounds draws (two generators, same seed)."""
    import gymnasium as gym

    from nmpc_gym.plants.crane.reference import CRANE_WORKSPACE as ws

    crane = gym.make("nmpc_gym/Crane-v0").unwrapped
    crane.reset(seed=seed)
    ref = np.random.Generator(type(crane.np_random.bit_generator)())
    ref.bit_generator.state = crane.np_random.bit_generator.state
    for _ in range(20):
        np.testing.assert_array_equal(
            crane._random_point(),
            ref.uniform([ws.x_min, ws.z_min], [ws.x_max, ws.z_max]))
    robot = gym.make("nmpc_gym/MobileRobot-v0").unwrapped
    robot.reset(seed=seed)
    ref.bit_generator.state = robot.np_random.bit_generator.state
    path = robot.reference
    for _ in range(20):
        expected = path.sample(0.0)[0, :3] + ref.uniform([-0.05, -0.05, -0.1],
                                                         [0.05, 0.05, 0.1])
        np.testing.assert_array_equal(robot._initial_state(path, path.sample(0.0)[0]),
                                      expected)


def test_uniform_helper_is_numpys_scalar_uniform_bit_for_bit():
    """``_random.uniform`` (one ``rng.random(n)`` draw, scaled) against one scalar
    ``Generator.uniform(lo, hi)`` per entry, over many draws and assorted bounds."""
    from nmpc_gym._random import uniform

    low = (-5.0, -0.2, 0.7, -np.pi, 0.012, -0.1, 1e-9)
    high = (5.0, 0.2, 1.3, np.pi, 0.268, 0.3, 2e-9)
    rng, ref = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(5000):
        got = uniform(rng, low, high)
        want = np.array([ref.uniform(lo, hi) for lo, hi in zip(low, high)])
        np.testing.assert_array_equal(got, want)
    assert rng.random() == ref.random()

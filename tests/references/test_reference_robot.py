"""The reference mobile robot against independent truth: adaptive quadrature of its
velocity, the unicycle kinematics by finite differences, and the closed-form heading."""

import numpy as np
import pytest
from scipy.integrate import quad

from nmpc_gym.plants.mobile_robot.reference import ReferenceRobot

ROBOTS = [ReferenceRobot(), ReferenceRobot.random(np.random.default_rng(3)),
          ReferenceRobot(start=(1.0, -2.0, 0.7), a_v=0.1, phi_v=1.0, a_w=1.2, phi_w=-2.0)]


def _velocity(robot, t):
    v = robot.v0 + robot.a_v * np.sin(robot.w_v * t + robot.phi_v)
    th = robot.start[2] - robot.a_w / robot.w_w * (
        np.cos(robot.w_w * t + robot.phi_w) - np.cos(robot.phi_w))
    return v * np.cos(th), v * np.sin(th)


@pytest.mark.parametrize("robot", ROBOTS)
def test_positions_equal_the_integral_of_the_velocity(robot):
    t = np.array([0.0, 1e-3, 0.05, 0.1, 0.2999, 1.234, 7.7, 19.99, 40.0])
    rows = robot.sample(t)
    for ti, row in zip(t, rows):
        x = robot.start[0] + quad(lambda s: _velocity(robot, s)[0], 0.0, ti, limit=400,
                                  epsabs=1e-12, epsrel=1e-12)[0]
        y = robot.start[1] + quad(lambda s: _velocity(robot, s)[1], 0.0, ti, limit=400,
                                  epsabs=1e-12, epsrel=1e-12)[0]
        np.testing.assert_allclose(row[:2], [x, y], rtol=0, atol=1e-10)


@pytest.mark.parametrize("robot", ROBOTS)
def test_rows_obey_the_unicycle_kinematics(robot):
    t = np.linspace(0.5, 30.0, 57)
    h = 1e-5
    rows, plus, minus = robot.sample(t), robot.sample(t + h), robot.sample(t - h)
    rate = (plus - minus) / (2 * h)
    x, y, th, v, w = rows.T
    np.testing.assert_allclose(rate[:, 0], v * np.cos(th), atol=1e-8)
    np.testing.assert_allclose(rate[:, 1], v * np.sin(th), atol=1e-8)
    np.testing.assert_allclose(rate[:, 2], w, atol=1e-8)
    np.testing.assert_allclose(rows[:, 3], robot.v0 + robot.a_v * np.sin(
        robot.w_v * t + robot.phi_v), rtol=0, atol=1e-15)


def test_sampling_order_and_chunks_do_not_matter():
    """The positions at the panel knots are computed on demand; samples drawn in another
    order (so the knots grow in other chunks) agree to rounding."""
    t = np.arange(2000) * 0.02
    whole = ReferenceRobot().sample(t)
    robot = ReferenceRobot()
    parts = [robot.sample(t[i : i + 137]) for i in range(0, t.size, 137)]
    np.testing.assert_allclose(np.concatenate(parts), whole, rtol=0, atol=1e-12)
    shuffled = np.random.default_rng(0).permutation(t.size)
    np.testing.assert_allclose(ReferenceRobot().sample(t[shuffled]), whole[shuffled],
                               rtol=0, atol=1e-12)


def test_scalar_and_empty_times():
    robot = ReferenceRobot()
    np.testing.assert_array_equal(robot.sample(0.0), [[0.0, 0.0, 0.0, 0.5, 0.0]])
    assert robot.sample(np.array([])).shape == (0, 5)


@pytest.mark.parametrize("t", [-0.1, np.nan, np.inf, [0.0, -1e-9]])
def test_refuses_times_outside_its_domain(t):
    with pytest.raises(ValueError, match="finite t >= 0"):
        ReferenceRobot().sample(t)

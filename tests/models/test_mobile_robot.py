import numpy as np
import pytest

from nmpc_gym.models.friction import LinearFrictionParams, friction_arrays
from nmpc_gym.plants.mobile_robot.model import (
    MobileRobotModel,
    default_drive_friction,
    robot_plant_step,
    robot_realised_input,
)
from tests.helpers import central_difference_jacobian


def test_f_is_unicycle():
    m = MobileRobotModel()
    x = np.array([1.0, 2.0, 0.7])
    u = np.array([0.5, -0.3])
    np.testing.assert_allclose(m.f(x, u), [0.5 * np.cos(0.7), 0.5 * np.sin(0.7), -0.3])


def test_jacobians_match_finite_differences():
    m = MobileRobotModel()
    rng = np.random.default_rng(0)
    for _ in range(10):
        x, u = rng.normal(size=3), rng.normal(size=2)
        A, B = m.jacobians(x, u)
        fd_a = central_difference_jacobian(lambda z, u=u: m.f(z, u), x)
        fd_b = central_difference_jacobian(lambda w, x=x: m.f(x, w), u)
        np.testing.assert_allclose(A, fd_a, atol=1e-8)
        np.testing.assert_allclose(B, fd_b, atol=1e-8)


def test_plant_step_matches_circle():
    """Constant (v, omega) without friction drives an exact circular arc."""
    m = MobileRobotModel()
    fk, fp = friction_arrays(LinearFrictionParams.zero(2))
    v, w, T = 0.5, 0.4, 0.02
    x = np.zeros(3)
    for _ in range(100):
        x = robot_plant_step(x, np.array([v, w]), m.p, fk, fp, T, 2)
    t = 100 * T
    exact = [v / w * np.sin(w * t), v / w * (1 - np.cos(w * t)), w * t]
    np.testing.assert_allclose(x, exact, atol=1e-9)


def test_friction_reduces_speed_without_reversing():
    fk, fp = friction_arrays(default_drive_friction())
    for v in np.linspace(-1, 1, 41):
        for w in (-1.0, 0.003, 1.5):
            out = robot_realised_input(np.array([v, w]), fk, fp)
            for cmd, real in zip((v, w), out):
                assert abs(real) <= abs(cmd) + 1e-15
                assert real * cmd >= 0


def test_wheel_speeds():
    m = MobileRobotModel()
    wr, wl = m.wheel_speeds([0.5, 1.0])
    assert wr > wl
    np.testing.assert_allclose(0.5 * (wr + wl) * m.params.r, 0.5)


def test_bad_input():
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        MobileRobotModel().f(np.zeros(2), np.zeros(2))


def test_plant_step_equals_rk4_on_f():
    from nmpc_gym.plants.mobile_robot.model import robot_f

    m = MobileRobotModel()
    fk, fp = friction_arrays(default_drive_friction())
    x = np.array([0.3, -0.2, 1.1])
    u = np.array([0.6, -1.3])
    w = robot_realised_input(u, fk, fp)
    dt, n = 0.02, 3
    h = dt / n
    xr = x.copy()
    for _ in range(n):
        k1 = robot_f(xr, w, m.p)
        k2 = robot_f(xr + 0.5 * h * k1, w, m.p)
        k3 = robot_f(xr + 0.5 * h * k2, w, m.p)
        k4 = robot_f(xr + h * k3, w, m.p)
        xr = xr + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(robot_plant_step(x, u, m.p, fk, fp, dt, n), xr,
                               rtol=1e-13, atol=1e-14)

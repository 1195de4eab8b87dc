import numpy as np
import pytest
import sympy as sp

from nmpc_gym.models.friction import (
    LinearFrictionParams,
    friction_arrays,
    no_friction,
    regressor,
)
from nmpc_gym.plants.arm.model import ArmModel, ArmParams, arm_plant_rhs, default_arm_friction
from tests.helpers import central_difference_jacobian


def euler_lagrange_arm(params: ArmParams):
    """Independent derivation of the 2-link arm from its Lagrangian (angles from the
    horizontal), returning a numeric function (q, dq, tau) -> ddq."""
    q1, q2, dq1, dq2 = sp.symbols("q1 q2 dq1 dq2")
    t1, t2 = sp.symbols("tau1 tau2")
    P = params
    # centre-of-mass positions
    x1, y1 = P.lc1 * sp.cos(q1), P.lc1 * sp.sin(q1)
    x2 = P.l1 * sp.cos(q1) + P.lc2 * sp.cos(q1 + q2)
    y2 = P.l1 * sp.sin(q1) + P.lc2 * sp.sin(q1 + q2)
    qs, dqs = [q1, q2], [dq1, dq2]

    def vel(e):
        return sum(sp.diff(e, qi) * dqi for qi, dqi in zip(qs, dqs))

    T = (
        sp.Rational(1, 2) * P.m1 * (vel(x1) ** 2 + vel(y1) ** 2)
        + sp.Rational(1, 2) * P.m2 * (vel(x2) ** 2 + vel(y2) ** 2)
        + sp.Rational(1, 2) * P.I1 * dq1**2
        + sp.Rational(1, 2) * P.I2 * (dq1 + dq2) ** 2
    )
    V = P.g * (P.m1 * y1 + P.m2 * y2)
    L = T - V
    ddq = sp.symbols("ddq1 ddq2")
    eqs = []
    for qi, dqi, tau in zip(qs, dqs, (t1, t2)):
        dL_ddq = sp.diff(L, dqi)
        ddt = sum(sp.diff(dL_ddq, qj) * dqj for qj, dqj in zip(qs, dqs)) + sum(
            sp.diff(dL_ddq, dqj) * a for dqj, a in zip(dqs, ddq)
        )
        eqs.append(sp.Eq(ddt - sp.diff(L, qi), tau))
    sol = sp.solve(eqs, ddq, dict=True)[0]
    return sp.lambdify((q1, q2, dq1, dq2, t1, t2), [sol[ddq[0]], sol[ddq[1]]], "numpy")


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1)


@pytest.mark.parametrize("params", [ArmParams(), ArmParams(m2=2.0, I1=0.3, lc2=0.4, l1=0.8)])
def test_matches_euler_lagrange(params, rng):
    ddq_ref = euler_lagrange_arm(params)
    model = ArmModel(params)
    for _ in range(20):
        x = rng.uniform([-np.pi, -np.pi, -3, -3], [np.pi, np.pi, 3, 3])
        u = rng.uniform(-100, 100, size=2)
        expected = np.array(ddq_ref(*x, *u), dtype=float)
        np.testing.assert_allclose(model.f(x, u)[2:], expected, rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(model.f(x, u)[:2], x[2:])


def test_paper_alphas():
    a = ArmParams().alpha
    # alpha1 = 5*0.25 + 5*(1 + 0.25) + 2 = 9.5, alpha2 = 2.5, alpha3 = 2.25,
    # alpha4 = 9.81*(2.5 + 5) = 73.575, alpha5 = 9.81*2.5 = 24.525
    np.testing.assert_allclose(a, [9.5, 2.5, 2.25, 73.575, 24.525])


def test_jacobians_match_finite_differences(rng):
    model = ArmModel()
    for _ in range(20):
        x = rng.uniform([-np.pi, -np.pi, -4, -4], [np.pi, np.pi, 4, 4])
        u = rng.uniform(-150, 150, size=2)
        A, B = model.jacobians(x, u)
        np.testing.assert_allclose(
            A, central_difference_jacobian(lambda z, u=u: model.f(z, u), x), rtol=1e-6, atol=1e-6
        )
        np.testing.assert_allclose(
            B, central_difference_jacobian(lambda w, x=x: model.f(x, w), u), rtol=1e-6, atol=1e-8
        )


def test_energy_conserved_without_input_and_friction():
    from scipy.integrate import solve_ivp

    model = ArmModel()
    x0 = np.array([0.3, -0.5, 1.0, -2.0])
    sol = solve_ivp(lambda t, x: model.f(x, np.zeros(2)), (0, 5), x0, rtol=1e-11, atol=1e-12)
    e = [model.energy(x) for x in sol.y.T]
    assert np.ptp(e) < 1e-6 * max(1.0, abs(e[0]))


def test_gravity_compensation_holds_arm():
    model = ArmModel()
    q = np.array([0.4, -1.1])
    x = np.array([*q, 0.0, 0.0])
    np.testing.assert_allclose(model.f(x, model.gravity(q)), np.zeros(4), atol=1e-12)


def test_inverse_dynamics_is_inverse_of_f(rng):
    model = ArmModel()
    q, dq, ddq = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
    tau = model.inverse_dynamics(q, dq, ddq)
    np.testing.assert_allclose(model.f([*q, *dq], tau)[2:], ddq, rtol=1e-12, atol=1e-12)


def test_plant_rhs_subtracts_friction():
    model = ArmModel()
    fr = default_arm_friction()
    fk, fp = friction_arrays(fr)
    x = np.array([0.1, 0.2, 0.5, -0.3])
    u = np.array([10.0, -5.0])
    # the friction torque by the regressor of eq. (18), independent of the kernel
    h = (regressor(x[2:], fr) * fr.theta()).sum(-1)
    np.testing.assert_allclose(arm_plant_rhs(x, u, model.p, fk, fp), model.f(x, u - h),
                               rtol=1e-13)
    zk, zero = no_friction(2)
    np.testing.assert_array_equal(arm_plant_rhs(x, u, model.p, zk, zero), model.f(x, u))
    zk2, zero2 = friction_arrays(LinearFrictionParams.zero(2))
    np.testing.assert_array_equal(arm_plant_rhs(x, u, model.p, zk2, zero2), model.f(x, u))


@pytest.mark.parametrize(
    "kwargs, exc",
    [({"m1": -1.0}, ValueError), ({"g": float("nan")}, ValueError), ({"l1": "1"}, TypeError)],
)
def test_bad_params(kwargs, exc):
    with pytest.raises(exc):
        ArmParams(**kwargs)


@pytest.mark.parametrize(
    "x, u, exc",
    [
        (np.zeros(3), np.zeros(2), ValueError),
        (np.zeros(4), np.zeros(3), ValueError),
        (np.array([0, 0, np.nan, 0]), np.zeros(2), ValueError),
        (np.array(["a", "b", "c", "d"]), np.zeros(2), TypeError),
    ],
)
def test_bad_inputs(x, u, exc):
    with pytest.raises(exc):
        ArmModel().f(x, u)


def test_params_type_checked():
    with pytest.raises(TypeError, match="ArmParams"):
        ArmModel(params={"m1": 5})


def test_scalar_plant_step_equals_rk4_on_plant_rhs():
    """The allocation-free simulator step is RK4 on arm_plant_rhs."""
    from nmpc_gym.plants.arm.model import arm_plant_step

    model = ArmModel()
    fk, fp = friction_arrays(default_arm_friction())
    x = np.array([0.2, -0.4, 0.8, -0.05])
    u = np.array([60.0, 10.0])
    dt, n = 0.025, 5
    h = dt / n
    xr = x.copy()
    for _ in range(n):
        k1 = arm_plant_rhs(xr, u, model.p, fk, fp)
        k2 = arm_plant_rhs(xr + 0.5 * h * k1, u, model.p, fk, fp)
        k3 = arm_plant_rhs(xr + 0.5 * h * k2, u, model.p, fk, fp)
        k4 = arm_plant_rhs(xr + h * k3, u, model.p, fk, fp)
        xr = xr + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(arm_plant_step(x, u, model.p, fk, fp, dt, n), xr,
                               rtol=1e-12, atol=1e-12)


def test_safe_input_is_gravity_minus_brake_within_the_limits_and_checks_x():
    from nmpc_gym.plants.arm.model import ARM_BRAKE_GAINS, ARM_SPEC_LIMITS, ArmModel, ArmParams
    from nmpc_gym.plants.spec import get_plant

    spec, params = get_plant("arm"), ArmParams()
    model = ArmModel(params)
    rng = np.random.default_rng(0)
    clipped = 0
    for _ in range(200):
        x = np.concatenate([rng.uniform(-np.pi, np.pi, 2), rng.uniform(-20.0, 20.0, 2)])
        expected = np.clip(model.gravity(x[:2]) - np.asarray(ARM_BRAKE_GAINS) * x[2:],
                           ARM_SPEC_LIMITS[0], ARM_SPEC_LIMITS[1])
        u = spec.safety.safe_input(params, x)
        np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)
        clipped += bool(np.any(np.abs(u) >= np.asarray(ARM_SPEC_LIMITS[1])))
    assert clipped > 10  # the limits were exercised
    for bad in ([0.0, 0.0, np.nan, 0.0], [0.0, 0.0, 0.0]):
        with pytest.raises(ValueError, match="4 finite numbers"):
            spec.safety.safe_input(params, bad)

"""Tests of the extended Kalman filter and the augmented estimation models.

Numbers seen when the tolerances below were chosen (seeds 0-2 of each env, default
estimator settings):

- wrong initial estimate, everything on (friction, disturbance, noise): after 1 s the arm's
  velocity error RMS is 0.007-0.012 rad/s (from 0.5 rad/s), angles 4e-4 rad; the crane's
  L2/L3 errors 2-3e-5 m (from 5e-3 m), rates 1.5-3e-4 m/s (from 1e-2 m/s); the robot's
  pose 1.2e-3 m and 1.6e-3 rad (from 0.05 m and 0.1 rad).
- constant input disturbance (friction off, small white part): mean estimate over the last
  third of the episode within 0.4 % (arm), 4.5 % / 0.3 % (crane d1 / d2, d1 is the small
  torque of the "horizontal" rope), 0.9 % (robot) of d0.
- ramp disturbances with the "constant_plus_linear" model: rate estimates within 5 % of the
  slope; the "constant" model lags by 0.2-0.7 s of slope instead.
"""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import chi2

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.augmented import make_augmented_model
from nmpc_gym.agents.ekf import ExtendedKalmanFilter, UpdateResult
from nmpc_gym.agents.estimation import (
    DISTURBANCE_MODELS,
    EstimatorSettings,
    default_settings,
    make_estimator,
)
from nmpc_gym.agents.initial_estimate import initial_estimate, split_estimate
from nmpc_gym.models.friction import LinearFrictionParams, regressor
from nmpc_gym.plants.arm.baseline import ComputedTorquePD
from nmpc_gym.plants.arm.model import ArmModel, ArmParams
from nmpc_gym.plants.crane.baseline import FlatnessFeedforward
from nmpc_gym.plants.crane.dynamics import crane_f
from nmpc_gym.plants.crane.kinematics import crane_rest_split
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.mobile_robot.baseline import ReferenceFeedforward
from nmpc_gym.plants.spec import DEFAULT, get_plant
from tests.helpers import (
    check_augmented_jacobians,
    random_takagi_sugeno,
    takagi_sugeno_torque,
)

#: The paper's plants (the closed-loop tests below have numbers for these).
PAPER_PLANTS = ("arm", "crane", "mobile_robot")
SAMPLE_TIME = {"arm": 0.025, "crane": 0.002, "mobile_robot": 0.02}

ENV_IDS = {
    "arm": "nmpc_gym/Arm-v0",
    "crane": "nmpc_gym/Crane-v0",
    "mobile_robot": "nmpc_gym/MobileRobot-v0",
}
POLICIES = {
    "arm": ComputedTorquePD,
    "crane": FlatnessFeedforward,
    "mobile_robot": ReferenceFeedforward,
}


# --------------------------------------------------------------------------------------
# a linear test system
# --------------------------------------------------------------------------------------
def linear_system(seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, 3))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))  # stable
    B = rng.normal(size=(3, 1))
    C = rng.normal(size=(2, 3))
    G = rng.normal(size=(3, 3))
    Q = 0.01 * G @ G.T + 1e-3 * np.eye(3)
    R = np.diag([0.04, 0.09])
    return A, B, C, Q, R


def linear_filter(A, B, C, Q, R, x0, P0, **kw):
    return ExtendedKalmanFilter(
        lambda x, u: (A @ x + B @ np.atleast_1d(u), A),
        lambda x: (C @ x, C),
        x0, P0, Q, R, **kw,
    )


def test_ekf_on_linear_plant_equals_textbook_kalman_filter():
    A, B, C, Q, R = linear_system()
    rng = np.random.default_rng(1)
    x_true = rng.normal(size=3)
    x0 = np.zeros(3)
    P0 = np.eye(3)
    ekf = linear_filter(A, B, C, Q, R, x0, P0, gate=None)
    x, P = x0.copy(), P0.copy()
    for _ in range(50):
        u = rng.normal(size=1)
        x_true = A @ x_true + B @ u + rng.multivariate_normal(np.zeros(3), Q)
        y = C @ x_true + rng.multivariate_normal(np.zeros(2), R)
        # textbook KF, standard form
        x = A @ x + B @ u
        P = A @ P @ A.T + Q
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        nu = y - C @ x
        x = x + K @ nu
        P = (np.eye(3) - K @ C) @ P
        ekf.predict(u)
        res = ekf.update(y)
        assert res.status == "ok" and not res.forced
        np.testing.assert_allclose(res.innovation, nu, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(res.nis, nu @ np.linalg.solve(S, nu), rtol=1e-10)
        np.testing.assert_allclose(ekf.x, x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(ekf.P, P, rtol=1e-10, atol=1e-12)


def test_joseph_form_keeps_covariance_symmetric_positive_definite():
    """A nearly noise-free, badly scaled problem over 1000 steps (P from 1e4 down to
    1e-12; the standard form ``(I - K H) P`` loses definiteness in round-off on it)."""
    A, B, C, _, _ = linear_system(2)
    Q = 1e-12 * np.eye(3)
    R = 1e-10 * np.eye(2)
    ekf = linear_filter(A, B, C, Q, R, np.zeros(3), 1e4 * np.eye(3), gate=None)
    rng = np.random.default_rng(3)
    x_true = np.ones(3)
    for _ in range(1000):
        u = rng.normal(size=1)
        x_true = A @ x_true + B @ u
        ekf.predict(u)
        assert ekf.update(C @ x_true + 1e-5 * rng.normal(size=2)).status == "ok"
        P = ekf.P
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P)[0] > 0.0
    assert np.all(np.isfinite(ekf.x))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_measurement_is_rejected_without_state_change(bad):
    A, B, C, Q, R = linear_system()
    ekf = linear_filter(A, B, C, Q, R, np.ones(3), np.eye(3))
    ekf.predict([0.3])
    x, P = ekf.x, ekf.P
    res = ekf.update(np.array([0.1, bad]))
    assert isinstance(res, UpdateResult)
    assert res.status == "rejected_nonfinite" and not res.accepted
    assert np.isnan(res.nis)
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)
    # and the filter goes on normally
    assert ekf.update(C @ x).status == "ok"


def test_gross_outlier_is_gated_and_accepted_without_gate():
    A, B, C, Q, R = linear_system()
    x0 = np.ones(3)
    kw = dict(x0=x0, P0=0.01 * np.eye(3))
    gated = linear_filter(A, B, C, Q, R, **kw)
    open_ = linear_filter(A, B, C, Q, R, gate=None, **kw)
    assert gated.gate == 0.9999
    assert gated.gate_threshold == pytest.approx(chi2.ppf(0.9999, 2))
    assert open_.gate is None and open_.gate_threshold == np.inf
    for f in (gated, open_):
        f.predict([0.0])
    x, P = gated.x, gated.P
    y = C @ x + np.array([100.0, -50.0])
    res = gated.update(y)
    assert res.status == "rejected_outlier" and res.nis > gated.gate_threshold
    assert np.array_equal(gated.x, x) and np.array_equal(gated.P, P)
    assert gated.consecutive_rejections == 1
    res = open_.update(y)
    assert res.status == "ok" and res.nis > gated.gate_threshold
    assert not np.allclose(open_.x, x)


def test_persistent_jump_is_accepted_after_max_rejections():
    """A real jump of the output is rejected max_rejections times, then taken with an
    inflated covariance; the estimate then follows the new level."""
    C = np.eye(2)
    ekf = ExtendedKalmanFilter(
        lambda x, u: (x.copy(), np.eye(2)), lambda x: (C @ x, C),
        np.zeros(2), 1e-4 * np.eye(2), 1e-8 * np.eye(2), 1e-4 * np.eye(2), max_rejections=4,
    )
    y = np.array([1.0, -1.0])
    statuses = []
    for _ in range(6):
        ekf.predict(None)
        statuses.append(ekf.update(y))
    assert [r.status for r in statuses[:4]] == ["rejected_outlier"] * 4
    assert statuses[4].status == "ok" and statuses[4].forced
    assert ekf.consecutive_rejections == 0
    assert statuses[5].status == "ok" and not statuses[5].forced
    np.testing.assert_allclose(ekf.x, y, atol=0.1)


def test_non_finite_prediction_raises_and_keeps_state():
    def transition(x, u):
        return (x + u, np.eye(2))

    ekf = ExtendedKalmanFilter(
        transition, lambda x: (x.copy(), np.eye(2)), np.ones(2), np.eye(2), np.eye(2),
        np.eye(2),
    )
    x, P = ekf.x, ekf.P
    with pytest.raises(FloatingPointError, match="not finite"):
        ekf.predict(np.inf)
    assert np.array_equal(ekf.x, x) and np.array_equal(ekf.P, P)


def test_ekf_bad_inputs_raise_clear_errors():
    A, B, C, Q, R = linear_system()
    x0, P0 = np.zeros(3), np.eye(3)
    with pytest.raises(ValueError, match=r"Q must have shape \(3, 3\)"):
        linear_filter(A, B, C, np.eye(2), R, x0, P0)
    with pytest.raises(ValueError, match=r"R must have shape \(2, 2\)"):
        linear_filter(A, B, C, Q, np.eye(3), x0, P0)
    with pytest.raises(ValueError, match=r"P0 must have shape \(3, 3\)"):
        linear_filter(A, B, C, Q, R, x0, np.eye(4))
    with pytest.raises(ValueError, match="x0 must have shape"):
        linear_filter(A, B, C, Q, R, np.zeros((3, 1)), P0)
    with pytest.raises(ValueError, match="x0 must be finite"):
        linear_filter(A, B, C, Q, R, np.array([0.0, np.nan, 0.0]), P0)
    with pytest.raises(ValueError, match="positive semi-definite"):
        linear_filter(A, B, C, np.diag([1.0, -1.0, 1.0]), R, x0, P0)
    with pytest.raises(ValueError, match="positive semi-definite"):
        linear_filter(A, B, C, Q, R, x0, -P0)
    with pytest.raises(ValueError, match="symmetric"):
        linear_filter(A, B, C, Q + np.triu(np.ones((3, 3)), 1), R, x0, P0)
    with pytest.raises(ValueError, match="positive definite"):
        linear_filter(A, B, C, Q, np.zeros((2, 2)), x0, P0)
    with pytest.raises(ValueError, match="finite"):
        linear_filter(A, B, C, Q, np.full((2, 2), np.nan), x0, P0)
    with pytest.raises(ValueError, match="gate"):
        linear_filter(A, B, C, Q, R, x0, P0, gate=1.5)
    with pytest.raises(TypeError, match="gate"):
        linear_filter(A, B, C, Q, R, x0, P0, gate="high")
    with pytest.raises(ValueError, match="max_rejections"):
        linear_filter(A, B, C, Q, R, x0, P0, max_rejections=-1)
    with pytest.raises(TypeError, match="callable"):
        ExtendedKalmanFilter(None, lambda x: (x, np.eye(3)), x0, P0, Q, R)
    with pytest.raises(TypeError, match="real numbers"):
        linear_filter(A, B, C, Q, R, ["a", "b", "c"], P0)
    ekf = linear_filter(A, B, C, Q, R, x0, P0)
    with pytest.raises(ValueError, match=r"y must have shape \(2,\)"):
        ekf.update(np.zeros(3))
    with pytest.raises(ValueError, match="x0 must have shape"):
        ekf.reset(np.zeros(4), P0)
    bad = ExtendedKalmanFilter(
        lambda x, u: (x[:2], np.eye(3)), lambda x: (C @ x, C), x0, P0, Q, R
    )
    with pytest.raises(ValueError, match="transition"):
        bad.predict(None)


# --------------------------------------------------------------------------------------
# augmented models
# --------------------------------------------------------------------------------------
def sample_points(plant):
    """(x, u) pairs: moving, slow (inside the friction's smooth switch), both signs."""
    if plant == "arm":
        return [
            (np.array([0.3, -0.5, 0.4, -0.7]), np.array([50.0, 10.0])),
            (np.array([-1.0, 1.2, 0.004, -0.003]), np.array([-20.0, 5.0])),
        ]
    if plant not in PAPER_PLANTS:
        pytest.skip(f"no sample points for the plant {plant!r} in this test")
    if plant == "crane":
        m = CraneModel()
        x1 = m.rest_state((0.14, -0.3))
        x1[3:] = [0.01, -0.02, 0.03]
        x2 = m.rest_state((0.12, -0.35))
        x2[3:] = [-0.004, 0.002, -0.0001]  # winch 2 at 0.08 rad/s
        return [(x1, m.static_input(x1)), (x2, m.static_input(x2) + 1e-3)]
    return [
        (np.array([0.1, 0.2, 0.7]), np.array([0.5, 0.3])),
        (np.array([-0.4, 1.0, -2.0]), np.array([-0.3, -1.5])),
        (np.array([0.0, 0.0, 0.3]), np.array([0.004, 0.02])),  # friction saturated
    ]


#: the paper's plants, with a disturbance scale each (plants that other test modules
#: register during collection are not this test's subject)
D_SCALE = {"arm": 1.0, "crane": 1e-4, "mobile_robot": 1e-3}


@pytest.mark.parametrize("disturbance_model", DISTURBANCE_MODELS)
@pytest.mark.parametrize("plant", sorted(D_SCALE))
def test_augmented_jacobians_match_finite_differences(plant, disturbance_model):
    dt = SAMPLE_TIME.get(plant, 0.01)
    settings = replace(default_settings(plant), disturbance_model=disturbance_model)
    model = make_augmented_model(plant, dt, settings=settings)
    rng = np.random.default_rng(0)
    d_scale = D_SCALE[plant]
    for x, u in sample_points(plant):
        z = np.concatenate([x, d_scale * rng.normal(size=model.nd)])
        check_augmented_jacobians(model, z, u)
        z_next, _ = model.transition(z, u)
        # Euler over n_sub substeps of the continuous model
        zz = z.copy()
        for _ in range(model.n_sub):
            zz = zz + dt / model.n_sub * model.rhs(zz, u)[0]
        np.testing.assert_allclose(z_next, zz, rtol=1e-12, atol=1e-15)


def test_augmented_models_are_built_from_the_controllers_params_and_friction():
    x = np.array([0.3, -0.5, 0.4, -0.7, 1.0, -0.5])
    u = np.array([50.0, 10.0])
    nominal = make_augmented_model("arm", 0.025)
    heavy = make_augmented_model("arm", 0.025, params=ArmParams(m2=7.0))
    frictionless = make_augmented_model("arm", 0.025, friction=None)
    zero = make_augmented_model("arm", 0.025, friction=LinearFrictionParams.zero(2))
    assert not np.allclose(nominal.rhs(x, u)[0], heavy.rhs(x, u)[0])
    assert not np.allclose(nominal.rhs(x, u)[0], frictionless.rhs(x, u)[0])
    np.testing.assert_array_equal(frictionless.rhs(x, u)[0], zero.rhs(x, u)[0])
    # the disturbance enters like the input
    z0 = x.copy()
    z0[4:] = 0.0
    np.testing.assert_allclose(
        nominal.rhs(x, u)[0][:4], nominal.rhs(z0, u + x[4:])[0][:4], rtol=1e-12
    )


def _friction_value(model, v):
    """Friction torque of ``model`` at ``v`` without the compiled kernels."""
    if model is None:
        return np.zeros(len(v))
    if isinstance(model, LinearFrictionParams):
        return (regressor(np.asarray(v, dtype=np.float64), model) * model.theta()).sum(-1)
    return takagi_sugeno_torque(model, v)


@pytest.mark.parametrize("friction", ["default", "none", "linear", "takagi_sugeno"])
def test_augmented_model_evaluates_the_friction_model_it_is_given(friction):
    """``friction=None`` is no friction model, ``DEFAULT`` the spec's controller friction,
    a model that model, evaluated by the kernel of its type: the augmented rhs equals the
    rigid-body model at ``u + d`` minus the friction computed here by hand."""
    spec = get_plant("arm")
    model = {
        "default": DEFAULT,
        "none": None,
        "linear": spec.plant_friction().scaled(1.7),
        "takagi_sugeno": random_takagi_sugeno(seed=5, n_joints=2, scale=3.0, odd=True),
    }[friction]
    aug = make_augmented_model("arm", 0.025, friction=model)
    expected_model = spec.controller_friction() if friction == "default" else model
    if friction == "default":
        assert aug.friction == spec.controller_friction()
    else:
        assert aug.friction is model
    assert aug.state_names == ("q1", "q2", "dq1", "dq2", "d_tau1", "d_tau2")
    for x, u in sample_points("arm"):
        d = np.array([1.5, -0.7])
        z = np.concatenate([x, d])
        h = _friction_value(expected_model, x[2:])
        if friction != "none":
            assert np.all(np.abs(h) > 1e-3)
        dz, _ = aug.rhs(z, u)
        np.testing.assert_allclose(dz[:4], ArmModel().f(x, u + d - h), rtol=1e-11, atol=1e-12)
        np.testing.assert_array_equal(dz[4:], 0.0)


def test_crane_augmented_model_takes_a_takagi_sugeno_winch_friction():
    ts = random_takagi_sugeno(seed=6, n_joints=2, scale=1e-3, odd=True)
    settings = default_settings("crane")
    assert settings.disturbance_model == "constant_plus_linear"
    aug = make_augmented_model("crane", 0.002, friction=ts, settings=settings)
    assert aug.state_names[6:] == ("d_u1", "d_u2", "dd_u1", "dd_u2")
    pr = CraneParams()
    for x, u in sample_points("crane"):
        d, rate = np.array([1e-4, -2e-4]), np.array([3e-4, 1e-4])
        omega = np.array([x[3] / pr.rho1, (x[4] + x[5]) / pr.rho2])
        dz, _ = aug.rhs(np.concatenate([x, d, rate]), u)
        expect = crane_f(x, u + d + takagi_sugeno_torque(ts, omega), pr.as_array())
        np.testing.assert_allclose(dz[:6], expect, rtol=1e-10, atol=1e-13)
        np.testing.assert_array_equal(dz[6:8], rate)


def test_initial_estimates_and_split():
    m = CraneModel()
    for load in [(0.12, -0.35), (0.17, -0.2), (0.105, -0.44), (0.185, -0.02)]:
        x = m.rest_state(load)
        y = m.output(x)
        z0 = initial_estimate("crane", y, disturbance_model="constant_plus_linear")
        assert z0.shape == (10,)
        np.testing.assert_allclose(z0[:6], x, atol=1e-10)
        assert crane_rest_split(x[0], x[1] + x[2]) == pytest.approx(x[1], abs=1e-10)
    guess = x + np.array([0, 0.01, 0, 0, 0.002, 0])
    z0 = initial_estimate("crane", y, disturbance_model="none", x_guess=guess)
    np.testing.assert_allclose(z0[[1, 4]], guess[[1, 4]])
    np.testing.assert_allclose(m.output(z0), y, atol=1e-15)
    z0 = initial_estimate("arm", [0.1, -0.2])
    np.testing.assert_array_equal(z0, [0.1, -0.2, 0, 0, 0, 0])
    z0 = initial_estimate("mobile_robot", [1.0, 2.0, 3.0], disturbance_model="none")
    np.testing.assert_array_equal(z0, [1.0, 2.0, 3.0])
    z = np.arange(7.0)
    x_hat, d_hat, r_hat = split_estimate("mobile_robot", z, "constant_plus_linear")
    np.testing.assert_array_equal(x_hat, [0, 1, 2])
    np.testing.assert_array_equal(d_hat, [3, 4])
    np.testing.assert_array_equal(r_hat, [5, 6])
    x_hat, d_hat, r_hat = split_estimate("arm", np.arange(4.0), "none")
    assert not d_hat.any() and not r_hat.any()
    with pytest.raises(ValueError, match="shape"):
        split_estimate("arm", np.arange(5.0), "constant")
    with pytest.raises(ValueError, match="rest geometry"):
        crane_rest_split(0.5, 1.0)
    with pytest.raises(ValueError, match="shape"):
        initial_estimate("crane", [0.1, 0.2])


def test_estimator_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown plant 'boat'"):
        make_estimator("boat", 0.02)
    with pytest.raises(ValueError, match="unknown plant"):
        default_settings("crane2")
    with pytest.raises(TypeError, match="plant must be a plant name or a PlantSpec"):
        make_estimator(3, 0.02)
    with pytest.raises(TypeError, match="TakagiSugenoFriction"):
        make_estimator("arm", 0.025, friction=False)  # no bools: None or DEFAULT
    with pytest.raises(ValueError, match="dt"):
        make_estimator("arm", -0.01)
    with pytest.raises(TypeError, match="ArmParams"):
        make_estimator("arm", 0.025, params=CraneParams())
    with pytest.raises(ValueError, match="2 joints"):
        make_estimator("arm", 0.025, friction=LinearFrictionParams.zero(3))
    crane = default_settings("crane")
    with pytest.raises(ValueError, match="q_state for plant 'arm' needs 4"):
        make_estimator("arm", 0.025, settings=crane)
    with pytest.raises(ValueError, match="disturbance_model"):
        replace(crane, disturbance_model="quadratic")
    with pytest.raises(ValueError, match=">= 0"):
        replace(crane, q_disturbance=(-1.0, 1.0))
    with pytest.raises(ValueError, match="r must be > 0"):
        replace(crane, r=(0.0, 1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="n_sub"):
        replace(crane, n_sub=0)
    with pytest.raises(ValueError, match="gate_probability"):
        replace(crane, gate_probability=1.0)
    with pytest.raises(ValueError, match="one entry per input"):
        replace(crane, p0_disturbance=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="finite"):
        replace(crane, q_state=(np.nan,) * 6)
    est = make_estimator("crane", 0.002)
    with pytest.raises(ValueError, match=r"u must have shape \(2,\)"):
        est.predict(np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        est.reset_from_measurement(np.zeros(3))


def test_settings_define_the_covariances():
    s = default_settings("mobile_robot")
    assert isinstance(s, EstimatorSettings) and s.disturbance_model == "constant_plus_linear"
    est = make_estimator("mobile_robot", 0.02, settings=s)
    q = np.r_[s.q_state, s.q_disturbance, s.q_disturbance_rate]
    np.testing.assert_allclose(est.Q, 0.02 * np.diag(q**2))
    np.testing.assert_allclose(est.R, np.diag(np.square(s.r)))
    np.testing.assert_allclose(est.R, np.diag([5e-3**2] * 3))
    np.testing.assert_allclose(
        est.P0, np.diag(np.r_[s.p0_state, s.p0_disturbance, s.p0_disturbance_rate] ** 2)
    )
    assert est.dim_x == 7 and est.dim_y == 3
    assert est.gate_threshold == pytest.approx(chi2.ppf(0.9999, 3))
    none = make_estimator("arm", 0.025, settings=replace(default_settings("arm"),
                                                           disturbance_model="none"))
    assert none.dim_x == 4 and not none.d_hat.any()
    np.testing.assert_allclose(default_settings("arm").r, [5e-4, 5e-4])
    np.testing.assert_allclose(default_settings("crane").r, [1e-4, 1e-4, 2e-3, 2e-3])


# --------------------------------------------------------------------------------------
# closed loop on the envs
# --------------------------------------------------------------------------------------
def run_with_estimator(plant, seed, env_kwargs=None, options=None, policy_kwargs=None,
                       settings=None, friction=DEFAULT, offset=None, steps=None):
    """Run the env under its baseline and the EKF; returns true states, estimates,
    true disturbances and the update statuses, one row per sample."""
    env = gym.make(ENV_IDS[plant], **(env_kwargs or {}))
    policy = POLICIES[plant].for_env(env, **(policy_kwargs or {}))
    base = env.unwrapped
    obs, info = env.reset(seed=seed, options=options)
    est = make_estimator(plant, base.dt, friction=friction, settings=settings)
    est.reset_from_measurement(obs[base.measurement_slice])
    if offset is not None:
        est.reset(est.x + offset, est.P0)
    xs, zs, ds, statuses = [info["state"]], [est.x], [np.zeros(2)], []
    start = True
    for _ in range(steps or env.spec.max_episode_steps):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        est.predict(info["input"])
        statuses.append(est.update(obs[base.measurement_slice]).status)
        xs.append(info["state"].copy())
        zs.append(est.x)
        ds.append(info["disturbance"].copy())
        assert not terminated, info["termination"]
        if truncated:
            break
    env.close()
    return np.array(xs), np.array(zs), np.array(ds), statuses, base.dt


def rms(a, axis=0):
    return np.sqrt(np.mean(np.square(a), axis=axis))


@pytest.mark.parametrize("seed", [0, 1])
def test_arm_estimator_converges_from_wrong_initial_estimate(seed):
    offset = np.array([0.02, -0.02, 0.5, -0.5, 0.0, 0.0])
    x, z, _, statuses, dt = run_with_estimator("arm", seed, offset=offset, steps=200)
    e = z[:, :4] - x
    after = int(1.0 / dt)
    assert np.all(np.abs(e[0, 2:]) > 0.4)
    # bounds 1.5x the largest seen over seeds 0-7: 0.0061-0.0135 rad/s, 3.2e-4-4.2e-4 rad
    # (below the encoders' noise std of 5e-4 rad)
    assert np.all(rms(e[after:, 2:]) < 0.02)
    assert np.all(rms(e[after:, :2]) < 6e-4)
    assert statuses.count("ok") == len(statuses)


@pytest.mark.parametrize("seed", [0, 1])
def test_crane_estimator_converges_from_wrong_initial_estimate(seed):
    """L2 and L3 are not measured separately; a 5 mm error in their split is found from
    the dynamics."""
    offset = np.zeros(10)
    offset[1:6] = [5e-3, -5e-3, 0.01, -0.01, 0.01]
    x, z, _, statuses, dt = run_with_estimator("crane", seed, offset=offset, steps=1000)
    e = z[:, :6] - x
    after = int(1.0 / dt)
    assert np.all(np.abs(e[0, 1:3]) > 4e-3)
    # bounds 1.5-1.7x the largest seen over seeds 0-7: 1.5e-5-9.0e-5 m (seeds 0, 1:
    # 1.5e-5-3.2e-5 m), 1.5e-4-5.1e-4 m/s
    assert np.all(rms(e[after:, :3]) < 1.5e-4)
    assert np.all(rms(e[after:, 3:]) < 8e-4)
    assert statuses.count("ok") == len(statuses)


@pytest.mark.parametrize("seed", [0, 1])
def test_robot_estimator_converges_from_wrong_initial_estimate(seed):
    offset = np.array([0.05, -0.05, 0.1, 0.0, 0.0, 0.0, 0.0])
    x, z, _, statuses, dt = run_with_estimator("mobile_robot", seed, offset=offset, steps=300)
    e = z[:, :3] - x
    after = int(1.0 / dt)
    assert np.all(np.abs(e[0]) > 0.04)
    assert np.all(rms(e[after:]) < 3e-3)  # 1.6x the largest seen, seeds 0-7: 1.0e-3-1.9e-3
    assert statuses.count("ok") == len(statuses)


#: (d0, relative tolerance of the mean estimate over the last third) per plant.
CONSTANT_DISTURBANCE = {
    "arm": ((4.0, -1.5), (0.05, 0.05)),
    "crane": ((8e-4, -1.2e-3), (0.10, 0.05)),
    "mobile_robot": ((0.04, -0.08), (0.05, 0.05)),
}
FRICTIONLESS_POLICY = {"arm": {"friction": None}, "crane": {"friction": None},
                       "mobile_robot": {}}


@pytest.mark.parametrize("plant", PAPER_PLANTS)
def test_constant_input_disturbance_is_estimated(plant):
    d0, tol = CONSTANT_DISTURBANCE[plant]
    options = {"disturbance": {"offset": d0, "slope": [0.0, 0.0]}}
    if plant == "crane":
        options["transfer_time"] = 1.0  # leave time at rest after the move
    x, z, d, statuses, dt = run_with_estimator(
        plant, 0, env_kwargs={"friction": False, "disturbance_scale": 0.05},
        options=options, policy_kwargs=FRICTIONLESS_POLICY[plant], friction=None,
    )
    nx = x.shape[1]
    n = z.shape[0]
    d_hat = z[2 * n // 3 :, nx : nx + 2]
    assert np.all(np.abs(d_hat.mean(0) - d0) < np.multiply(tol, np.abs(d0)))
    # the white part of the env's disturbance is small: d = d0 + 5 % of the default noise
    assert np.all(np.abs(d[1:].mean(0) - d0) < 0.01 * np.abs(d0))


def test_disturbance_states_remove_the_steady_model_error():
    """Ablation: without disturbance states the arm's estimate carries a steady error
    (velocity bias, biased innovations); with them it does not."""
    d0 = (4.0, -1.5)
    results = {}
    for model in ("none", "constant"):
        settings = replace(default_settings("arm"), disturbance_model=model)
        x, z, _, _, _ = run_with_estimator(
            "arm", 0, env_kwargs={"friction": False, "disturbance_scale": 0.0},
            options={"disturbance": {"offset": d0, "slope": [0.0, 0.0]}},
            policy_kwargs={"friction": None}, settings=settings, friction=None,
        )
        n = x.shape[0]
        results[model] = rms(z[n // 4 :, 2:4] - x[n // 4 :, 2:])
    assert np.all(results["constant"] < 0.5 * results["none"])


#: (d0, slope) of the ramp tests.
RAMPS = {"crane": ((5e-4, -1e-3), (6e-4, -6e-4)), "mobile_robot": ((0.03, -0.05), (0.02, -0.03))}


@pytest.mark.parametrize("plant", ["crane", "mobile_robot"])
def test_constant_plus_linear_model_tracks_a_ramp(plant):
    d0, slope = RAMPS[plant]
    errors = {}
    for model in ("constant_plus_linear", "constant"):
        settings = replace(default_settings(plant), disturbance_model=model)
        x, z, _, _, dt = run_with_estimator(
            plant, 0, env_kwargs={"friction": False, "disturbance_scale": 0.0},
            options={"disturbance": {"offset": d0, "slope": slope}},
            policy_kwargs=FRICTIONLESS_POLICY[plant], settings=settings, friction=None,
        )
        nx = x.shape[1]
        n = z.shape[0]
        t = np.arange(n) * dt
        d_true = np.asarray(d0) + np.outer(t, slope)
        k = n // 2
        errors[model] = np.abs((z[k:, nx : nx + 2] - d_true[k:]).mean(0))
        if model == "constant_plus_linear":
            rate = z[k:, nx + 2 : nx + 4].mean(0)
            np.testing.assert_allclose(rate, slope, rtol=0.1)  # seen: within 3 %
            # lag-free: mean error below 0.05 s worth of slope
            assert np.all(errors[model] < 0.05 * np.abs(slope))
    assert np.all(errors["constant_plus_linear"] < 0.2 * errors["constant"])

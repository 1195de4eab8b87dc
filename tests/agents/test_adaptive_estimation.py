"""The adaptive EKF: plant parameters estimated beside the disturbance, the
residual-based adaptation of R, projection onto bounds, and the NMPC that uses them.

Truths: finite differences of the discrete map (Jacobians), the plant models built with
the other parameter value (the parameter states), the noise the test itself draws
(adapted R), the plant's true parameters (convergence) and the same controller on the
nominal plant (the noise floor of the offset-free test)."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
import nmpc_gym.plants
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.augmented import make_augmented_model
from nmpc_gym.agents.ekf import ExtendedKalmanFilter
from nmpc_gym.agents.estimation import make_estimator
from nmpc_gym.agents.estimator_settings import (
    DISTURBANCE_MODELS,
    EstimatorSettings,
    adaptive_settings,
    default_settings,
)
from nmpc_gym.plants.arm.model import ArmModel, ArmParams
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from tests.helpers import check_augmented_jacobians

SAMPLE_TIME = {"arm": 0.025, "crane": 0.002}
POINTS = {
    "arm": [(np.array([0.3, -0.5, 0.4, -0.7]), np.array([50.0, 10.0])),
            (np.array([-1.0, 1.2, 0.004, -0.003]), np.array([-20.0, 5.0]))],
    "crane": [(np.array([0.42, 0.15, 0.3, 0.05, -0.04, 0.03]), np.array([0.03, 0.02])),
              (np.array([0.40, 0.16, 0.32, 1e-3, -2e-3, 1e-3]), np.array([0.028, 0.022]))],
}


def _theta_settings(plant, disturbance_model):
    return replace(adaptive_settings(plant), disturbance_model=disturbance_model)


# --------------------------------------------------------------------------- the model
@pytest.mark.parametrize("disturbance_model", DISTURBANCE_MODELS)
@pytest.mark.parametrize("plant", ["arm", "crane"])
def test_parameter_augmented_jacobians_match_finite_differences(plant, disturbance_model):
    settings = _theta_settings(plant, disturbance_model)
    model = make_augmented_model(plant, SAMPLE_TIME[plant], settings=settings)
    assert model.n_params == len(settings.estimated_params) >= 1
    assert model.state_names[-1].startswith("theta_")
    rng = np.random.default_rng(1)
    d_scale = {"arm": 1.0, "crane": 1e-4}[plant]
    for x, u in POINTS[plant]:
        theta = 1.3 * model.nominal_theta()  # away from the nominal value
        z = np.concatenate([x, d_scale * rng.normal(size=model.nd), theta])
        F = check_augmented_jacobians(model, z, u)
        # the parameter columns are not zero: the mass (and the friction) move the state
        for j in range(model.n_params):
            assert np.abs(F[: model.nx, model.nz - model.n_params + j]).max() > 1e-9


@pytest.mark.parametrize("plant", ["arm", "crane"])
def test_parameter_state_is_the_plant_parameter(plant):
    """The augmented model at theta = m' is the plant model built with m' (frictionless,
    so the package's independent model classes give the truth)."""
    name = {"arm": "m2", "crane": "m"}[plant]
    k = adaptive_settings(plant).estimated_params.index(name)
    base = _theta_settings(plant, "constant")
    settings = replace(base, n_sub=1, estimated_params=(name,),
                       q_params=(base.q_params[k],), p0_params=(base.p0_params[k],),
                       param_bounds=(base.param_bounds[k],))
    model = make_augmented_model(plant, SAMPLE_TIME[plant], friction=None, settings=settings)
    x, u = POINTS[plant][0]
    d = np.array([0.5, -0.2]) if plant == "arm" else np.array([1e-4, -2e-4])
    if plant == "arm":
        truth = ArmModel(ArmParams(m2=7.0)).f(x, u + d)
        theta = 7.0
    else:
        truth = CraneModel(CraneParams(m=0.17)).f(x, u + d)
        theta = 0.17
    dz, _ = model.rhs(np.concatenate([x, d, [theta]]), u)
    np.testing.assert_allclose(dz[: model.nx], truth, rtol=1e-12, atol=1e-14)
    nominal, _ = model.rhs(np.concatenate([x, d, model.nominal_theta()]), u)
    assert not np.allclose(nominal[: model.nx], truth)
    z0 = model.initial_state(np.asarray(model.measurement(
        np.concatenate([x, np.zeros(2), [theta]]))[0]), x_guess=x)
    np.testing.assert_array_equal(model.theta(z0), model.nominal_theta())


def test_friction_scale_state_is_the_scaled_friction_model():
    """theta = k for the friction scale is the model whose friction is ``scaled(k)``,
    built independently (no parameter states); the output does not depend on it."""
    from nmpc_gym.plants.spec import get_plant

    friction = get_plant("arm").controller_friction()
    base = replace(default_settings("arm"), n_sub=1)
    est = replace(base, estimated_params=("friction_scale",), q_params=(0.02,),
                  p0_params=(0.3,), param_bounds=((0.2, 5.0),))
    model = make_augmented_model("arm", 0.025, friction=friction, settings=est)
    truth = make_augmented_model("arm", 0.025, friction=friction.scaled(1.7), settings=base)
    for x, u in POINTS["arm"]:
        d = np.array([0.5, -0.2])
        dz, _ = model.rhs(np.concatenate([x, d, [1.7]]), u)
        dz_true, _ = truth.rhs(np.concatenate([x, d]), u)
        np.testing.assert_allclose(dz[:4], dz_true[:4], rtol=1e-12, atol=1e-12)
        nominal, _ = model.rhs(np.concatenate([x, d, [1.0]]), u)
        assert not np.allclose(nominal[:4], dz_true[:4])
        _, H = model.measurement(np.concatenate([x, d, [1.7]]))
        assert np.all(H[:, -1] == 0.0)
    with pytest.raises(ValueError, match="needs a friction model"):
        make_augmented_model("arm", 0.025, friction=None, settings=est)


def test_settings_check_the_parameter_fields():
    base = default_settings("crane")
    with pytest.raises(ValueError, match="one entry per estimated"):
        replace(base, estimated_params=("m",), q_params=(), p0_params=(0.05,),
                param_bounds=((0.03, 0.4),))
    with pytest.raises(ValueError, match="lo < hi"):
        replace(base, estimated_params=("m",), q_params=(1e-3,), p0_params=(0.05,),
                param_bounds=((0.4, 0.03),))
    with pytest.raises(TypeError, match="tuple of parameter names"):
        replace(base, estimated_params="m")
    with pytest.raises(ValueError, match="adaptive_noise"):
        replace(base, adaptive_noise=1.5)
    with pytest.raises(ValueError, match="noise_bounds"):
        replace(base, noise_bounds=(2.0, 10.0))
    bad_name = replace(base, estimated_params=("mass",), q_params=(1e-3,),
                       p0_params=(0.05,), param_bounds=((0.03, 0.4),))
    with pytest.raises(ValueError, match="distinct fields of CraneParams"):
        make_estimator("crane", 0.002, settings=bad_name)
    with pytest.raises(ValueError, match="outside its estimation bounds"):
        make_estimator("crane", 0.002, params=CraneParams(m=0.5),
                       settings=adaptive_settings("crane"))
    with pytest.raises(ValueError, match="initial_noise_scale must lie within"):
        replace(adaptive_settings("crane"), initial_noise_scale=20.0)
    with pytest.raises(ValueError, match="initial_noise_scale"):
        replace(base, initial_noise_scale=0.0)
    # the ablation switches
    assert adaptive_settings("crane", parameters=False).estimated_params == ()
    assert adaptive_settings("crane", noise=False).adaptive_noise is None
    assert adaptive_settings("crane", noise=False).initial_noise_scale == 1.0
    assert adaptive_settings("mobile_robot").estimated_params == ()
    assert isinstance(adaptive_settings("arm"), EstimatorSettings)


def test_estimate_is_projected_onto_the_parameter_bounds():
    est = make_estimator("crane", 0.002, settings=adaptive_settings("crane"))
    z = est.x
    z[-1] = 5.0
    est.reset(z, est.P0)
    assert est.theta_hat[0] == pytest.approx(0.4)
    lo, hi = est.bounds
    assert np.isinf(lo[:-1]).all() and lo[-1] == 0.03 and hi[-1] == 0.4


# --------------------------------------------------------------------------- adaptive R
def _random_walk_filter(r0, beta, gate, bounds=(0.5, 10.0)):
    """x_{k+1} = x_k + w (q = 1e-4), y = x + v: a filter whose R starts at r0^2."""
    return ExtendedKalmanFilter(
        lambda x, u: (x.copy(), np.eye(1)), lambda x: (x.copy(), np.eye(1)),
        np.zeros(1), np.eye(1), 1e-8 * np.eye(1), np.array([[r0 * r0]]), gate=gate,
        adaptive_noise=beta, noise_bounds=bounds,
    )


@pytest.mark.parametrize("gate", [None, 0.9999])
@pytest.mark.parametrize("factor", [1.0, 3.0, 5.0])
def test_adapted_noise_matches_the_drawn_noise(factor, gate):
    """R adapts to the noise actually drawn: 1x, 3x, 5x the nominal std, also through the
    gate (which at first rejects most of the larger noise as outliers)."""
    rng = np.random.default_rng(2)
    r0 = 0.01
    kf = _random_walk_filter(r0, beta=0.01, gate=gate)
    x = 0.0
    stds = []
    for k in range(3000):
        x += 1e-4 * rng.normal()
        kf.predict(None)
        kf.update(np.array([x + factor * r0 * rng.normal()]))
        if k >= 1000:
            stds.append(np.sqrt(kf.R[0, 0]))
    assert np.mean(stds) == pytest.approx(factor * r0, rel=0.15)


def test_fixed_noise_stays_fixed_and_adaptation_is_bounded():
    rng = np.random.default_rng(3)
    fixed = _random_walk_filter(0.01, beta=None, gate=None)
    bounded = _random_walk_filter(0.01, beta=0.05, gate=None, bounds=(0.5, 2.0))
    for _ in range(500):
        y = np.array([0.2 * rng.normal()])  # 20x the nominal std
        for kf in (fixed, bounded):
            kf.predict(None)
            kf.update(y)
    assert fixed.R[0, 0] == 1e-4
    assert np.sqrt(bounded.R[0, 0]) == pytest.approx(0.02)
    bounded.reset(np.zeros(1), np.eye(1))
    np.testing.assert_array_equal(bounded.R, bounded.R0)


def test_adaptive_noise_smooths_the_estimate_under_larger_noise():
    """With 3x the nominal noise the adapted filter's estimate error is that of the
    Kalman filter that knows the true noise (the optimum, within 3 %) and below the fixed
    filter's (which trusts the noisy measurement too much)."""
    rng = np.random.default_rng(4)
    r0 = 0.01
    fixed = _random_walk_filter(r0, beta=None, gate=None)
    oracle = _random_walk_filter(3 * r0, beta=None, gate=None)
    adapted = _random_walk_filter(r0, beta=0.01, gate=None)
    filters = (fixed, oracle, adapted)
    x = 0.0
    err = {id(kf): [] for kf in filters}
    for k in range(20000):
        x += 1e-4 * rng.normal()
        y = np.array([x + 3 * r0 * rng.normal()])
        for kf in filters:
            kf.predict(None)
            kf.update(y)
            if k >= 1000:
                err[id(kf)].append(kf.x[0] - x)
    rms = {k: np.sqrt(np.mean(np.square(v))) for k, v in err.items()}
    assert rms[id(adapted)] <= 1.03 * rms[id(oracle)]
    assert rms[id(adapted)] < 0.92 * rms[id(fixed)]


# --------------------------------------------------------------------------- closed loop
def _episode(env, policy, seed, allow_termination=False):
    obs, _ = env.reset(seed=seed)
    start = True
    errors, thetas = [], []
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(np.linalg.norm(info["tracking_error"]))
        est = policy.estimator(0)
        thetas.append(est.theta_hat.copy())
        if terminated or truncated:
            assert allow_termination or not terminated, info["termination"]
            return np.array(errors), np.array(thetas), info["termination"]


@pytest.mark.parametrize(("env_id", "params", "name", "true"), [
    ("nmpc_gym/Crane-v0", CraneParams(m=0.13), "m", 0.13),
    ("nmpc_gym/Arm-v0", ArmParams(m2=6.0), "m2", 6.0),
])
def test_parameter_estimate_converges_on_a_mismatch_episode(env_id, params, name, true):
    """A seeded mismatch episode (plant parameter 30 % / 20 % off, friction x1.5, the
    env's disturbance and noise on): after the move the estimate is within 10 % of the
    plant's true value, starting from the controller's nominal one."""
    spec = gym.spec(env_id)
    plant_friction = nmpc_gym.plants.get_plant(
        "crane" if "Crane" in env_id else "arm").plant_friction().scaled(1.5)
    env = gym.make(env_id, params=params, friction=plant_friction)
    policy = NMPCPolicy.for_env(env.unwrapped, estimator=adaptive_settings(
        env.unwrapped.plant_spec))
    _, thetas, _ = _episode(env, policy, seed=0)
    assert spec is not None
    nominal = getattr(env.unwrapped.plant_spec.params_cls(), name)
    assert abs(thetas[0, 0] - nominal) < 0.05 * abs(true - nominal)  # starts at nominal
    tail = thetas[-len(thetas) // 5:, 0]  # the last fifth: after the move
    assert np.all(np.abs(tail - true) <= 0.1 * true), (tail.min(), tail.max())


def test_offset_free_at_steady_state_under_constant_mismatch():
    """Load twice the nominal mass, no input disturbance: after the move the adaptive
    NMPC's error is at the noise floor (the same controller on the nominal plant, same
    noise draws), where the paper's NMPC + EKF keeps a clearly larger error or does not
    reach the end (a pushing rope)."""
    env_id = "nmpc_gym/Crane-v0"
    kw = dict(disturbance=False)
    settle = slice(-300, None)  # the last 0.6 s; the move ends at 2.1 s of 3 s

    def steady(params, estimator, allow_termination=False):
        env = gym.make(env_id, params=params, **kw)
        policy = NMPCPolicy.for_env(env.unwrapped, estimator=estimator)
        errors, _, end = _episode(env, policy, 5, allow_termination)
        if end is not None:
            return np.inf
        return float(np.sqrt(np.mean(errors[settle] ** 2)))

    floor = steady(CraneParams(), adaptive_settings("crane"))
    adaptive = steady(CraneParams(m=0.2), adaptive_settings("crane"))
    paper = steady(CraneParams(m=0.2), default_settings("crane"), allow_termination=True)
    assert adaptive <= 1.5 * floor, (adaptive, floor)
    assert paper > 3.0 * adaptive, (paper, adaptive)


def test_cautious_start_scales_the_initial_noise_and_keeps_the_bounds():
    """``initial_noise_scale`` k: R starts at (k r)^2; the adapted stds stay within
    noise_bounds times r (not times k r)."""
    settings = adaptive_settings("crane")
    k = settings.initial_noise_scale
    r = np.asarray(settings.r)
    est = make_estimator("crane", 0.002, settings=settings)
    np.testing.assert_allclose(np.sqrt(np.diag(est.R)), k * r)
    lo, hi = est.noise_bounds
    np.testing.assert_allclose(np.array([lo, hi]) * k, settings.noise_bounds)


@pytest.mark.parametrize("adaptive", [False, True])
@pytest.mark.parametrize("plant", ["arm", "crane", "mobile_robot"])
def test_fused_step_equals_predict_then_update(plant, adaptive):
    """``PlantEstimator.step`` (one compiled call) gives bit for bit the estimate,
    covariance, adapted R and status of ``predict`` then ``update``, through outliers
    (gated, then forced), a non-finite measurement and the parameter bounds."""
    env_id = {"arm": "nmpc_gym/Arm-v0", "crane": "nmpc_gym/Crane-v0",
              "mobile_robot": "nmpc_gym/MobileRobot-v0"}[plant]
    env = gym.make(env_id)
    spec = env.unwrapped.plant_spec
    settings = adaptive_settings(plant) if adaptive else default_settings(plant)
    fused = make_estimator(plant, env.unwrapped.dt, settings=settings)
    steps = make_estimator(plant, env.unwrapped.dt, settings=settings)
    obs, info = env.reset(seed=3)
    for est in (fused, steps):
        est.reset_from_measurement(np.asarray(obs[:spec.ny], dtype=np.float64),
                                   x_guess=info["state"])
    from nmpc_gym.agents.baselines import baseline_for

    driver = baseline_for(plant)[1](env)  # a realistic closed-loop trajectory
    statuses = set()
    start = True
    for k in range(150):
        a, _ = driver.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(a)
        u = np.ascontiguousarray(info["input"], dtype=np.float64)
        y = np.asarray(obs[:spec.ny], dtype=np.float64).copy()
        if 40 <= k < 52:  # a burst of outliers: gated, then one forced through
            y = y + 30.0 * np.asarray(settings.r)
        if k == 60:
            y[0] = np.nan
        try:
            r1 = fused.step(u, y)
        except FloatingPointError as exc:  # the same error from the two steps
            with pytest.raises(FloatingPointError, match=str(exc)[:20]):
                steps.predict(u)
                steps.update(y)
            np.testing.assert_array_equal(fused.x, steps.x)
            for est in (fused, steps):
                est.reset_from_measurement(y if np.all(np.isfinite(y)) else
                                           np.asarray(obs[:spec.ny], dtype=np.float64),
                                           x_guess=info["state"])
            statuses.add(("raised", False))
            continue
        steps.predict(u)
        r2 = steps.update(y)
        assert (r1.status, r1.forced) == (r2.status, r2.forced), k
        statuses.add((r1.status, r1.forced))
        np.testing.assert_array_equal(fused.x, steps.x)
        np.testing.assert_array_equal(fused.P, steps.P)
        np.testing.assert_array_equal(fused.R, steps.R)
        if terminated or truncated:
            break
    assert fused._fused_fn is not None  # the fused path ran
    assert {("ok", False), ("rejected_outlier", False),
            ("rejected_nonfinite", False)} <= statuses
    if plant == "arm" and not adaptive:  # the outlier burst forces one through
        assert ("ok", True) in statuses


def test_fused_step_takes_read_only_and_listed_arguments_the_checked_way():
    """Arguments the compiled step was not built for (read-only arrays, lists) go the
    two-step way, with the same result."""
    a = make_estimator("arm", 0.025)
    b = make_estimator("arm", 0.025)
    for est in (a, b):
        est.reset_from_measurement(np.array([0.3, -0.2]))
    u = np.array([20.0, 5.0])
    y = np.array([0.3005, -0.1995])
    a.step(u, y)  # compiles the fused step
    u_ro, y_ro = u.copy(), y.copy()
    u_ro.setflags(write=False)
    y_ro.setflags(write=False)
    r1 = a.step(u_ro, y_ro)
    b.step(u, y)
    r2 = b.step(list(u), list(y))
    assert r1.status == r2.status == "ok"
    # to rounding: the fused and the two-step kernels are different compiled functions,
    # which can round the same model apart by an ulp (README "Compilation")
    np.testing.assert_allclose(a.x, b.x, rtol=1e-13, atol=1e-13 * np.abs(b.x).max())
    np.testing.assert_allclose(a.P, b.P, rtol=1e-12, atol=1e-12 * np.abs(b.P).max())

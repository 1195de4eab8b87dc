import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import nmpc_gym
from nmpc_gym.plants.arm.model import ArmParams
from nmpc_gym.plants.crane.model import CraneParams
from nmpc_gym.scaling import action_to_input
from tests.helpers import numpy_rk4

ENV_IDS = nmpc_gym.ENV_IDS
SAMPLE_TIMES = {"nmpc_gym/Arm-v0": 0.025, "nmpc_gym/Crane-v0": 0.002,
                "nmpc_gym/MobileRobot-v0": 0.02}

# Observations are physical quantities (angles, positions, rope lengths, preview of an
# unbounded reference) without natural bounds, so the observation Box is unbounded on
# purpose; Gymnasium's checker warns about exactly that and nothing else is allowed.
ALLOWED_WARNINGS = (
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)


def _unexpected(record):
    return [str(w.message) for w in record
            if not any(a in str(w.message) for a in ALLOWED_WARNINGS)]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not _unexpected(record), _unexpected(record)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        sb3_check_env(env.unwrapped, warn=True)
    assert not _unexpected(record), _unexpected(record)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sample_time_and_spaces(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    assert base.dt == SAMPLE_TIMES[env_id]
    assert env.action_space.low.tolist() == [-1.0] * base.model.nu
    assert env.action_space.high.tolist() == [1.0] * base.model.nu
    assert env.observation_space.dtype == np.float32
    np.testing.assert_allclose(action_to_input(-np.ones(2), base.u_low, base.u_high), base.u_low)
    np.testing.assert_allclose(action_to_input(np.ones(2), base.u_low, base.u_high), base.u_high)
    assert env.spec.max_episode_steps == base.default_episode_steps


def _rollout(env_id, seed, n=60, **kwargs):
    env = gym.make(env_id, **kwargs)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [(obs, info)]
    for _ in range(n):
        a = rng.uniform(-0.2, 0.2, size=env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            break
    return out


def _assert_identical(a, b):
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_identical(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_identical(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    else:
        assert a == b or (a is None and b is None)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_actions_bit_identical(env_id):
    _assert_identical(_rollout(env_id, 7), _rollout(env_id, 7))
    other = _rollout(env_id, 8)
    assert other[0][0].tobytes() != _rollout(env_id, 7)[0][0].tobytes()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_info_keys_and_preview(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=3)
    base = env.unwrapped
    for key in ("state", "reference", "disturbance", "friction", "tracking_error", "termination"):
        assert key in info
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
    np.testing.assert_array_equal(info["state"], base.state)
    t = base.time + base.dt * np.arange(base.preview_steps)
    expected = base.reference.sample(t).astype(np.float32).ravel()
    np.testing.assert_array_equal(obs[base.preview_slice], expected)
    row = base.reference.sample(base.time)[0]
    np.testing.assert_allclose(info["reference"], row, rtol=1e-12)
    # the step may evaluate the tracked output by another (generated) expression of the
    # same map than _tracked (the crane's fused observe kernel): equal to round-off
    np.testing.assert_allclose(
        info["tracking_error"], base._tracked(base.state) - row[list(base.tracking_columns)],
        rtol=1e-12, atol=1e-12,
    )


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_switches_turn_effects_off(env_id):
    env = gym.make(env_id, friction=False, disturbance=False, measurement_noise=False)
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    for _ in range(20):
        obs, _, term, _, info = env.step(env.action_space.sample() * 0.1)
        assert not np.any(info["disturbance"])
        assert not np.any(info["friction"])
        np.testing.assert_array_equal(
            obs[base.measurement_slice], base.model.output(base.state).astype(np.float32)
        )
    on = gym.make(env_id)
    on.reset(seed=0)
    _, _, _, _, info = on.step(on.action_space.sample() * 0.1)
    assert np.any(info["disturbance"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_from_given_state(env_id):
    env = gym.make(env_id)
    _, info = env.reset(seed=0)
    x0 = info["state"] + 1e-3
    _, info = env.reset(seed=1, options={"state": x0})
    np.testing.assert_array_equal(info["state"], x0)
    np.testing.assert_array_equal(env.unwrapped.state, x0)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "bad, exc",
    [
        (lambda a: a * np.nan, ValueError),
        (lambda a: a * np.inf, ValueError),
        (lambda a: np.zeros(3, dtype=np.float32), ValueError),
        (lambda a: a[None, :], ValueError),
        (lambda a: np.array(["a", "b"]), TypeError),
        (lambda a: np.array([True, False]), TypeError),
        (lambda a: a.astype(complex), TypeError),
    ],
)
def test_bad_actions_raise_and_leave_env_usable(env_id, bad, exc):
    ref = gym.make(env_id)
    ref.reset(seed=5)
    expected = ref.step(np.full(2, 0.1, dtype=np.float32))
    env = gym.make(env_id)
    env.reset(seed=5)
    with pytest.raises(exc):
        env.step(bad(np.full(2, 0.1, dtype=np.float32)))
    _assert_identical(env.step(np.full(2, 0.1, dtype=np.float32)), expected)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_out_of_range_actions_are_clipped(env_id):
    a = gym.make(env_id, disturbance=False, measurement_noise=False)
    b = gym.make(env_id, disturbance=False, measurement_noise=False)
    a.reset(seed=0)
    b.reset(seed=0)
    ra = a.step(np.array([5.0, -7.0]))
    rb = b.step(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(ra[0], rb[0])
    base = a.unwrapped
    np.testing.assert_array_equal(ra[4]["input"], [base.u_high[0], base.u_low[1]])
    # the effort term is that of the clipped action |(1, -1)|^2 = 2 (the module's dense
    # reward written out), not of the requested one (|(5, -7)|^2 = 74)
    assert ra[1] == rb[1]
    s2 = float(np.sum((ra[4]["tracking_error"] / base.reward_scale) ** 2))
    nu = base.plant_spec.nu
    dense = 0.5 * max(0.0, 1.0 - np.sqrt(s2) / 20.0) + 0.5 * np.exp(-s2) - 0.01 * 2.0 / nu
    assert ra[1] == pytest.approx(dense, rel=1e-12, abs=1e-15)
    assert ra[4]["cost"] == pytest.approx(
        np.sum((ra[4]["tracking_error"] / base.error_scale) ** 2) + 0.01 * 2.0, rel=1e-12)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_unknown_make_keyword(env_id):
    with pytest.raises(TypeError, match="no_such_option"):
        gym.make(env_id, no_such_option=1)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "kwargs",
    [{"render_mode": "ascii"}, {"preview_steps": 0}, {"disturbance_scale": -1.0},
     {"friction": "yes"}, {"substeps": 0}, {"noise_scale": float("nan")}],
)
def test_bad_make_arguments(env_id, kwargs):
    with pytest.raises((ValueError, TypeError)):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "options",
    [
        {"no_such_option": 1},
        {"state": [0.0]},
        {"state": "abc"},
        {"disturbance": {"offset": [1.0]}},
        {"disturbance": {"gain": [1.0, 1.0]}},
        {"reference": "path"},
        "not a dict",
    ],
)
def test_invalid_reset_options(env_id, options):
    # (Gymnasium's PassiveEnvChecker cannot recover from a failing *first* reset, so the
    # wrapped env is reset once before; the bare env is also tested from scratch.)
    for env in (gym.make(env_id), gym.make(env_id).unwrapped):
        if not isinstance(env, gym.Wrapper):
            with pytest.raises((ValueError, TypeError)):
                env.reset(seed=0, options=options)
        env.reset(seed=0)
        with pytest.raises((ValueError, TypeError)):
            env.reset(seed=0, options=options)
        env.reset(seed=0)
        env.step(env.action_space.sample())


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_before_reset(env_id):
    env = gym.make(env_id).unwrapped
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ResetNeeded):
        gym.make(env_id).step(np.zeros(2, dtype=np.float32))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_random_rollouts_stay_finite(env_id):
    env = gym.make(env_id)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episodes = 0
    for _ in range(3000):
        a = rng.uniform(-1, 1, size=2).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        assert np.all(np.isfinite(info["state"]))
        if term:
            assert isinstance(info["termination"], str)
        if term or trunc:
            episodes += 1
            env.reset(seed=int(rng.integers(1 << 30)))
    assert episodes >= 1


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(env_id, mode):
    envs = gym.make_vec(env_id, num_envs=4, vectorization_mode=mode)
    try:
        obs, info = envs.reset(seed=0)
        assert obs.shape == (4,) + envs.single_observation_space.shape
        for _ in range(5):
            obs, r, term, trunc, info = envs.step(envs.action_space.sample())
        assert np.all(np.isfinite(obs))
        assert len({o.tobytes() for o in obs}) == 4
    finally:
        envs.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_render_modes(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.step(env.action_space.sample())
    assert np.any(env.render() != 255)
    env.close()
    human = gym.make(env_id, render_mode="human")
    human.reset(seed=0)
    assert human.render() is None
    human.close()
    human.close()


@pytest.mark.parametrize("reward", ["dense", "cost"])
def test_arm_speed_termination(reward):
    """The speed limit ends the episode; the legacy cost reward pays the termination
    penalty there, the dense reward has no cliff (its termination step is in range)."""
    env = gym.make("nmpc_gym/Arm-v0", disturbance=False, reward=reward)
    env.reset(seed=0, options={"state": [0.0, 0.0, 7.9, 0.0]})
    reasons = set()
    for _ in range(40):
        _, r, term, _, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
        if term:
            reasons.add(info["termination"])
            if reward == "cost":
                assert r < -env.unwrapped.termination_penalty + 1e-9
            else:
                assert -0.01 - 1e-12 <= r <= 1.0
            break
    assert reasons == {"joint_speed_limit"}


def test_robot_lost_termination():
    env = gym.make("nmpc_gym/MobileRobot-v0")
    env.reset(seed=0)
    for _ in range(1000):
        _, _, term, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
        if term:
            break
    assert info["termination"] == "reference_lost"
    assert np.hypot(*info["tracking_error"]) > env.unwrapped.max_position_error
    with pytest.raises(ResetNeeded):
        env.unwrapped.step(np.zeros(2))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_disturbance_option_needs_a_disturbed_env(env_id):
    env = gym.make(env_id, disturbance=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="disturbance=True"):
        env.reset(seed=0, options={"disturbance": {"offset": [0.1, 0.1]}})
    quiet = gym.make(env_id, disturbance_scale=0.0)
    _, info = quiet.reset(seed=0, options={"disturbance": {"offset": [1e-3, -1e-3]}})
    np.testing.assert_array_equal(info["disturbance"], [1e-3, -1e-3])
    _, _, _, _, info = quiet.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(info["disturbance"], [1e-3, -1e-3])


def test_failed_reset_leaves_no_episode_to_step():
    env = gym.make("nmpc_gym/Crane-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.reset(seed=1, options={"start": (0.5, 0.5), "goal": (0.15, -0.3)})
    with pytest.raises(ResetNeeded):
        env.step(np.zeros(2, dtype=np.float32))
    env.reset(seed=1)
    env.step(np.zeros(2, dtype=np.float32))


# ------------------------------------------------------------------ the plant description
PLANT_OF = {"nmpc_gym/Arm-v0": "arm", "nmpc_gym/Crane-v0": "crane",
            "nmpc_gym/MobileRobot-v0": "mobile_robot"}


@pytest.mark.parametrize(
    "env_id, light, heavy",
    [
        ("nmpc_gym/Crane-v0", CraneParams(m=0.10), CraneParams(m=0.16)),
        ("nmpc_gym/Arm-v0", ArmParams(), ArmParams(m2=1.35 * ArmParams().m2)),
    ],
)
def test_preview_does_not_leak_the_plants_mass(env_id, light, heavy):
    """The issue's test: two plants that differ only in a mass give identical reference
    previews over a seeded 200-step episode under the same fixed action sequence, while
    their states differ (the preview holds only what the planner knows without the
    plant's true params, e.g. no crane torques)."""
    actions = np.random.default_rng(42).uniform(-0.1, 0.1, size=(200, 2)).astype(np.float32)
    runs = []
    for params in (light, heavy):
        env = gym.make(env_id, params=params)
        base = env.unwrapped
        assert base.params == params
        obs, info = env.reset(seed=11)
        previews, states = [obs[base.preview_slice]], [info["state"]]
        for a in actions:
            obs, _, terminated, truncated, info = env.step(a)
            assert not (terminated or truncated), info["termination"]
            previews.append(obs[base.preview_slice])
            states.append(info["state"])
        runs.append((np.array(previews), np.array(states)))
        env.close()
    (pa, xa), (pb, xb) = runs
    assert pa.shape == (201, base.preview_shape[0] * base.preview_shape[1])
    assert np.ptp(pa, axis=0).max() > 0  # the reference moves during the episode
    np.testing.assert_array_equal(pa, pb)
    assert np.abs(xa - xb).max() > 1e-3


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_env_exposes_its_plant_description(env_id):
    from nmpc_gym.agents.layout import EnvLayout
    from nmpc_gym.plants.spec import get_plant

    env = gym.make(env_id)
    base = env.unwrapped
    spec = base.plant_spec
    assert base.plant == PLANT_OF[env_id] and spec is get_plant(base.plant)
    assert env.spec.id == env_id  # Gymnasium's EnvSpec is a different thing
    assert isinstance(base.params, spec.params_cls) and base.params == spec.params_cls()
    np.testing.assert_array_equal(base.u_low, spec.u_low)
    np.testing.assert_array_equal(base.u_high, spec.u_high)
    assert base.reference_columns[: spec.n_tracked] == spec.tracked_names
    assert base.termination_reasons[: len(spec.safety.termination_reasons)] == \
        spec.safety.termination_reasons
    assert base.termination_reasons[-1] == "numerical_divergence"
    assert base.friction_params == spec.plant_friction()
    assert gym.make(env_id, friction=False).unwrapped.friction_params is None
    raw = spec.ny + base.preview_steps * len(base.reference_columns)
    assert env.observation_space.shape == (raw + len(base.feature_names),)
    assert base.feature_slice == slice(raw, raw + len(base.feature_names))
    assert gym.make(env_id, observation="raw").observation_space.shape == (raw,)
    layout = EnvLayout.from_env(env)
    assert layout.plant == base.plant and layout.dt == base.dt
    assert layout.preview_slice == base.preview_slice and not hasattr(layout, "env_name")
    with pytest.raises(TypeError, match="env instance"):
        EnvLayout.from_env(env_id)


def _rk4(spec, x, u, p, fk, fp, dt, n):
    """RK4 over ``dt`` with ``n`` substeps on the spec's ``rhs`` (numpy, written out)."""
    w = np.zeros(max(spec.work_size, 1))

    def f(z):
        out = np.empty(spec.nx)
        spec.kernels.rhs(z, u, p, fk, fp, w, out)
        return out

    return numpy_rk4(f, x, dt, n)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_integrates_the_plant_with_friction_and_disturbance(env_id):
    """Noise off: a step is RK4 over ``dt`` on the plant's dynamics at ``u + d`` with the
    plant's friction, the observation the measured output and the preview, the reward the
    documented one."""
    from nmpc_gym.models.friction import friction_arrays

    d0 = {"nmpc_gym/Arm-v0": [2.0, -1.0], "nmpc_gym/Crane-v0": [5e-4, -5e-4],
          "nmpc_gym/MobileRobot-v0": [0.02, -0.05]}[env_id]
    env = gym.make(env_id, measurement_noise=False, disturbance_scale=0.0)
    base = env.unwrapped
    spec = base.plant_spec
    _, info = env.reset(seed=4, options={"disturbance": {"offset": d0, "slope": [0.0, 0.0]}})
    fk, fp = friction_arrays(base.friction_params)
    p = base.params.as_array()
    x = info["state"]
    for a in np.random.default_rng(1).uniform(-0.1, 0.1, size=(5, 2)):
        obs, reward, terminated, _, info = env.step(a.astype(np.float32))
        assert not terminated
        u = action_to_input(a.astype(np.float32).astype(np.float64), base.u_low, base.u_high)
        np.testing.assert_allclose(info["input"], u, rtol=1e-15)
        np.testing.assert_allclose(info["disturbance"], d0, rtol=1e-15)
        expect = _rk4(spec, x, u + np.asarray(d0), p, fk, fp, base.dt, base.substeps)
        np.testing.assert_allclose(info["state"], expect, rtol=1e-12, atol=1e-14)
        x = info["state"]
        y = np.empty(spec.ny)
        spec.kernels.measure(x, p, y, np.empty((spec.ny, spec.nx)))
        np.testing.assert_array_equal(obs[base.measurement_slice], y.astype(np.float32))
        e = info["tracking_error"]
        a2 = np.sum(a.astype(np.float32).astype(np.float64) ** 2)
        s2 = np.sum((e / base.error_scale) ** 2)
        assert info["cost"] == pytest.approx(s2 + 0.01 * a2, rel=1e-12)
        dense = (0.5 * max(0.0, 1.0 - np.sqrt(s2) / 20.0) + 0.5 * np.exp(-s2)
                 - 0.01 * a2 / spec.nu)
        assert reward == pytest.approx(dense, rel=1e-12, abs=1e-15)


def test_env_takes_a_takagi_sugeno_friction_model():
    """The simulator picks the friction kernel by the model's type: with a Takagi-Sugeno
    model the friction acting is the model's (numpy formula) at the joint speeds."""
    from tests.helpers import random_takagi_sugeno, takagi_sugeno_torque

    ts = random_takagi_sugeno(seed=3, n_joints=2, scale=0.5, odd=True)
    env = gym.make("nmpc_gym/Arm-v0", friction=ts, disturbance=False)
    assert env.unwrapped.friction_params is ts
    env.reset(seed=0, options={"state": [0.2, -0.3, 0.8, -0.6]})
    for _ in range(4):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        np.testing.assert_allclose(info["friction"], takagi_sugeno_torque(ts, info["state"][2:]),
                                   rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="2 joints"):
        gym.make("nmpc_gym/Arm-v0", friction=random_takagi_sugeno(n_joints=3))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_info_and_observation_are_the_plants_at_the_initial_state(env_id):
    """The compiled reset against the plant's own kernels called one by one: the
    tracking error, the friction at a zero input, the measurement (noise off), the
    preview rows of the reference and the disturbance's given offset."""
    env = gym.make(env_id, measurement_noise=False).unwrapped
    _, info = env.reset(seed=3)
    x0 = info["state"] + 1e-3
    nu = env.plant_spec.nu
    d0, d1 = np.linspace(-0.1, 0.1, nu), np.full(nu, 0.01)
    obs, info = env.reset(seed=4, options={"state": x0,
                                           "disturbance": {"offset": d0, "slope": d1}})
    row0 = env.reference.sample(0.0)[0]
    np.testing.assert_array_equal(info["state"], x0)
    np.testing.assert_array_equal(info["reference"], row0)
    np.testing.assert_array_equal(info["disturbance"], d0)
    np.testing.assert_array_equal(info["input"], np.zeros(nu))
    np.testing.assert_array_equal(info["friction"], env._friction_acting(x0, np.zeros(nu)))
    nt = env.plant_spec.n_tracked
    np.testing.assert_allclose(info["tracking_error"], env._tracked(x0) - row0[:nt],
                               rtol=0, atol=1e-15)
    if env_id != "nmpc_gym/Crane-v0":  # arm: the joint angles, robot: the pose's x, y
        np.testing.assert_allclose(info["tracking_error"], x0[:nt] - row0[:nt], atol=1e-15)
    assert info["time"] == 0.0 and info["cost"] == 0.0 and info["termination"] is None
    ny = env.plant_spec.ny
    np.testing.assert_array_equal(obs[:ny], env._measure(x0).astype(np.float32))
    preview = env.reference.sample(np.arange(env.preview_steps) * env.dt)
    np.testing.assert_array_equal(obs[env.preview_slice], preview.ravel().astype(np.float32))


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("control_steps", [1, 20])
def test_reset_observation_reads_only_sampled_rows(env_id, control_steps):
    """The compiled reset's first observation against the Python path's (which samples
    the reference rows it reads): with control_steps=20 the features' preview reaches
    far beyond the rows a reset samples first."""
    env = gym.make(env_id, measurement_noise=False, control_steps=control_steps).unwrapped
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert env._ref_table.shape[0] >= env._lookahead
        env._mem[:] = 0.0
        np.testing.assert_array_equal(obs, env._observation(env._y))

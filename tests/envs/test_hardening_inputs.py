"""Bad ``gym.make`` options, reset seeds and options, and ``predict`` episode starts are
refused with a message that says what is allowed; the largest allowed options keep every
observation a finite float32."""

import math
import re
import time

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.agents.layout import parse_batch
from nmpc_gym.plants.mobile_robot.baseline import ReferenceFeedforward

ENV_IDS = nmpc_gym.ENV_IDS
#: The documented ranges: disturbance_scale and noise_scale in [0, 1e6], reward_scale within
#: a factor 1e6 of the error scale, substeps in [1, 1000].
MAX_SCALE = 1e6
MAX_REWARD_SCALE_RATIO = 1e6
MAX_SUBSTEPS = 1000
EPISODE = {"nmpc_gym/Arm-v0": 400, "nmpc_gym/Crane-v0": 1500, "nmpc_gym/MobileRobot-v0": 1000}


def _steps(env, n, seed=0):
    """Reset with ``seed`` and take ``n`` random actions (fewer where the episode ends);
    every observation is returned."""
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs, reward, terminated, truncated, _ = env.step(
            rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out.append(obs)
        assert math.isfinite(reward)
        if terminated or truncated:
            break
    return out


# ------------------------------------------------------------------ numeric gym.make options
@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("name", ["disturbance_scale", "noise_scale"])
def test_scales_beyond_the_allowed_range_are_refused(env_id, name):
    for bad in (1e300, MAX_SCALE * 1.001, 10**400):
        with pytest.raises(ValueError, match=rf"{name} must be <= {re.escape('1e+06')}"):
            gym.make(env_id, **{name: bad})
    with pytest.raises(ValueError, match=name):
        gym.make(env_id, **{name: -1.0})
    with pytest.raises(ValueError, match=name):
        gym.make(env_id, **{name: math.nan})


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_largest_scales_keep_observations_finite_float32(env_id):
    env = gym.make(env_id, disturbance_scale=MAX_SCALE, noise_scale=MAX_SCALE)
    for obs in _steps(env, 20):
        assert obs.dtype == np.float32
        assert np.all(np.isfinite(obs)), obs
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_scale_is_bounded_relative_to_the_error_scale(env_id):
    error_scale = gym.make(env_id).unwrapped.error_scale
    lo, hi = error_scale / MAX_REWARD_SCALE_RATIO, error_scale * MAX_REWARD_SCALE_RATIO
    for bad in (1e-300, 1e300, lo[0] * 0.99, hi[0] * 1.01):
        with pytest.raises(ValueError, match=r"reward_scale .*within a factor"):
            gym.make(env_id, reward_scale=bad)
    with pytest.raises(ValueError, match=r"reward_scale"):
        gym.make(env_id, reward_scale=[hi[0], hi[1] * 1.01])
    for ok in (lo, hi):
        env = gym.make(env_id, reward_scale=ok)
        np.testing.assert_array_equal(env.unwrapped.reward_scale, ok)
        _steps(env, 5)  # every reward finite
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_preview_and_control_steps_are_bounded_by_the_episode(env_id):
    n = EPISODE[env_id]
    for name in ("preview_steps", "control_steps"):
        with pytest.raises(ValueError, match=rf"{name} must be <= {n} \(the episode's {n} "
                                             "samples"):
            gym.make(env_id, **{name: n + 1})
        with pytest.raises(ValueError, match=rf"{name} must be <= {n}"):
            gym.make(env_id, **{name: 10**6})
        with pytest.raises(ValueError, match=name):
            gym.make(env_id, **{name: 0})
        with pytest.raises(TypeError, match=name):
            gym.make(env_id, **{name: 2.0})


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_one_held_action_of_the_whole_episode_ends_it(env_id):
    n = EPISODE[env_id]
    env = gym.make(env_id, control_steps=n, disturbance=False, measurement_noise=False)
    env.reset(seed=1)
    _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    samples = len(info["samples"]["time"])
    if not terminated:  # the one step simulated the whole episode, and no more
        assert truncated and samples == n
        np.testing.assert_allclose(info["samples"]["time"][-1], n * env.unwrapped.dt)
    assert samples <= n and math.isfinite(reward)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_substeps_are_bounded(env_id):
    with pytest.raises(ValueError, match=rf"substeps must be <= {MAX_SUBSTEPS}"):
        gym.make(env_id, substeps=MAX_SUBSTEPS + 1)
    env = gym.make(env_id, substeps=MAX_SUBSTEPS)
    _steps(env, 1)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_features_preview_reaches_at_most_100_episodes_ahead(env_id):
    # the features' preview points are control_steps samples apart: a reset samples the
    # reference that far ahead
    n = EPISODE[env_id]
    with pytest.raises(ValueError, match=rf"preview_steps={n} with control_steps={n}: .* "
                                         rf"more than 100 episodes \({100 * n} samples\)"):
        gym.make(env_id, preview_steps=n, control_steps=n)
    with pytest.raises(ValueError, match=r"more than 100 episodes"):
        gym.make(env_id, preview_steps=102, control_steps=n)
    env = gym.make(env_id, preview_steps=101, control_steps=n)  # 100 episodes ahead
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=0)
    obs2, *_ = env.step(np.zeros(2, dtype=np.float32))
    assert time.perf_counter() - t0 < 20.0
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(obs2))
    env.close()


# ------------------------------------------------------------------ reset(seed, options)
def _envs(env_id):
    """A single env and the native vector env of ``env_id`` (2 sub-envs)."""
    return [gym.make(env_id),
            gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_non_integer_seed_is_a_type_error(env_id):
    for env in _envs(env_id):
        for bad in (1.5, "3", np.float64(2.0), True, [0.5, 1.0], (1, 2.5), {1, 2}):
            with pytest.raises(TypeError, match=r"seed .*int"):
                env.reset(seed=bad)
        with pytest.raises(ValueError, match=r"seed .*>= 0"):
            env.reset(seed=-1)
        env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_numpy_integer_seed_is_the_same_seed(env_id):
    env = gym.make(env_id)
    a, _ = env.reset(seed=np.int64(7))
    b, _ = env.reset(seed=7)
    np.testing.assert_array_equal(a, b)
    vec = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
    c, _ = vec.reset(seed=[np.int32(7), None])
    np.testing.assert_array_equal(c[0], b)
    env.close()
    vec.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_options_of_the_wrong_type_or_with_unknown_keys(env_id):
    for env in _envs(env_id):
        for bad in ([("state", 1)], "state", 3):
            with pytest.raises(TypeError, match=r"options must be a dict or None"):
                env.reset(seed=0, options=bad)
        with pytest.raises(ValueError, match=r"unknown reset options \['foo'\]; allowed"):
            env.reset(seed=0, options={"foo": 1})
        env.close()


# ------------------------------------------------------------------ predict(episode_start)
def test_parse_batch_accepts_booleans_and_0_1_integers_only():
    obs = np.zeros((2, 3))
    for ok, want in ((None, [False, False]), ([True, False], [True, False]),
                     (np.array([1, 0]), [True, False]), (np.array([False, True]), [False, True]),
                     ([0, 1], [False, True]), ((np.True_, np.False_), [True, False])):
        _, _, starts = parse_batch(obs, ok, 3)
        assert starts.dtype == np.bool_ and starts.tolist() == want, ok
    for ok, want in ((True, True), (0, False), (np.int64(1), True), (np.False_, False),
                     (np.array(True), True), (np.array([1]), True)):
        _, single, starts = parse_batch(np.zeros(3), ok, 3)
        assert single and starts.tolist() == [want], ok
    for bad in ("no", b"x", math.nan, 0.0, 1.0, np.array([0.5]), [None], np.array(["yes"]),
                [True, "no"], object()):
        with pytest.raises(TypeError, match=r"episode_start must be True/False or 0/1"):
            parse_batch(np.zeros(3), bad, 3)
    for bad in (2, -1, np.array([0, 2])):
        with pytest.raises(ValueError, match=r"episode_start must be True/False or 0/1"):
            parse_batch(obs if np.ndim(bad) else np.zeros(3), bad, 3)
    with pytest.raises(ValueError, match=r"episode_start has 3 entries for 2 envs"):
        parse_batch(obs, [True, False, True], 3)


def test_predict_refuses_a_string_or_nan_episode_start():
    env = gym.make("nmpc_gym/MobileRobot-v0")
    obs, _ = env.reset(seed=0)
    policy = ReferenceFeedforward.for_env(env)
    for bad in ("no", math.nan, np.array([math.nan])):
        with pytest.raises(TypeError, match="episode_start"):
            policy.predict(obs, episode_start=bad)
    # 0/1 integers mean False/True: the same actions as the booleans
    a1, _ = policy.predict(obs, episode_start=1)
    a2, _ = policy.predict(obs, episode_start=True)
    np.testing.assert_array_equal(a1, a2)
    env.close()

"""The interface for learning agents: the relative observation's features, the dense
reward, residual actions and held actions (control_steps), each checked against an
independent computation from the documented formulas."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
import nmpc_gym.plants
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.baselines import baseline_for
from nmpc_gym.models.friction import friction_arrays, no_friction

ENV_IDS = nmpc_gym.ENV_IDS


def _bound(v):
    return 10.0 * np.tanh(np.asarray(v, dtype=np.float64) / 10.0)


def _expected_features(plant, y, rows, a_prev, rates):
    """The documented features (nmpc_gym.envs.features) written out in numpy; ``rows``
    the P preview points, ``rates`` the filtered velocity estimate (arm, robot)."""
    a_prev = np.clip(a_prev, -1.0, 1.0)
    r0 = rows[0]
    if plant == "arm":
        e = _bound((rows[:, :2] - y[:2]) / 0.05).ravel()
        rest = np.concatenate([_bound(r0[2:4]), _bound(r0[4:6] / 10.0), _bound(rates),
                               _bound(r0[2:4] - rates), np.sin(y), np.cos(y)])
        return np.concatenate([e, rest, a_prev])
    if plant == "mobile_robot":
        th = y[2]
        rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        body = _bound((rows[:, :2] - y[:2]) @ rot.T / 0.05)
        dth = rows[:, 2] - th
        per = np.column_stack([body, np.sin(dth), np.cos(dth)]).ravel()
        vb = rot @ rates[:2]
        rest = np.concatenate([_bound([r0[3], r0[4] / 2.0]), _bound(vb), _bound([rates[2] / 2.0])])
        return np.concatenate([per, rest, a_prev])
    if plant == "crane":
        e = np.column_stack([rows[:, 2] - y[0], rows[:, 3] + rows[:, 4] - y[1]])
        rest = [(r0[5] - y[2]) / 0.02, (r0[6] + r0[7] - y[3]) / 0.02, r0[8] / 0.5,
                (r0[9] + r0[10]) / 0.5, r0[11] / 0.5, r0[12] / 0.5, (r0[0] - 0.15) / 0.1,
                (r0[1] + 0.3) / 0.1, (y[0] - 0.45) / 0.1, (y[1] - 0.9) / 0.1]
        return np.concatenate([_bound(e / 0.005).ravel(), _bound(rest), a_prev])
    raise AssertionError(plant)


@pytest.mark.parametrize("control_steps", [1, 4])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_features_are_the_documented_functions_of_measurement_preview_and_action(
        env_id, control_steps):
    """Every feature but the velocity estimate (checked by the next test) equals the
    documented formula evaluated on the observation's measurement, the reference at the
    P preview points ``control_steps`` samples apart, and the previous action."""
    env = gym.make(env_id, control_steps=control_steps, action="residual")
    base = env.unwrapped
    names = base.feature_names
    assert len(names) == base.feature_slice.stop - base.feature_slice.start
    estimated = [i for i, n in enumerate(names) if "est" in n or n.startswith("e_dq")]
    keep = np.setdiff1d(np.arange(len(names)), estimated)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    a_prev = np.zeros(2)
    for step in range(25):
        if step:
            a = rng.uniform(-0.05, 0.05, size=2).astype(np.float32)
            obs, _, terminated, truncated, info = env.step(a)
            # the previous input, normalised (in residual mode: feedforward + residual)
            a_prev = 2.0 * (info["input"] - base.u_low) / (base.u_high - base.u_low) - 1.0
            assert not (terminated or truncated)
        y = np.asarray(obs[base.measurement_slice], dtype=np.float64)
        t = (base._k + control_steps * np.arange(base.preview_steps)) * base.dt
        rows = base.reference.sample(t)
        expect = _expected_features(base.plant, y, rows, a_prev, np.zeros(3)[: {
            "arm": 2, "mobile_robot": 3, "crane": 0}[base.plant]])
        np.testing.assert_allclose(obs[base.feature_slice][keep], expect[keep], rtol=2e-5,
                                   atol=2e-5)


@pytest.mark.parametrize("env_id", ["nmpc_gym/Arm-v0", "nmpc_gym/MobileRobot-v0"])
def test_velocity_estimate_is_the_documented_filter_of_the_measurements(env_id):
    base = gym.make(env_id).unwrapped
    _check_velocity_filter(env_id, 1, base.dt / (base.velocity_filter_tau + base.dt))


def _check_velocity_filter(env_id, control_steps, beta):
    """Run the documented filter ``v += beta ((y - y_prev) / dt - v)`` on the noisy
    measurements of every sample (recorded with control_steps=1 and the same actions,
    which are the same samples) and compare with the env's estimate."""
    env = gym.make(env_id, control_steps=1)
    base = env.unwrapped
    obs, _ = env.reset(seed=5)
    n = {"arm": 2, "mobile_robot": 3}.get(base.plant)
    if n is None:
        return
    y_prev = np.array(base._y[:n])
    v = np.zeros(n)
    rng = np.random.default_rng(2)
    for _ in range(40):
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, size=2).astype(np.float32))
        y = np.array(base._y[:n])
        v = v + beta * ((y - y_prev) / base.dt - v)
        y_prev = y
    names = base.feature_names
    feats = obs[base.feature_slice]
    if base.plant == "arm":
        i = names.index("dq_est1")
        np.testing.assert_allclose(feats[i:i + 2], _bound(v), rtol=1e-5, atol=1e-5)
    else:
        th = base._y[2]
        rot = np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])
        vb = rot @ v[:2]
        got = [feats[names.index(k)] for k in ("v_fwd_est", "v_lat_est", "omega_est")]
        np.testing.assert_allclose(got, _bound([vb[0], vb[1], v[2] / 2.0]), rtol=1e-5,
                                   atol=1e-5)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_features_are_bounded_and_the_dense_reward_in_range_under_saturated_actions(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    rng = np.random.default_rng(1)
    for ep in range(3):
        obs, _ = env.reset(seed=ep)
        while True:
            a = rng.choice([-1.0, 1.0], size=2).astype(np.float32)
            obs, r, terminated, truncated, info = env.step(a)
            assert np.all(np.abs(obs[base.feature_slice]) <= 10.0)
            assert -0.01 - 1e-12 <= r <= 1.0
            assert info["cost"] >= 0.0
            if terminated or truncated:
                break


def test_dense_reward_keeps_a_slope_where_the_old_cost_was_flat():
    """The old capped cost is flat beyond ~3 error scales; the dense reward still falls
    there (until 20 error scales), so a policy far from the reference gets a gradient."""
    env = gym.make("nmpc_gym/Arm-v0", measurement_noise=False, disturbance=False)
    env.reset(seed=0)
    s_r = []
    for _ in range(60):  # zero torque: the arm falls away from the path
        _, r, term, _, info = env.step(np.zeros(2, dtype=np.float32))
        s = np.linalg.norm(info["tracking_error"] / env.unwrapped.error_scale)
        s_r.append((s, r))
        if term:
            break
    far = [(s, r) for s, r in s_r if 4.0 < s < 19.0]
    assert len(far) >= 3
    ss, rr = np.array(far).T
    order = np.argsort(ss)
    assert np.all(np.diff(rr[order]) < 0)  # strictly falling with the error


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_residual_action_zero_applies_the_nominal_feedforward_not_the_true_plants(env_id):
    """With a plant whose params differ from the nominal ones, action 0 of a residual env
    applies the spec's initial_input of the *nominal* params (at the state estimated from
    the measurement), with the controller's friction model, clipped to the limits."""
    from nmpc_gym.evaluation.scenarios import mismatch_params

    spec = nmpc_gym.plants.get_plant(gym.make(env_id).unwrapped.plant)
    true = mismatch_params(spec)
    env = gym.make(env_id, action="residual", params=true)
    base = env.unwrapped
    assert base.action_mode == "residual" and base.feedforward_params == spec.params_cls()
    obs, _ = env.reset(seed=2)
    ff = spec.controller_friction()
    fk, fp = no_friction(spec.nu) if ff is None else friction_arrays(ff)
    cols = base.reference_columns
    guess_idx = [cols.index(c) for c in spec.estimation.guess_columns]
    for _ in range(5):
        y = np.array(base._y)
        row = base.reference.sample(base.time)[0]
        x0 = spec.estimation.estimate_state(spec.params_cls(), y,
                                            row[guess_idx] if guess_idx else None)
        u = spec.feedforward.initial_input(spec.params_cls(), fk, fp, x0, row[None, :], cols)[0]
        obs, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        np.testing.assert_allclose(info["input"], np.clip(u, base.u_low, base.u_high),
                                   rtol=1e-12, atol=1e-15)
    # and a residual moves the input by half the range per unit
    y = np.array(base._y)
    row = base.reference.sample(base.time)[0]
    x0 = spec.estimation.estimate_state(spec.params_cls(), y,
                                        row[guess_idx] if guess_idx else None)
    u = spec.feedforward.initial_input(spec.params_cls(), fk, fp, x0, row[None, :], cols)[0]
    a = np.array([0.1, -0.05], dtype=np.float32)
    _, _, _, _, info = env.step(a)
    expect = np.clip(u + a.astype(np.float64) * (base.u_high - base.u_low) / 2,
                     base.u_low, base.u_high)
    np.testing.assert_allclose(info["input"], expect, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_control_steps_hold_the_action_over_the_same_samples(env_id):
    """control_steps=5 with an action equals five steps of control_steps=1 with the same
    action and seed, sample for sample; the reward is the samples' mean."""
    held = gym.make(env_id, control_steps=5)
    single = gym.make(env_id, control_steps=1)
    held.reset(seed=9)
    single.reset(seed=9)
    rng = np.random.default_rng(4)
    for _ in range(6):
        a = rng.uniform(-0.2, 0.2, size=2).astype(np.float32)
        obs_h, r_h, term_h, trunc_h, info_h = held.step(a)
        rewards, rows = [], []
        for _ in range(5):
            obs_s, r_s, term_s, trunc_s, info_s = single.step(a)
            rewards.append(r_s)
            rows.append(info_s["tracking_error"])
        np.testing.assert_array_equal(info_h["samples"]["tracking_error"], np.array(rows))
        np.testing.assert_array_equal(info_h["state"], info_s["state"])
        np.testing.assert_array_equal(obs_h[held.unwrapped.preview_slice],
                                      obs_s[single.unwrapped.preview_slice])
        assert r_h == pytest.approx(np.mean(rewards), rel=1e-12)
        assert info_h["samples"]["time"][-1] == pytest.approx(info_s["time"])
    assert held.unwrapped.control_period == pytest.approx(5 * held.unwrapped.dt)


def test_control_steps_episode_lasts_the_registered_duration():
    env = gym.make("nmpc_gym/Crane-v0", control_steps=10, reference_randomization=False,
                   action="residual")
    env.reset(seed=0)
    n = 0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        n += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and n == 150
    assert info["time"] == pytest.approx(3.0)


@pytest.mark.parametrize("kwargs", [{"action": "residual"}, {"control_steps": 2}])
def test_controllers_refuse_envs_whose_actions_they_do_not_compute(kwargs):
    env = gym.make("nmpc_gym/MobileRobot-v0", **kwargs)
    with pytest.raises(ValueError, match="action='plain' and control_steps=1"):
        NMPCPolicy.for_env(env)
    with pytest.raises(ValueError, match="action='plain' and control_steps=1"):
        baseline_for("mobile_robot")[1](env)


@pytest.mark.parametrize("kwargs, match", [
    ({"observation": "full"}, "observation must be one of"),
    ({"action": "delta"}, "action must be one of"),
    ({"reward": "sparse"}, "reward must be one of"),
    ({"control_steps": 0}, "control_steps"),
])
def test_bad_learning_options_are_refused(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        gym.make("nmpc_gym/Arm-v0", **kwargs)


def test_raw_observation_is_the_measurement_and_preview_only():
    raw = gym.make("nmpc_gym/Crane-v0", observation="raw")
    rel = gym.make("nmpc_gym/Crane-v0")
    o_raw, _ = raw.reset(seed=1)
    o_rel, _ = rel.reset(seed=1)
    assert raw.unwrapped.feature_names == ()
    np.testing.assert_array_equal(o_rel[: o_raw.shape[0]], o_raw)


def test_native_vector_env_refuses_held_actions():
    with pytest.raises(ValueError, match="control_steps"):
        gym.make_vec("nmpc_gym/Arm-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     control_steps=2)


def test_a_residual_actions_feedforward_is_held_over_the_control_period():
    """With control_steps=5 the input of every sample of a step is the one of its first
    sample (the feedforward of the step's start plus the residual), as a controller at
    the control period holds its input."""
    env = gym.make("nmpc_gym/Crane-v0", action="residual", control_steps=5)
    one = gym.make("nmpc_gym/Crane-v0", action="residual")
    env.reset(seed=1)
    one.reset(seed=1)
    a = np.array([0.02, -0.01], dtype=np.float32)
    _, _, _, _, info = env.step(a)
    _, _, _, _, first = one.step(a)
    u = info["samples"]["input"]
    np.testing.assert_array_equal(u, np.tile(first["input"], (5, 1)))
    np.testing.assert_array_equal(info["samples"]["tracking_error"][0], first["tracking_error"])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_scale_changes_the_dense_reward_only(env_id):
    """``reward_scale`` enters the documented dense reward (checked from the step's
    tracking error and action) and nothing else: the same seeded episode keeps its states,
    tracking errors and quadratic costs."""
    default = gym.make(env_id)
    n_t = len(default.unwrapped.tracking_columns)
    scale = 0.2 * np.asarray(default.unwrapped.error_scale) * np.linspace(1.0, 2.0, n_t)
    sharp = gym.make(env_id, reward_scale=scale)
    np.testing.assert_array_equal(sharp.unwrapped.reward_scale, scale)
    default.reset(seed=3)
    sharp.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-0.3, 0.3, size=default.action_space.shape).astype(np.float32)
        _, r0, t0, _, i0 = default.step(a)
        _, r1, t1, _, i1 = sharp.step(a)
        np.testing.assert_array_equal(i1["state"], i0["state"])
        np.testing.assert_array_equal(i1["tracking_error"], i0["tracking_error"])
        assert i1["cost"] == i0["cost"]
        s = np.asarray(i1["tracking_error"]) / scale
        a = np.asarray(a, dtype=np.float64)
        expected = (0.5 * max(0.0, 1.0 - np.linalg.norm(s) / 20.0) + 0.5 * np.exp(-s @ s)
                    - 0.01 * float(np.clip(a, -1, 1) @ np.clip(a, -1, 1)) / a.size)
        assert r1 == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert t0 == t1
        if t0:
            break
    # a number applies to every tracked output; the packed value cannot be changed later
    one = gym.make(env_id, reward_scale=0.5).unwrapped
    np.testing.assert_array_equal(one.reward_scale, np.full(n_t, 0.5))
    with pytest.raises(ValueError, match="read-only"):
        one.reward_scale[0] = 1.0
    mine = np.full(n_t, 0.5)
    gym.make(env_id, reward_scale=mine)
    mine[0] = 1.0  # the caller's array stays the caller's


@pytest.mark.parametrize("bad, error", [
    (0.0, ValueError), (-1.0, ValueError), (float("nan"), ValueError),
    ([1.0, 2.0, 3.0], ValueError), (True, TypeError), ("0.001", TypeError),
])
def test_bad_reward_scales_are_refused(bad, error):
    with pytest.raises(error, match="reward_scale"):
        gym.make("nmpc_gym/Crane-v0", reward_scale=bad)


def test_reward_scale_is_refused_where_it_has_no_effect():
    with pytest.raises(ValueError, match="reward='dense' only"):
        gym.make("nmpc_gym/Crane-v0", reward="cost", reward_scale=0.001)

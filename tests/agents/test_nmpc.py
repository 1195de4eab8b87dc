"""NMPC + EKF closed loop on the three envs (friction, disturbance and noise on)."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.estimation import default_settings
from nmpc_gym.agents.records import SolverOptions, problem_records
from nmpc_gym.models.friction import linear_joint_friction
from nmpc_gym.plants.arm.baseline import ComputedTorquePD
from nmpc_gym.plants.arm.model import ArmModel
from nmpc_gym.plants.spec import DEFAULT
from tests.helpers import single_env_episodes


def closed_loop(env, policy, seed, options=None):
    obs, info = env.reset(seed=seed, options=options)
    infos, stats, start = [info], [], True
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        stats.append(getattr(policy, "last_stats", [{}])[0])
        obs, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            return infos, stats, terminated


def rms(errors):
    return float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))


@pytest.mark.parametrize("seed", [0, 1])
def test_arm_tracks_path_below_10_mrad_and_beats_computed_torque(seed):
    env = gym.make("nmpc_gym/Arm-v0")
    infos, stats, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    assert not terminated
    skip = int(round(1.0 / env.unwrapped.dt))
    e_nmpc = rms([i["tracking_error"] for i in infos[skip:]])
    assert e_nmpc < 0.01
    infos_ct, _, _ = closed_loop(env, ComputedTorquePD.for_env(env), seed)
    e_ct = rms([i["tracking_error"] for i in infos_ct[skip:]])
    assert e_nmpc < 0.5 * e_ct, (e_nmpc, e_ct)
    assert {s["status"] for s in stats} <= {"converged", "max-iterations"}


@pytest.mark.parametrize("seed", [0, 1])
def test_crane_moves_without_overshoot_and_ends_within_2_mm(seed):
    env = gym.make("nmpc_gym/Crane-v0")
    infos, stats, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    assert not terminated
    ref = env.unwrapped.reference
    start, goal = np.array(ref.start), np.array(ref.goal)
    distance = np.linalg.norm(goal - start)
    direction = (goal - start) / distance
    load = np.array([i["reference"][:2] + i["tracking_error"] for i in infos])
    progress = (load - start) @ direction
    assert progress.max() - distance < 0.01 * distance  # overshoot below 1 %
    assert np.linalg.norm(load[-1] - goal) < 2e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_mobile_robot_rms_position_error_below_2_cm(seed):
    env = gym.make("nmpc_gym/MobileRobot-v0")
    infos, stats, terminated = closed_loop(env, NMPCPolicy.for_env(env), seed)
    assert not terminated
    assert rms([i["tracking_error"] for i in infos]) < 0.02


def test_disturbance_estimation_removes_the_steady_offset():
    """A constant torque disturbance: with the EKF's disturbance states the NMPC
    has no steady offset; with them switched off it has one."""
    kwargs = dict(disturbance_scale=0.0)  # no drawn disturbance; the offset option sets it
    options = {"disturbance": {"offset": [5.0, -2.0], "slope": [0.0, 0.0]}}
    env = gym.make("nmpc_gym/Arm-v0", **kwargs)
    env_off = gym.make("nmpc_gym/Arm-v0", **kwargs)
    on = NMPCPolicy.for_env(env)
    off_settings = default_settings("arm")
    from dataclasses import replace

    off = NMPCPolicy.for_env(env_off, estimator=replace(off_settings, disturbance_model="none"))
    infos_on, _, _ = closed_loop(env, on, 0, options)
    infos_off, _, _ = closed_loop(env_off, off, 0, options)
    # the offset shows as the mean error over the second half of the episode
    half = len(infos_on) // 2
    bias_on = np.abs(np.mean([i["tracking_error"] for i in infos_on[half:]], axis=0)).max()
    bias_off = np.abs(np.mean([i["tracking_error"] for i in infos_off[half:]], axis=0)).max()
    assert bias_on < 1e-3
    assert bias_off > 5 * bias_on


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_evaluate_policy_runs_nmpc_on_a_vector_env(env_id):
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(env_id, n_envs=2, seed=0, env_kwargs={})
    policy = NMPCPolicy.for_env(gym.make(env_id))
    rewards, lengths = evaluate_policy(policy, venv, n_eval_episodes=2, warn=False,
                                       return_episode_rewards=True)
    # each copy's episode is the single-env episode of its seed (Monitor rounds to 1e-6)
    single = single_env_episodes(env_id, NMPCPolicy.for_env, [0, 1])
    assert sorted(zip(lengths, rewards)) == [
        (n, pytest.approx(r, abs=1e-6)) for n, r in sorted(single)]
    assert len(policy.last_stats) == 2
    for s in policy.last_stats:
        assert {"status", "iterations", "cost", "solve_time"} <= set(s)
        assert s["solve_time"] > 0


def test_batch_keeps_one_estimator_and_warm_start_per_env():
    env_a = gym.make("nmpc_gym/MobileRobot-v0")
    env_b = gym.make("nmpc_gym/MobileRobot-v0")
    oa, _ = env_a.reset(seed=0)
    ob, _ = env_b.reset(seed=1)
    batched = NMPCPolicy.for_env(env_a)
    single_a = NMPCPolicy.for_env(env_a)
    single_b = NMPCPolicy.for_env(env_b)
    start = True
    for _ in range(20):
        acts, _ = batched.predict(np.stack([oa, ob]), episode_start=np.array([start, start]))
        aa, _ = single_a.predict(oa, episode_start=np.array([start]))
        ab, _ = single_b.predict(ob, episode_start=np.array([start]))
        start = False
        np.testing.assert_array_equal(acts[0], aa)
        np.testing.assert_array_equal(acts[1], ab)
        oa, *_ = env_a.step(aa)
        ob, *_ = env_b.step(ab)


@pytest.mark.parametrize("method", ["cg", "gradient"])
def test_every_method_is_selectable(method):
    env = gym.make("nmpc_gym/MobileRobot-v0", max_episode_steps=50)
    policy = NMPCPolicy.for_env(env, method=method, max_iterations=30)
    infos, stats, terminated = closed_loop(env, policy, 0)
    assert not terminated
    assert all(s["status"] in ("converged", "max-iterations") for s in stats)


def test_time_budget_returns_best_iterate():
    env = gym.make("nmpc_gym/Arm-v0", max_episode_steps=20)
    policy = NMPCPolicy.for_env(env, method="cg", max_iterations=10_000, tol_grad=0.0,
                                tol_cost=0.0, time_budget=2e-4)
    _, stats, _ = closed_loop(env, policy, 0)
    assert {s["status"] for s in stats[1:]} == {"time-budget"}
    assert all(np.isfinite(s["cost"]) for s in stats)


def test_failed_solve_never_propagates_nan():
    env = gym.make("nmpc_gym/Arm-v0", max_episode_steps=30)
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    a0, _ = policy.predict(obs, episode_start=np.array([True]))
    previous = policy._memory[0]["U"].copy()
    obs, *_ = env.step(a0)
    policy._p = np.full_like(policy._p, np.nan)  # a model that can only produce NaN
    a1, _ = policy.predict(obs, episode_start=np.array([False]))
    assert np.all(np.isfinite(a1))
    assert policy.last_stats[0]["status"] == "failed"
    np.testing.assert_array_equal(policy._memory[0]["U"][:-1], previous[1:])


def test_bad_construction_and_inputs():
    arm = gym.make("nmpc_gym/Arm-v0")
    with pytest.raises(ValueError, match="preview"):
        NMPCPolicy.for_env(gym.make("nmpc_gym/Arm-v0", preview_steps=5))
    with pytest.raises(TypeError, match="unknown NMPC settings"):
        NMPCPolicy.for_env(arm, horizen=12)
    with pytest.raises(ValueError, match="method"):
        NMPCPolicy.for_env(arm, method="newton")
    with pytest.raises(TypeError, match="not an nmpc_gym tracking env"):
        NMPCPolicy.for_env(gym.make("Pendulum-v1"))
    # agents never make envs: an id is refused
    with pytest.raises(TypeError, match="env instance"):
        NMPCPolicy.for_env("nmpc_gym/Arm-v0")
    policy = NMPCPolicy.for_env(arm)
    with pytest.raises(ValueError, match="observation must have shape"):
        policy.predict(np.zeros(3))
    with pytest.raises(TypeError, match="ArmParams"):
        NMPCPolicy.for_env(arm, params=object())


def test_model_mismatch_is_a_second_params_instance():
    from nmpc_gym.plants.arm.model import ArmParams

    env = gym.make("nmpc_gym/Arm-v0", params=ArmParams(m2=6.0))
    policy = NMPCPolicy.for_env(env)  # the controller keeps the nominal m2 = 5
    assert policy.params == ArmParams()
    infos, _, terminated = closed_loop(env, policy, 0)
    assert not terminated
    skip = int(round(1.0 / env.unwrapped.dt))
    assert rms([i["tracking_error"] for i in infos[skip:]]) < 0.02


def test_time_budget_keeps_conjugate_gradients():
    """A generous budget runs the chosen method: CG with a time budget reaches the cost
    of one uninterrupted CG solve with the same iterations (a per-iteration restart would
    degrade it to steepest descent)."""
    from nmpc_gym.agents import solver as S

    env = gym.make("nmpc_gym/Arm-v0", max_episode_steps=10)
    budget = NMPCPolicy.for_env(env, method="cg", max_iterations=150, tol_grad=0.0,
                                tol_cost=0.0, time_budget=30.0)
    # the problem comes from a closed loop without a budget: with one, the chunks (and so
    # the states the loop visits) depend on how long the process's first solves take
    recorder = NMPCPolicy.for_env(env, method="cg", max_iterations=150, tol_grad=0.0,
                                  tol_cost=0.0)
    recorder.record_problems = True
    closed_loop(env, recorder, 0)
    pr = recorder.recorded[5]
    assert pr["plant"] == "arm"
    plant = S.ocp_plant(pr["plant"])
    records = problem_records(pr)
    args = (plant, pr["x0"], pr["U0"], pr["D"], *records)
    one_call = S.solve_ocp(*args, SolverOptions(S.METHODS["cg"], 150, 0.0, 0.0, 1e-9))
    gradient = S.solve_ocp(*args, SolverOptions(S.METHODS["gradient"], 150, 0.0, 0.0, 1e-9))
    U, status, iters, cost, gnorm, dt = budget._solve(
        pr["x0"], pr["U0"], pr["D"], pr["Yd"], pr["Xd"], pr["Ur"]
    )
    assert iters == 150
    assert cost == pytest.approx(S.total_cost(plant, pr["x0"], U, pr["D"], *records[:3]))
    # CG does better than steepest descent here, and the budgeted solve (one iteration,
    # then the other 149 in one call: one restart of the conjugate directions) keeps most
    # of that advantage (a restart every iteration would be steepest descent, none of
    # it); after 150 iterations on a nonconvex problem the two CG runs end at different
    # points (80-90 % of the advantage kept in the runs seen), so no closer comparison
    assert one_call[3] < gradient[3]
    assert cost <= one_call[3] + 0.5 * (gradient[3] - one_call[3]), \
        (cost, one_call[3], gradient[3])


def test_friction_none_means_no_friction_model_anywhere():
    env = gym.make("nmpc_gym/Arm-v0", max_episode_steps=3)
    policy = NMPCPolicy.for_env(env, friction=None)
    assert policy.friction is None
    assert not np.any(policy._fp[:, :6])
    obs, _ = env.reset(seed=0)
    policy.predict(obs, episode_start=np.array([True]))
    est = policy._memory[0]["est"]
    assert est.model.friction is None and not np.any(est.model._fp[:, :6])


def _first_estimator(policy, env):
    obs, _ = env.reset(seed=0)
    policy.predict(obs, episode_start=np.array([True]))
    return policy._memory[0]["est"]


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_friction_default_is_the_specs_controller_friction(env_id):
    env = gym.make(env_id, max_episode_steps=3)
    spec = env.unwrapped.plant_spec
    for policy in (NMPCPolicy.for_env(env), NMPCPolicy.for_env(env, friction=DEFAULT)):
        assert policy.friction == spec.controller_friction()
        # the plant's documented friction, with a switch at least as smooth
        assert dataclasses.replace(policy.friction, smoothing_velocity=0.0) == \
            dataclasses.replace(spec.plant_friction(), smoothing_velocity=0.0)
        assert policy.friction.smoothing_velocity >= spec.plant_friction().smoothing_velocity
        assert policy._fk is linear_joint_friction
        np.testing.assert_array_equal(policy._fp, spec.controller_friction().as_array())
        # the EKF predicts with the same friction model as the NMPC
        assert _first_estimator(policy, env).model.friction == policy.friction
    # friction compensation off: neither the prediction model nor the EKF has friction
    off = NMPCPolicy.for_env(env, friction_compensation=False)
    assert not np.any(off._fp[:, :6])
    assert _first_estimator(off, env).model.friction is None


def test_a_takagi_sugeno_model_selects_its_kernel_in_solver_and_estimator():
    from nmpc_gym.models.friction import ts_joint_friction
    from tests.helpers import random_takagi_sugeno, takagi_sugeno_torque

    env = gym.make("nmpc_gym/Arm-v0", max_episode_steps=3)
    ts = random_takagi_sugeno(seed=9, n_joints=2, scale=2.0, odd=True)
    policy = NMPCPolicy.for_env(env, friction=ts)
    assert policy.friction is ts and policy._fk is ts_joint_friction
    np.testing.assert_array_equal(policy._fp, ts.as_array())
    est = _first_estimator(policy, env)
    assert est.model.friction is ts and est.model._fk is ts_joint_friction
    # the initial approximation compensates gravity and that model's friction
    x0 = np.array([0.3, -0.2, 0.7, -0.4])
    preview = np.zeros(env.unwrapped.preview_shape)
    ur = policy._initial_approximation(x0, preview, np.zeros((policy.settings.horizon, 2)))
    expect = ArmModel().gravity(x0[:2]) + takagi_sugeno_torque(ts, x0[2:])
    np.testing.assert_allclose(ur, np.tile(expect, (policy.settings.horizon, 1)), rtol=1e-12)

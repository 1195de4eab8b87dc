import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

import nmpc_gym
from nmpc_gym.agents.baselines import EnvLayout
from nmpc_gym.plants.arm.baseline import ComputedTorquePD
from nmpc_gym.plants.crane.baseline import FlatnessFeedforward
from nmpc_gym.plants.mobile_robot.baseline import ReferenceFeedforward
from tests.helpers import single_env_episodes

BASELINES = {
    "nmpc_gym/Arm-v0": ComputedTorquePD,
    "nmpc_gym/Crane-v0": FlatnessFeedforward,
    "nmpc_gym/MobileRobot-v0": ReferenceFeedforward,
}


def run_episode(env, policy, seed, options=None):
    obs, info = env.reset(seed=seed, options=options)
    infos, start = [info], True
    while True:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            return infos, terminated


#: Per-episode RMS tracking error bound of each baseline with everything on [rad, m, m]:
#: about 2x the tracking-RMSE IQM of the shipped leaderboard's default scenario
#: (reports/leaderboard.md: computed-torque PD 0.017 rad, flatness PD 0.41 mm, Kanayama
#: 0.037 m) and above every episode seen (seeds 0-5: 0.010-0.037 rad, 0.15-0.71 mm,
#: 0.023-0.042 m).
BASELINE_RMSE = {"nmpc_gym/Arm-v0": 0.04, "nmpc_gym/Crane-v0": 1e-3,
                 "nmpc_gym/MobileRobot-v0": 0.06}


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_baseline_reaches_time_limit_with_everything_on(env_id, seed):
    env = gym.make(env_id)
    policy = BASELINES[env_id].for_env(env)
    infos, terminated = run_episode(env, policy, seed)
    assert not terminated, infos[-1]["termination"]
    assert len(infos) - 1 == env.spec.max_episode_steps
    e = np.array([i["tracking_error"] for i in infos[1:]])
    rmse = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert rmse < BASELINE_RMSE[env_id], rmse


def test_crane_open_loop_flatness_reproduces_planned_rope_lengths():
    """The paper's check (Section 3): the flatness torques of a straight-line move, applied
    open loop with disturbance, friction and noise off, reproduce the planned rope lengths
    to within 1 mm over the whole move."""
    env = gym.make("nmpc_gym/Crane-v0", friction=False, disturbance=False,
                   measurement_noise=False)
    policy = FlatnessFeedforward.open_loop(env)
    infos, terminated = run_episode(env, policy, 0,
                                    options={"start": (0.11, -0.40), "goal": (0.18, -0.18)})
    assert not terminated
    x = np.array([i["state"] for i in infos])
    ref = np.array([i["reference"] for i in infos])
    cols = env.unwrapped.reference_columns
    planned = ref[:, [cols.index("L1"), cols.index("L2"), cols.index("L3")]]
    assert np.abs(x[:, :3] - planned).max() < 1e-3
    # and the move was a real one: the ropes changed by centimetres
    assert np.ptp(planned, axis=0).max() > 0.05


def test_arm_computed_torque_without_effects_tracks_tightly():
    env = gym.make("nmpc_gym/Arm-v0", disturbance=False, measurement_noise=False)
    infos, terminated = run_episode(env, ComputedTorquePD.for_env(env), 0)
    e = np.array([i["tracking_error"] for i in infos[40:]])
    assert not terminated
    assert np.sqrt(np.mean(e**2)) < 5e-3


def test_robot_pure_feedforward_follows_reference_without_effects():
    env = gym.make("nmpc_gym/MobileRobot-v0", friction=False, disturbance=False,
                   measurement_noise=False)
    start = env.unwrapped  # reference starts at the robot's pose with state option
    obs, info = env.reset(seed=0)
    ref0 = info["reference"][:3]
    infos, terminated = run_episode(
        env, ReferenceFeedforward.for_env(env, feedback=False), 0,
        options={"state": ref0},
    )
    e = np.array([i["tracking_error"] for i in infos])
    assert start.dt == 0.02 and not terminated
    # zero-order hold of the reference speeds: the error grows only by discretisation
    assert np.abs(e).max() < 0.05


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_evaluate_policy_with_vector_env(env_id):
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(env_id, n_envs=2, seed=0)
    policy = BASELINES[env_id].for_env(gym.make(env_id))
    returns, lengths = evaluate_policy(policy, venv, n_eval_episodes=2, warn=False,
                                       return_episode_rewards=True)
    # each copy's episode is the single-env episode of its seed (Monitor rounds to 1e-6)
    single = single_env_episodes(env_id, BASELINES[env_id].for_env, [0, 1])
    assert sorted(zip(lengths, returns)) == [
        (n, pytest.approx(r, abs=1e-6)) for n, r in sorted(single)]
    assert lengths == [gym.spec(env_id).max_episode_steps] * 2


def test_batched_predict_matches_single():
    env = gym.make("nmpc_gym/Arm-v0")
    obs, _ = env.reset(seed=0)
    obs2 = obs + np.float32(0.01)
    single = ComputedTorquePD.for_env(env)
    batched = ComputedTorquePD.for_env(env)
    a1, _ = single.predict(obs, episode_start=np.array([True]))
    ab, _ = batched.predict(np.stack([obs, obs2]), episode_start=np.array([True, True]))
    np.testing.assert_array_equal(ab[0], a1)
    assert a1.shape == (2,) and ab.shape == (2, 2) and ab.dtype == np.float32


def test_wrong_env_and_shapes_rejected():
    with pytest.raises(ValueError, match="controls the arm plant, not 'crane'"):
        ComputedTorquePD.for_env(gym.make("nmpc_gym/Crane-v0"))
    with pytest.raises(TypeError, match="env instance"):
        ComputedTorquePD.for_env("nmpc_gym/Arm-v0")
    policy = ComputedTorquePD.for_env(gym.make("nmpc_gym/Arm-v0"))
    with pytest.raises(ValueError, match="observation must have shape"):
        policy.predict(np.zeros(5))
    with pytest.raises(ValueError, match="episode_start"):
        policy.predict(np.zeros((2, policy.layout.obs_dim)), episode_start=np.array([True]))
    with pytest.raises(TypeError, match="not an nmpc_gym tracking env"):
        EnvLayout.from_env(gym.make("Pendulum-v1"))


def test_crane_friction_feedforward_has_the_right_sign():
    """With winch friction on, the flatness torques plus the nominal friction feedforward
    (no feedback) still reproduce the move; without the feedforward, or with its sign
    flipped, the load drifts by centimetres."""
    env = gym.make("nmpc_gym/Crane-v0", disturbance=False, measurement_noise=False)

    def max_error(policy):
        infos, terminated = run_episode(env, policy, 0)
        return np.abs([i["tracking_error"] for i in infos]).max()

    compensated = max_error(FlatnessFeedforward.for_env(env, kp=0.0, kd=0.0))
    uncompensated = max_error(FlatnessFeedforward.open_loop(env))
    assert compensated < 1e-3
    assert uncompensated > 10 * compensated


def test_flatness_feedforward_uses_its_own_params():
    """The crane baseline's torques come from its nominal params, never from the plant's:
    open loop without friction, its input is the flatness map's u1, u2 (eq. 8, 11) of the
    planned move for the controller's load mass, whatever the plant's load is."""
    from nmpc_gym.plants.crane.model import CraneParams
    from nmpc_gym.plants.crane.reference import FLAT_COLUMNS, CraneMove
    from nmpc_gym.scaling import action_to_input

    env = gym.make("nmpc_gym/Crane-v0", params=CraneParams(m=0.16))
    base = env.unwrapped
    cols = [FLAT_COLUMNS.index("u1"), FLAT_COLUMNS.index("u2")]
    inputs = {}
    for m in (0.10, 0.13):
        obs, _ = env.reset(seed=0, options={"move_start": 0.0})
        ref = base.reference
        nominal = CraneParams(m=m)
        policy = FlatnessFeedforward.for_env(env, params=nominal, friction=None, kp=0.0, kd=0.0)
        plan = CraneMove(nominal, ref.start, ref.goal, ref.transfer_time, t_start=ref.t_start)
        o = obs
        for k in range(50):
            a, _ = policy.predict(o, episode_start=np.array([k == 0]))
            u = action_to_input(a.astype(np.float64), base.u_low, base.u_high)
            expect = plan.evaluate(base.time)[0, cols]
            # the policy reads the float32 preview: the rest geometry's cos(gamma) amplifies
            # its rounding to ~1e-4 relative in u1
            np.testing.assert_allclose(u, expect, rtol=1e-3)
            inputs.setdefault(m, []).append(u)
            o, *_ = env.step(a)
    # the load mass of the controller, not of the plant, sets the torques (T3 ~ m)
    u_light, u_heavy = np.array(inputs[0.10]), np.array(inputs[0.13])
    assert np.all(u_heavy[:, 1] > 1.2 * u_light[:, 1])


def test_baseline_friction_vocabulary():
    env = gym.make("nmpc_gym/Arm-v0")
    spec = env.unwrapped.plant_spec
    assert ComputedTorquePD.for_env(env).friction == spec.plant_friction()
    assert ComputedTorquePD.for_env(env, friction=None).friction is None
    assert FlatnessFeedforward.for_env(gym.make("nmpc_gym/Crane-v0"), friction=None).friction \
        is None
    with pytest.raises(TypeError, match="TakagiSugenoFriction"):
        ComputedTorquePD.for_env(env, friction=True)


def test_baseline_registry():
    from nmpc_gym.agents.baselines import baseline_for
    from nmpc_gym.plants.registry import plant_info

    for env_id, cls in BASELINES.items():
        env = gym.make(env_id)
        name, factory = baseline_for(env.unwrapped.plant)
        assert isinstance(name, str) and name
        assert isinstance(factory(env), cls)
        assert plant_info(env.unwrapped.plant).baseline.name == name  # the declaration
    with pytest.raises(ValueError, match="unknown plant 'no_such_plant'"):
        baseline_for("no_such_plant")

"""The NMPC's compiled per-sample set-up (``control_setup``) against its Python path."""

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.plants.spec import PlantSpec, get_plant


def _episodes(env, policy, seeds, steps, batch=1):
    """Actions and statistics (without the measured solve time) of ``policy`` on the
    seeded episodes, ``batch`` copies of each observation per call (a batch of envs)."""
    actions, stats = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        start = True
        for _ in range(steps):
            obs_b = np.repeat(obs[None, :], batch, axis=0)
            a, _ = policy.predict(obs_b, episode_start=np.full(batch, start))
            start = False
            actions.append(a.copy())
            stats.append([{k: v for k, v in s.items() if k != "solve_time"}
                          for s in policy.last_stats])
            obs, _, terminated, truncated, _ = env.step(a[0])
            if terminated or truncated:
                break
    return np.array(actions), stats


def _both(env_id, steps, seeds=(0, 1), env_kwargs=None, batch=1, **options):
    out = []
    for compiled in (True, False):
        env = gym.make(env_id, **(env_kwargs or {}))
        policy = NMPCPolicy.for_env(env, **options)
        policy.compiled_setup = compiled
        out.append(_episodes(env, policy, seeds, steps, batch))
    return out


STEPS = {"nmpc_gym/Arm-v0": 80, "nmpc_gym/Crane-v0": 250, "nmpc_gym/MobileRobot-v0": 150}


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_compiled_setup_gives_the_same_actions_and_stats_as_python(env_id):
    (a1, s1), (a0, s0) = _both(env_id, STEPS[env_id])
    assert a1.shape[0] > 50
    np.testing.assert_array_equal(a1, a0)
    assert repr(s1) == repr(s0)  # exact floats, NaN equal to NaN


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_compiled_setup_same_with_rejected_measurements_and_no_compensation(env_id):
    # heavy noise: the EKF's gate rejects measurements (the prediction is kept); and the
    # disturbance estimate left out of the model
    (a1, s1), (a0, s0) = _both(env_id, STEPS[env_id] // 2, seeds=(3,),
                               env_kwargs={"noise_scale": 30.0}, batch=2,
                               disturbance_compensation=False)
    np.testing.assert_array_equal(a1, a0)
    assert repr(s1) == repr(s0)  # exact floats, NaN equal to NaN


def test_compiled_setup_is_used_and_falls_back_where_it_does_not_apply():
    env = gym.make("nmpc_gym/Crane-v0")
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    policy.predict(obs, episode_start=np.array([True]))
    policy.predict(obs)
    assert policy._setup_fn is not None  # the compiled set-up ran
    # a read-only observation of float64 takes the Python path (same numbers)
    ro = np.asarray(obs, dtype=np.float64)
    ro.setflags(write=False)
    fresh = NMPCPolicy.for_env(env)
    fresh.predict(ro, episode_start=np.array([True]))
    a_ro, _ = fresh.predict(ro)
    assert fresh._setup_fn is None
    ref = NMPCPolicy.for_env(env)
    ref.predict(np.array(obs, dtype=np.float64), episode_start=np.array([True]))
    a_ref, _ = ref.predict(np.array(obs, dtype=np.float64))
    np.testing.assert_array_equal(a_ro, a_ref)


@pytest.mark.parametrize("plant", ["arm", "crane", "mobile_robot"])
def test_initial_input_kernel_equals_initial_input(plant):
    spec = get_plant(plant)
    env = gym.make({"arm": "nmpc_gym/Arm-v0", "crane": "nmpc_gym/Crane-v0",
                    "mobile_robot": "nmpc_gym/MobileRobot-v0"}[plant])
    base = env.unwrapped
    cols = list(base.reference_columns)
    rng = np.random.default_rng(0)
    from nmpc_gym.models.friction import friction_arrays

    fk, fp = friction_arrays(spec.controller_friction())
    params = spec.params_cls()
    idx = np.array([cols.index(c) for c in spec.feedforward.columns], dtype=np.int64)
    for seed in range(5):
        base.reset(seed=seed)
        rows = np.ascontiguousarray(base._reference_rows(0, 10))
        x0 = np.asarray(base.state, dtype=np.float64) + 0.01 * rng.standard_normal(spec.nx)
        expected = spec.feedforward.initial_input(params, fk, fp, x0, rows, cols)
        out = np.empty((10, spec.nu))
        spec.feedforward.kernel(x0, rows, idx, params.as_array(), fk, fp, out)
        np.testing.assert_array_equal(out, expected)


def test_spec_refuses_an_initial_input_kernel_that_is_not_compiled():
    import dataclasses

    spec = get_plant("arm")
    ff = spec.feedforward
    with pytest.raises(TypeError, match="Feedforward.kernel must be a numba-compiled"):
        dataclasses.replace(ff, kernel=lambda *a: None)
    plain = dataclasses.replace(ff, kernel=None, columns=())
    assert isinstance(dataclasses.replace(spec, feedforward=plain), PlantSpec)

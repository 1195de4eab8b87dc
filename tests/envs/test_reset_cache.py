"""``TrackingEnv.reset_cache``: a replayed seeded reset restores the first one's outcome;
everything after it (observations, rewards, infos, draws, pickled copies) must be what
computing the reset again gives, checked against the same env with the cache off."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym

INFO_ARRAYS = ("state", "reference", "disturbance", "friction", "tracking_error", "input")


def _record(env, seeds, steps=30, options=None):
    """Rows of what the env returns over episodes started with ``reset(seed=s)``."""
    rows = []
    rng = np.random.default_rng(1)
    for s in seeds:
        obs, info = env.reset(seed=s, options=options)
        u = env.unwrapped
        rows.append(("reset", obs, *(info[k] for k in INFO_ARRAYS), info["time"],
                     info["termination"], info["cost"], u.np_random_seed,
                     u.np_random.bit_generator.state, u.state,
                     u.np_random.bit_generator.seed_seq.entropy))
        for _ in range(steps):
            a = rng.uniform(-1.2, 1.2, env.action_space.shape).astype(np.float32)
            obs, r, term, trunc, info = env.step(a)
            rows.append(("step", obs, r, term, trunc, *(info[k] for k in INFO_ARRAYS),
                         info["time"], info["termination"], info["cost"]))
            if term or trunc:
                break
    return rows


def _assert_same(got, ref):
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert len(g) == len(r)
        for x, y in zip(g, r):
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype
                np.testing.assert_array_equal(x, y)
            else:
                assert type(x) is type(y) and x == y


def _envs(env_id, **kwargs):
    cached = gym.make(env_id, **kwargs)
    plain = gym.make(env_id, **kwargs)
    plain.unwrapped.reset_cache = False  # computes every reset
    return cached, plain


SEEDS = [0, 0, 1, None, 0, 0, None, 1, 1, 0]


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
@pytest.mark.parametrize("kwargs", [{}, {"observation": "raw"}, {"disturbance": False},
                                    {"reference_randomization": False}])
def test_replayed_resets_equal_computed_ones(env_id, kwargs):
    cached, plain = _envs(env_id, **kwargs)
    _assert_same(_record(cached, SEEDS), _record(plain, SEEDS))


def test_the_arm_uses_the_cache():
    env = gym.make("nmpc_gym/Arm-v0")
    assert env.unwrapped.reset_cache
    env.reset(seed=4)
    snap = env.unwrapped._reset_snapshot
    assert snap is not None and snap[0] == 4
    env.step(env.action_space.sample())
    env.reset(seed=4)
    assert env.unwrapped._reset_snapshot is snap  # restored, not computed
    env.reset(seed=4, options={"state": [-0.5, 0.8, 0.0, 0.0]})  # options: computed
    assert env.unwrapped._reset_snapshot is snap


def test_restored_reset_owns_its_arrays():
    """Writing into what a restored reset returned, or stepping it, leaves the next
    restored reset as the computed one."""
    cached, plain = _envs("nmpc_gym/Arm-v0")
    for env in (cached, plain):
        env.reset(seed=2)
        obs, info = env.reset(seed=2)
        obs[:] = 7.0
        info["state"][:] = 7.0
        for _ in range(300):  # grows the reference table
            _, _, term, trunc, _ = env.step(np.zeros(2, np.float32))
            if term or trunc:
                break
    _assert_same(_record(cached, [2, 2], steps=60), _record(plain, [2, 2], steps=60))


def test_options_and_other_seeds_are_computed():
    cached, plain = _envs("nmpc_gym/Arm-v0")
    state = {"state": [-0.55, 0.85, 0.1, 0.0]}
    _assert_same(_record(cached, [3, 3], options=state), _record(plain, [3, 3], options=state))
    _assert_same(_record(cached, [3, 5, 3, 5]), _record(plain, [3, 5, 3, 5]))


def test_pickled_copy_continues_like_the_original():
    env = gym.make("nmpc_gym/Arm-v0")
    env.reset(seed=6)
    env.reset(seed=6)  # restored
    copy = pickle.loads(pickle.dumps(env))
    assert copy.unwrapped._reset_snapshot is None  # a cache, not pickled
    _assert_same(_record(copy, [None, 6, 6]), _record(env, [None, 6, 6]))


def test_vector_env_with_replayed_seeds_matches_sync():
    native = gym.make_vec("nmpc_gym/Arm-v0", num_envs=3,
                          vectorization_mode="vector_entry_point")
    sync = gym.make_vec("nmpc_gym/Arm-v0", num_envs=3, vectorization_mode="sync")
    for s in sync.envs:
        s.unwrapped.reset_cache = False
    rng = np.random.default_rng(3)
    for _ in range(3):
        o1, i1 = native.reset(seed=10)
        o2, i2 = sync.reset(seed=10)
        np.testing.assert_array_equal(o1, o2)
        for _ in range(25):
            a = rng.uniform(-1, 1, native.action_space.shape).astype(np.float32)
            r1, r2 = native.step(a), sync.step(a)
            for x, y in zip(r1[:4], r2[:4]):
                np.testing.assert_array_equal(x, y)
            for k in INFO_ARRAYS:
                np.testing.assert_array_equal(r1[4][k], r2[4][k])

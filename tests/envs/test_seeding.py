"""The env's seeding (:mod:`nmpc_gym.envs.seeding`) against Gymnasium's own: the same
generator state, draws, seed, spawned children and pickling, and an env reset with a seed
leaves ``np_random`` as ``gymnasium.Env.reset(seed=...)`` would."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

import nmpc_gym
from nmpc_gym.envs import seeding as env_seeding

SEEDS = (0, 1, 7, 12345, 2**32 - 1, 2**32, 2**63 + 5, 10**30)


@pytest.mark.parametrize("seed", SEEDS)
def test_generator_equals_gymnasium(seed):
    for _ in range(2):  # the first call fills the cache, the second reads it
        got, got_seed = env_seeding.np_random(seed)
        ref, ref_seed = seeding.np_random(seed)
        assert got_seed == ref_seed == seed
        assert type(got) is type(ref) is np.random.Generator
        assert type(got.bit_generator) is np.random.PCG64
        assert got.bit_generator.state == ref.bit_generator.state
        np.testing.assert_array_equal(got.random(5), ref.random(5))
        np.testing.assert_array_equal(got.standard_normal((3, 2)), ref.standard_normal((3, 2)))
        np.testing.assert_array_equal(got.integers(0, 1000, 7), ref.integers(0, 1000, 7))
        seq = got.bit_generator.seed_seq
        assert isinstance(seq, np.random.SeedSequence)
        assert seq.entropy == seed and seq.spawn_key == () and seq.n_children_spawned == 0
        np.testing.assert_array_equal(seq.pool, ref.bit_generator.seed_seq.pool)
        # other requests than PCG64's are computed, not served from the cache
        np.testing.assert_array_equal(seq.generate_state(8),
                                      np.random.SeedSequence(seed).generate_state(8))
        np.testing.assert_array_equal(seq.generate_state(4, np.uint32),
                                      np.random.SeedSequence(seed).generate_state(4))


def test_fresh_generator_each_call_and_cached_words_are_not_shared():
    a, _ = env_seeding.np_random(3)
    b, _ = env_seeding.np_random(3)
    assert a is not b and a.bit_generator is not b.bit_generator
    a.random(10)  # advancing one leaves the other where it started
    np.testing.assert_array_equal(b.random(3), seeding.np_random(3)[0].random(3))
    words = a.bit_generator.seed_seq.generate_state(4, np.uint64)
    words[:] = 0  # a copy: the cache is not changed through it
    np.testing.assert_array_equal(env_seeding.np_random(3)[0].random(2),
                                  seeding.np_random(3)[0].random(2))


def test_spawn_and_pickle_like_gymnasium():
    got, _ = env_seeding.np_random(11)
    ref, _ = seeding.np_random(11)
    for g, r in zip(got.spawn(3), ref.spawn(3)):
        assert g.bit_generator.state == r.bit_generator.state
    got.random(4)
    copy = pickle.loads(pickle.dumps(got))
    np.testing.assert_array_equal(copy.random(6), got.random(6))


def test_cache_is_bounded():
    for seed in range(env_seeding.CACHE_SIZE * 3):
        g, _ = env_seeding.np_random(seed)
        assert g.bit_generator.state == seeding.np_random(seed)[0].bit_generator.state
    assert len(env_seeding._words) <= env_seeding.CACHE_SIZE


@pytest.mark.parametrize("seed", [-1, 1.0, True, "3", None])
def test_bad_seed_refused(seed):
    with pytest.raises(ValueError, match="non-negative int"):
        env_seeding.np_random(seed)


def _episodes(env_id, seeds):
    """Observations, rewards and generator states of short episodes started with
    ``reset(seed=s)`` for each of ``seeds`` (``None``: unseeded), random actions."""
    env = gym.make(env_id)
    rows = []
    actions = np.random.default_rng(0).uniform(-1, 1, (20, *env.action_space.shape))
    for s in seeds:
        obs, info = env.reset(seed=s)
        u = env.unwrapped
        rows.append((obs, info["state"], u.np_random_seed, u.np_random.bit_generator.state))
        for a in actions:
            obs, r, term, trunc, _ = env.step(a.astype(np.float32))
            rows.append((obs, r))
            if term or trunc:
                break
    return rows


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_env_reset_seeds_as_gymnasium(env_id, monkeypatch):
    seeds = [0, 5, None, np.int64(9), 5, None]
    got = _episodes(env_id, seeds)
    # the same episodes with Gymnasium's seeding in the reset
    import nmpc_gym.envs.base as base

    monkeypatch.setattr(base, "seeded_np_random", seeding.np_random)
    ref = _episodes(env_id, [None if s is None else int(s) for s in seeds])
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert len(g) == len(r)
        for x, y in zip(g, r):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y

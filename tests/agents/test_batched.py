"""Batched NMPC predict (nmpc_gym.agents.batched): a batch of envs gives, row by row, the
actions, statistics and plans of single-env policies, bit for bit."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.batched import BatchedControl, BatchResult

N_ENVS = 8
SEEDS = [11 + 7 * k for k in range(N_ENVS)]
STEPS = 50
RESTART_ROW, RESTART_STEP = 3, 20  # an episode start in the middle of the run
FALLBACK_ROW, FALLBACK_STEP = 5, 30  # a row whose plan is poisoned: it falls back
#: the statistics that must agree (solve_time is the batch's wall time, shared)
COMPARED = ("status", "iterations", "cost", "gradient_norm", "estimator", "fallback")


def _poison(policy, i):
    """Make env ``i``'s previous plan non-finite: the next warm start is not finite, so
    no problem is set up and the safe input is applied (the same on both paths)."""
    mem = policy._memory[i]
    mem["U"] = np.full_like(mem["U"], np.nan)


def run_both(env_id, steps=STEPS, make=NMPCPolicy.for_env, batched=True):
    """Drive one batched policy over a native vector env and ``N_ENVS`` single-env
    policies over single envs with the same seeds and actions; compare every step and
    return the batched policy and how many rows ran batched."""
    venv = gym.make_vec(env_id, num_envs=N_ENVS, vectorization_mode="vector_entry_point")
    envs = [gym.make(env_id) for _ in range(N_ENVS)]
    pol = make(venv)
    pol.batched = batched
    singles = [make(e) for e in envs]
    obs, _ = venv.reset(seed=SEEDS)
    sobs = [e.reset(seed=s)[0] for e, s in zip(envs, SEEDS)]
    start = np.ones(N_ENVS, dtype=bool)
    n_batched = 0
    seen_fallback = False
    for step in range(steps):
        if step == RESTART_STEP:
            start[RESTART_ROW] = True
        if step == FALLBACK_STEP:
            _poison(pol, FALLBACK_ROW)
            _poison(singles[FALLBACK_ROW], 0)
        actions, _ = pol.predict(obs, episode_start=start)
        n_batched += len(pol.last_batched)
        for k in range(N_ENVS):
            np.testing.assert_array_equal(np.asarray(sobs[k]), obs[k])
            a, _ = singles[k].predict(sobs[k], episode_start=np.array([start[k]]))
            assert a.dtype == actions.dtype == np.float32
            np.testing.assert_array_equal(a, actions[k], err_msg=f"step {step} env {k}")
            got, want = pol.last_stats[k], singles[k].last_stats[0]
            assert {key: got[key] for key in COMPARED} == {key: want[key] for key in COMPARED}
            np.testing.assert_array_equal(pol.planned_inputs(k), singles[k].planned_inputs(0))
            np.testing.assert_array_equal(pol.planned_actions(k),
                                          singles[k].planned_actions(0))
            est, sest = pol.estimator(k), singles[k].estimator(0)
            np.testing.assert_array_equal(est.x, sest.x)
            np.testing.assert_array_equal(est.P, sest.P)
        if step == FALLBACK_STEP:
            assert pol.last_stats[FALLBACK_ROW]["fallback"] is not None
            assert FALLBACK_ROW in pol.last_batched or not batched
            seen_fallback = True
        if step == RESTART_STEP:
            assert pol.last_stats[RESTART_ROW]["estimator"] == "initialised"
            assert RESTART_ROW not in pol.last_batched  # a start takes the Python path
        start[:] = False
        obs, *_ = venv.step(actions)
        sobs = [e.step(a)[0] for e, a in zip(envs, actions)]
    assert seen_fallback
    return pol, n_batched


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_batch_equals_single_env_policies_bit_for_bit(env_id):
    pol, n_batched = run_both(env_id)
    # every row after its first step, except the restarted row's first step again
    assert n_batched == (STEPS - 1) * N_ENVS - 1
    assert pol._batch is not None and pol._batch._fn is not None


def test_batching_off_gives_the_same_and_compiles_nothing():
    pol, n_batched = run_both(nmpc_gym.ENV_IDS[0], steps=FALLBACK_STEP + 2, batched=False)
    assert n_batched == 0
    assert pol._batch is None


def test_single_rows_never_make_the_batched_kernel():
    env = gym.make(nmpc_gym.ENV_IDS[0])
    pol = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=0)
    for k in range(3):
        action, _ = pol.predict(obs, episode_start=np.array([k == 0]))
        obs, *_ = env.step(action)
    assert pol._batch is None and pol.last_batched == ()


def test_a_row_that_raised_in_the_parallel_loop_is_redone_on_the_single_env_path(
        monkeypatch):
    """numba's parallel loop drops a row's exception; the row's ``done`` flag stays false
    and the single-env path redoes it (with the same result)."""
    original = BatchedControl.__call__

    def drop_row_two(self, *args, **kwargs):
        res = original(self, *args, **kwargs)
        res._r[23][2] = False  # as if row 2 of the call had raised
        return BatchResult(res._r, res.wall_time)

    monkeypatch.setattr(BatchedControl, "__call__", drop_row_two)
    pol, n_batched = run_both(nmpc_gym.ENV_IDS[0], steps=FALLBACK_STEP + 2)
    assert 2 not in pol.last_batched and n_batched > 0


def test_pickled_batched_policy_continues_bit_for_bit():
    env_id = nmpc_gym.ENV_IDS[0]
    venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
    pol = NMPCPolicy.for_env(venv)
    obs, _ = venv.reset(seed=[1, 2, 3])
    start = np.ones(3, dtype=bool)
    for _ in range(5):
        actions, _ = pol.predict(obs, episode_start=start)
        start[:] = False
        obs, *_ = venv.step(actions)
    copy = pickle.loads(pickle.dumps(pol))
    assert copy._batch is None  # the compiled entry point is not pickled
    for _ in range(5):
        a, _ = pol.predict(obs, episode_start=start)
        b, _ = copy.predict(obs, episode_start=start)
        np.testing.assert_array_equal(a, b)
        assert copy.last_batched == (0, 1, 2)
        obs, *_ = venv.step(a)


def test_batched_rows_share_the_call_wall_time():
    """The batched rows' solve_time is the call's wall time shared among the solved rows:
    one positive time for all of them."""
    env_id = nmpc_gym.ENV_IDS[0]
    venv = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point")
    pol = NMPCPolicy.for_env(venv)
    obs, _ = venv.reset(seed=[4, 5, 6, 7])
    pol.predict(obs, episode_start=np.ones(4, dtype=bool))
    pol.predict(obs, episode_start=np.zeros(4, dtype=bool))
    assert pol.last_batched == (0, 1, 2, 3)
    times = [s["solve_time"] for s in pol.last_stats]
    assert len(set(times)) == 1 and times[0] > 0.0


def _outer(inner_source, **options):
    """A compiled ``outer`` calling a compiled ``inner`` made from ``inner_source``."""
    from numba import njit

    g = {}
    exec(inner_source, g)  # noqa: S102 - test code of its own
    inner = njit(**options)(g["inner"])
    h = {"inner": inner}
    exec("def outer(x):\n    return inner(x)\n", h)  # noqa: S102
    return njit(h["outer"])


def test_callees_digest_changes_with_a_callee_code_or_options():
    """The batched kernel's cache key covers the per-row kernels it calls: their code and
    compile options (numba's own key covers only the kernel's file)."""
    from nmpc_gym.agents.batched import callees_digest

    base = callees_digest(_outer("def inner(x):\n    return x + 1.0\n"))
    assert base == callees_digest(_outer("def inner(x):\n    return x + 1.0\n"))
    assert base != callees_digest(_outer("def inner(x):\n    return x + 2.0\n"))
    assert base != callees_digest(_outer("def inner(x):\n    return x + 1.0\n",
                                         fastmath={"contract"}))

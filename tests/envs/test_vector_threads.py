"""The native vector env's choice between its threaded and its serial batch step
(``threads=None``): it runs the faster one by the time between steps, probes the other
now and then, and the results never depend on the mode."""

from __future__ import annotations

import gymnasium as gym
import numba
import numpy as np
import pytest

from nmpc_gym.envs import vector
from nmpc_gym.envs.vector import PROBE_CALLS, PROBE_PERIOD


def _chooser(threads=None):
    vec = gym.make_vec("nmpc_gym/Arm-v0", num_envs=3,
                       vectorization_mode="vector_entry_point", threads=threads)
    return vec.unwrapped


def _drive(env, cost, calls, monkeypatch):
    """Call ``_choose_parallel`` ``calls`` times with a clock that advances by
    ``cost[mode]`` seconds after each call; returns the modes chosen."""
    clock = [0.0]
    monkeypatch.setattr(vector.time, "perf_counter", lambda: clock[0])
    modes = []
    for _ in range(calls):
        m = env._choose_parallel()
        modes.append(m)
        clock[0] += cost[m]
    return modes


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
@pytest.mark.parametrize("faster", [False, True])
def test_runs_the_faster_mode_and_probes_the_other(faster, monkeypatch):
    env = _chooser()
    if not env._adaptive:
        pytest.skip("numba's threading layer is not OpenMP or TBB here")
    cost = {faster: 1e-4, not faster: 5e-3}
    n = 2 * PROBE_CALLS + 40 * PROBE_PERIOD
    modes = _drive(env, cost, n, monkeypatch)
    # both at the start, then the faster one nearly always
    assert modes[:2 * PROBE_CALLS] == [True] * PROBE_CALLS + [False] * PROBE_CALLS
    rest = modes[2 * PROBE_CALLS:]
    slow = sum(m != faster for m in rest)
    assert 0 < slow <= 3 * PROBE_CALLS * 5  # probes, fewer and fewer (the wait doubles)
    assert env._period > PROBE_PERIOD


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_switches_when_the_other_mode_becomes_faster(monkeypatch):
    env = _chooser()
    if not env._adaptive:
        pytest.skip("numba's threading layer is not OpenMP or TBB here")
    cost = {True: 5e-3, False: 1e-4}  # threads slow first (busy cores) ...
    _drive(env, cost, 2 * PROBE_CALLS + 10, monkeypatch)
    assert env._mode is False
    cost[True], cost[False] = 1e-5, 1e-4  # ... then faster
    modes = _drive(env, cost, 4 * PROBE_PERIOD, monkeypatch)
    late = modes[-2 * PROBE_PERIOD:]
    assert env._mode is True
    assert sum(not m for m in late) <= 2 * PROBE_CALLS  # the serial mode only probed


def test_explicit_threads_are_not_adaptive():
    assert not _chooser(1)._adaptive
    assert not _chooser(1)._parallel


def test_mode_changes_leave_the_results(monkeypatch):
    """Threaded and serial calls mixed at random give what the serial env gives."""
    auto = gym.make_vec("nmpc_gym/Crane-v0", num_envs=4,
                        vectorization_mode="vector_entry_point")
    serial = gym.make_vec("nmpc_gym/Crane-v0", num_envs=4,
                          vectorization_mode="vector_entry_point", threads=1)
    flips = np.random.default_rng(5)
    monkeypatch.setattr(auto.unwrapped, "_choose_parallel",
                        lambda: bool(flips.integers(2)))
    auto.unwrapped._adaptive = True
    rng = np.random.default_rng(0)
    ra, rs = auto.reset(seed=1), serial.reset(seed=1)
    np.testing.assert_array_equal(ra[0], rs[0])
    for _ in range(60):
        a = rng.uniform(-1, 1, auto.action_space.shape)
        for x, y in zip(auto.step(a)[:4], serial.step(a.copy())[:4]):
            np.testing.assert_array_equal(x, y, strict=True)

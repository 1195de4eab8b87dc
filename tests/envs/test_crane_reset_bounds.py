"""The crane's timing reset options are bounded, and an infeasible move names the option
that made it infeasible and the transfer time that is feasible (issue 12, item 6)."""

from __future__ import annotations

import re
import time
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401

CRANE = "nmpc_gym/Crane-v0"


@pytest.fixture
def env():
    e = gym.make(CRANE).unwrapped
    yield e
    e.close()


@pytest.mark.parametrize("key", ["transfer_time", "move_start"])
@pytest.mark.parametrize("value", [1e5, 1e9, 1e300, 301.0])
def test_huge_timing_options_are_rejected_at_once(env, key, value):
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(ValueError) as err:
            env.reset(seed=0, options={key: value})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 0.5  # no planning
    assert peak < 1e6  # no memory
    msg = str(err.value)
    assert f"reset option {key!r}" in msg
    low = "(0" if key == "transfer_time" else "[0"
    assert f"must be in {low}, 300] s" in msg and "registered episode of 3 s" in msg
    env.reset(seed=0)  # the env is still usable


@pytest.mark.parametrize("options", [{"transfer_time": 0.0}, {"transfer_time": -1.0},
                                     {"move_start": -0.1}])
def test_nonpositive_timing_options(env, options):
    (key,) = options
    with pytest.raises(ValueError, match=rf"reset option '{key}' \[s\] must be in"):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize("key", ["transfer_time", "move_start"])
@pytest.mark.parametrize("value", ["2", None, True, [1.0]])
def test_timing_options_of_the_wrong_type(env, key, value):
    with pytest.raises(TypeError, match=rf"reset option '{key}' \[s\] must be a real number"):
        env.reset(seed=0, options={key: value})


def test_the_bounds_themselves_are_accepted(env):
    env.reset(seed=0, options={"transfer_time": 300.0, "move_start": 300.0})
    env.step(np.zeros(2))
    env.reset(seed=0, options={"move_start": 0.0})


def _shortest(msg: str) -> float:
    m = re.search(r"use transfer_time >= ([0-9.e+-]+) s", msg)
    assert m, msg
    return float(m.group(1))


@pytest.mark.parametrize("randomized", [True, False])
def test_too_short_transfer_time_names_the_option_and_what_is_feasible(randomized):
    env = gym.make(CRANE, reference_randomization=randomized).unwrapped
    with pytest.raises(ValueError) as err:
        env.reset(seed=0, options={"transfer_time": 1e-3})
    msg = str(err.value)
    assert "reset option 'transfer_time'" in msg and "transfer_time = 0.001 s" in msg
    assert "shortest feasible transfer_time" in msg
    shortest = _shortest(msg)
    assert 0.05 < shortest < 2.0  # the default move takes 2 s
    # the suggested time is feasible for the default move, and a clearly shorter one is not
    fixed = gym.make(CRANE, reference_randomization=False).unwrapped
    fixed.reset(seed=0, options={"transfer_time": shortest})
    with pytest.raises(ValueError, match="transfer_time"):
        fixed.reset(seed=0, options={"transfer_time": 0.8 * shortest})


def test_infeasible_move_names_move_start_and_points(env):
    with pytest.raises(ValueError) as err:
        env.reset(seed=0, options={"transfer_time": 1e-3, "move_start": 0.5})
    msg = str(err.value)
    assert "'transfer_time', 'move_start'" in msg and "move_start = 0.5 s" in msg
    with pytest.raises(ValueError) as err:
        env.reset(seed=0, options={"start": (0.12, -0.35), "goal": (0.18, -0.05),
                                   "transfer_time": 0.01})
    msg = str(err.value)
    assert "reset options 'start', 'goal', 'transfer_time'" in msg
    assert "for this move" in msg
    _shortest(msg)
    # a point outside the workspace: no transfer time helps, so none is suggested
    with pytest.raises(ValueError) as err:
        env.reset(seed=0, options={"goal": (0.5, -0.2)})
    msg = str(err.value)
    assert "reset option 'goal'" in msg and "outside the at-rest workspace" in msg
    assert "shortest feasible" not in msg


def test_a_vanishing_transfer_time_is_refused_not_divided_by():
    """A positive transfer time whose 4th power underflows (found by the property tests)
    is a ValueError naming the option, not a ZeroDivisionError in the planner."""
    env = gym.make("nmpc_gym/Crane-v0")
    with pytest.raises(ValueError, match="transfer_time"):
        env.reset(seed=5, options={"transfer_time": 2.1115559359685492e-106})
    env.reset(seed=5)  # the env recovers

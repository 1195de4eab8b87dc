"""Property-based tests of the shipped envs' input checks (issue 12).

* ``step``: an action of any shape, dtype (ints, floats, bools, complex, objects,
  strings) and value (NaN, inf, huge) either raises a ``TypeError``/``ValueError`` that
  names the action, or -- exactly when it is a finite real array of the action's shape --
  gives a valid step (finite float32 observation of the observation space's shape, finite
  float reward, bool flags, an info dict).
* ``reset``: options with unknown keys, values of the wrong type or out of range either
  raise a ``TypeError``/``ValueError`` whose message names one of the given options, or
  reset to a valid first observation from which a step is valid.
"""

from __future__ import annotations

import os

import gymnasium as gym
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings

import nmpc_gym

ENV_IDS = nmpc_gym.ENV_IDS
MAX_EXAMPLES = int(os.environ.get("NMPC_GYM_HYPOTHESIS_EXAMPLES", "60"))
SETTINGS = settings(max_examples=MAX_EXAMPLES, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------ strategies
def _object_array(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    for i, x in enumerate(items):
        out[i] = x
    return out


SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=10**300, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e-320]),
    st.complex_numbers(),
    st.text(max_size=4),
    st.binary(max_size=4),
    st.just(object()),
)
DTYPES = st.one_of(
    hnp.boolean_dtypes(),
    hnp.integer_dtypes(),
    hnp.unsigned_integer_dtypes(),
    hnp.floating_dtypes(),
    hnp.complex_number_dtypes(),
    hnp.unicode_string_dtypes(max_len=3),
    hnp.byte_string_dtypes(max_len=3),
)


def arrays(shape=None) -> st.SearchStrategy:
    """numpy arrays of any dtype above (default elements: NaN, inf, huge values) and any
    small shape (or ``shape``), and object arrays of arbitrary scalars."""
    shapes = (hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)
              if shape is None else st.just(shape))
    n = None if shape is None else int(np.prod(shape))
    objects = st.lists(SCALARS, min_size=n or 0, max_size=n or 4).map(_object_array)
    if shape is not None:
        objects = objects.map(lambda a: a.reshape(shape))
    return st.one_of(hnp.arrays(DTYPES, shapes), objects)


def actions(nu: int) -> st.SearchStrategy:
    finite = st.floats(-1e6, 1e6)
    return st.one_of(
        # the right shape: valid float arrays (also out of [-1, 1]), and any dtype/value
        hnp.arrays(st.sampled_from([np.float32, np.float64]), (nu,),
                   elements=st.floats(-(2.0**100), 2.0**100, width=32)),
        hnp.arrays(st.sampled_from([np.float32, np.float64]), (nu,)),
        arrays((nu,)),
        # any shape
        arrays(),
        # Python containers and scalars
        st.lists(finite, min_size=nu, max_size=nu),
        st.tuples(*[SCALARS] * nu),
        st.lists(st.one_of(SCALARS, st.lists(finite, max_size=3)), max_size=4),
        SCALARS,
        st.dictionaries(st.text(max_size=3), finite, max_size=2),
    )


def _valid_action(action, nu: int) -> bool:
    """Whether ``action`` is a finite real array of shape (nu,) (the envs must step)."""
    try:
        a = np.asarray(action)
    except Exception:
        return False
    if a.dtype.kind not in "iuf" or a.shape != (nu,):
        return False
    return bool(np.all(np.isfinite(a.astype(np.float64))))


def _check_step(env, result) -> None:
    obs, reward, terminated, truncated, info = result
    space = env.observation_space
    assert isinstance(obs, np.ndarray) and obs.shape == space.shape
    assert obs.dtype == space.dtype == np.float32
    assert np.all(np.isfinite(obs)), obs
    assert isinstance(reward, float) and np.isfinite(reward)
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    assert isinstance(info, dict)


_ENVS: dict[str, gym.Env] = {}


def _env(env_id: str) -> gym.Env:
    """One wrapped env per id (the checker wrapper has seen a valid reset and step)."""
    if env_id not in _ENVS:
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        _ENVS[env_id] = env
    return _ENVS[env_id]


# ------------------------------------------------------------------ step
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_with_any_action(env_id):
    env = _env(env_id)
    nu = env.action_space.shape[0]
    env.reset(seed=1)

    @SETTINGS
    @given(action=actions(nu))
    def check(action):
        valid = _valid_action(action, nu)
        try:
            result = env.step(action)
        except (TypeError, ValueError) as exc:
            event(f"step: {type(exc).__name__}")
            assert not valid, f"a valid action {action!r} raised {exc!r}"
            assert "action" in str(exc), str(exc)
            return
        event("step: valid")
        assert valid, f"an invalid action {action!r} was accepted"
        _check_step(env, result)
        if result[2] or result[3]:
            env.reset(seed=2)

    check()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_extreme_valid_actions_keep_the_observation_finite(env_id):
    """Bang-bang, huge and tiny finite actions (clipped to [-1, 1]) step validly."""
    env = _env(env_id)
    nu = env.action_space.shape[0]
    env.reset(seed=3)
    extreme = st.sampled_from([-1e308, -1e30, -1.0, -1e-320, 0.0, 1e-320, 1.0, 1e30, 1e308])

    @SETTINGS
    @given(steps=st.lists(st.lists(extreme, min_size=nu, max_size=nu), min_size=1,
                          max_size=20))
    def check(steps):
        for a in steps:
            result = env.step(np.array(a))
            _check_step(env, result)
            if result[2] or result[3]:
                env.reset(seed=4)

    check()


# ------------------------------------------------------------------ reset options
def _references() -> dict[str, object]:
    from nmpc_gym.plants.arm.reference import ArmPath
    from nmpc_gym.plants.crane.reference import CraneMove
    from nmpc_gym.plants.mobile_robot.reference import ReferenceRobot

    return {"arm": ArmPath(), "crane": CraneMove(None, (0.12, -0.35), (0.17, -0.2), 2.0, 0.1),
            "mobile_robot": ReferenceRobot()}


def option_values(env) -> st.SearchStrategy:
    """Values for any reset option: wrong types, out-of-range values and near-valid ones,
    so that some resets succeed."""
    base = env.unwrapped
    nx, nu = base.plant_spec.nx, base.plant_spec.nu
    scale = float(np.max(np.abs(base.u_high)))
    small = st.floats(-0.1 * scale, 0.1 * scale)
    refs = list(_references().values())
    return st.one_of(
        SCALARS,
        arrays(),
        st.lists(st.floats(), max_size=7),
        # states near the first state of a default reset, and anywhere
        st.lists(st.floats(-0.05, 0.05), min_size=nx, max_size=nx).map(
            lambda d: (base.model.rest_state((0.12, -0.35)) if base.plant == "crane"
                       else np.zeros(nx)) + np.array(d + [0.0] * (nx - len(d)))[:nx]),
        st.lists(st.floats(-10, 10), min_size=nx, max_size=nx),
        # disturbances: valid dicts, wrong keys, wrong sizes and values
        st.dictionaries(st.sampled_from(["offset", "slope"]),
                        st.lists(small, min_size=nu, max_size=nu), max_size=2),
        st.dictionaries(st.sampled_from(["offset", "slope", "gain"]) | st.text(max_size=3),
                        st.one_of(SCALARS, st.lists(st.floats(), max_size=3), arrays()),
                        max_size=3),
        # references of every plant (the right one and the wrong ones)
        st.sampled_from(refs),
        # crane: load positions and timings, in and out of range
        st.tuples(st.floats(0.05, 0.25), st.floats(-0.5, 0.05)),
        st.floats(0.0, 400.0),
        st.floats(1e-4, 5.0),
    )


def reset_options(env) -> st.SearchStrategy:
    base = env.unwrapped
    known = ("state", "reference", "disturbance") + tuple(base.extra_reset_options)
    keys = st.one_of(st.sampled_from(known + ("start", "goal", "transfer_time",
                                              "move_start", "seed", "State")),
                     st.text(min_size=2, max_size=8))
    return st.dictionaries(keys, option_values(env), max_size=3)


def _names_an_option(msg: str, options: dict) -> bool:
    return any(k in msg or repr(k) in msg for k in options)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_with_any_options(env_id):
    env = _env(env_id)
    base = env.unwrapped

    @SETTINGS
    @given(options=reset_options(env))
    def check(options):
        try:
            obs, info = env.reset(seed=5, options=options)
        except (TypeError, ValueError) as exc:
            event(f"reset: {type(exc).__name__}")
            assert options, f"reset without options raised {exc!r}"
            assert _names_an_option(str(exc), options), (str(exc), options)
            env.reset(seed=5)  # the env recovers
            return
        event("reset: success" + (" with options" if options else ""))
        space = env.observation_space
        assert obs.shape == space.shape and obs.dtype == np.float32
        assert np.all(np.isfinite(obs)), obs
        assert isinstance(info, dict) and np.all(np.isfinite(info["state"]))
        _check_step(env, env.step(np.zeros(base.action_space.shape, dtype=np.float32)))

    check()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_options_that_are_not_a_dict(env_id):
    env = _env(env_id)

    @SETTINGS
    @given(options=st.one_of(SCALARS.filter(lambda x: x is not None), arrays(),
                             st.lists(st.text(max_size=3), max_size=3)))
    def check(options):
        with pytest.raises(TypeError, match="reset options must be a dict or None"):
            env.reset(seed=0, options=options)

    check()


#: Reset options the common checks of ``TrackingEnv`` once did not turn into a clear error,
#: found by :func:`test_reset_with_any_options` (regression tests).
KNOWN_GAPS = [
    # np.asarray(state, dtype=float64) raises OverflowError (not caught)
    pytest.param("nmpc_gym/Arm-v0", {"state": [10**400, 0, 0, 0]}, id="state-huge-int"),
    # complex parts are discarded with a ComplexWarning: the state is accepted
    pytest.param("nmpc_gym/MobileRobot-v0", {"state": np.array([1 + 1j, 0, 0])},
                 id="state-complex"),
    # the conversion error does not name the option
    pytest.param("nmpc_gym/MobileRobot-v0", {"disturbance": {"offset": "ab"}},
                 id="disturbance-string"),
    pytest.param("nmpc_gym/MobileRobot-v0",
                 {"disturbance": {"slope": np.array([1j, None], dtype=object)}},
                 id="disturbance-objects"),
    # the admissibility check of the initial state divides by zero (L1 = 0)
    pytest.param("nmpc_gym/Crane-v0",
                 {"state": [8.5e-296, -3.06087414483616, 1e-05, 0.045, 4.007953656131271,
                            -6.835885187663129]}, id="crane-state-singular"),
]


@pytest.mark.parametrize(("env_id", "options"), KNOWN_GAPS)
def test_known_gaps_of_the_common_reset_checks(env_id, options):
    env = gym.make(env_id).unwrapped
    with pytest.raises((TypeError, ValueError)) as err:
        env.reset(seed=0, options=options)
    assert _names_an_option(str(err.value), options), str(err.value)

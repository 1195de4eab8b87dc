"""Every shipped policy's ``predict`` on observations of the right shape.

* A finite observation never raises: the action is finite and inside the action space,
  and where the policy's own law could not be evaluated (a crane measurement or preview
  without a rope geometry, overflow, a failed solve) ``last_fallback`` says why.
* A non-finite observation raises a ``ValueError`` that names the entries that are not
  finite; an observation of another shape raises a ``ValueError`` too.
* After any of these, an episode started with ``episode_start=True`` runs exactly as it
  does with a fresh policy (the truth the property test compares with).
"""

from __future__ import annotations

import os
from collections.abc import Callable

import gymnasium as gym
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

import nmpc_gym  # noqa: F401
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.estimator_settings import adaptive_settings
from nmpc_gym.plants.arm.baseline import ComputedTorquePD
from nmpc_gym.plants.crane.baseline import FlatnessFeedforward
from nmpc_gym.plants.mobile_robot.baseline import ReferenceFeedforward

ENVS = {"arm": "nmpc_gym/Arm-v0", "crane": "nmpc_gym/Crane-v0",
        "mobile_robot": "nmpc_gym/MobileRobot-v0"}
MAX_EXAMPLES = int(os.environ.get("NMPC_GYM_HYPOTHESIS_EXAMPLES", "20"))
SETTINGS = settings(max_examples=MAX_EXAMPLES, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))
#: normal samples run after the bad inputs (and by a fresh policy, the truth)
NORMAL_STEPS = 15


def _neuro_fuzzy_nmpc(env):
    from nmpc_gym.models.friction_files import load_shipped_neuro_fuzzy_friction

    return NMPCPolicy.for_env(env, friction=load_shipped_neuro_fuzzy_friction(0.05))


#: (plant, name) -> factory(env) of every shipped policy
POLICIES: dict[tuple[str, str], Callable] = {}
for _plant in ENVS:
    POLICIES[_plant, "nmpc"] = NMPCPolicy.for_env
    POLICIES[_plant, "nmpc-cg"] = lambda env: NMPCPolicy.for_env(env, method="cg")
    POLICIES[_plant, "nmpc-adaptive"] = (
        lambda env, _p=_plant: NMPCPolicy.for_env(env, estimator=adaptive_settings(_p)))
POLICIES["arm", "nmpc-neuro-fuzzy"] = _neuro_fuzzy_nmpc
POLICIES["arm", "computed-torque-pd"] = ComputedTorquePD.for_env
POLICIES["crane", "flatness-pd"] = FlatnessFeedforward.for_env
POLICIES["crane", "flatness-open-loop"] = FlatnessFeedforward.open_loop
POLICIES["mobile_robot", "kanayama"] = ReferenceFeedforward.for_env
POLICIES["mobile_robot", "reference-feedforward"] = (
    lambda env: ReferenceFeedforward.for_env(env, feedback=False))

#: the default run's subset: the crane's policies (where the crashes were) and every
#: baseline; the arm's and the robot's NMPC variants are slow
FAST = {key for key in POLICIES if key[0] == "crane" or not key[1].startswith("nmpc")}
POLICY_PARAMS = [pytest.param(key, id=f"{key[0]}-{key[1]}",
                              marks=() if key in FAST else pytest.mark.slow)
                 for key in POLICIES]
CRANE_POLICIES = [key for key in POLICIES if key[0] == "crane"]


def _make(key):
    env = gym.make(ENVS[key[0]])
    return env, POLICIES[key](env)


def _check_action(env, action):
    action = np.asarray(action)
    assert action.shape == env.action_space.shape
    assert np.all(np.isfinite(action)), action
    assert env.action_space.contains(action.astype(env.action_space.dtype)), action


def _normal_episode(env, policy, seed: int = 0) -> np.ndarray:
    """The tracking errors of ``NORMAL_STEPS`` samples from ``env.reset(seed=seed)``."""
    obs, _ = env.reset(seed=seed)
    errors, start = [], True
    for _ in range(NORMAL_STEPS):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        _check_action(env, action)
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(np.asarray(info["tracking_error"], dtype=np.float64))
        if terminated or truncated:
            break
    return np.array(errors)


def _real_observations(env, n: int = 3) -> list[np.ndarray]:
    """``n`` observations of an episode (float64: the bad ones derived from them may hold
    any float)."""
    obs, _ = env.reset(seed=1)
    out = [obs.astype(np.float64)]
    for _ in range(n - 1):
        obs, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        out.append(obs.astype(np.float64))
    return out


def _zero_preview(env, obs: np.ndarray) -> np.ndarray:
    out = obs.copy()
    out[env.unwrapped.preview_slice] = 0.0
    return out


# ------------------------------------------------------------------ regression (item 1)
def _bad_crane_inputs(env, obs):
    sl = env.unwrapped.measurement_slice
    zero_meas = obs.copy()
    zero_meas[sl] = 0.0
    return {
        "zeros": np.zeros_like(obs),
        "+1e30": np.full_like(obs, 1e30),
        "-1e30": np.full_like(obs, -1e30),
        "int-cast": obs.astype(np.int64),
        "zero-preview": _zero_preview(env, obs),
        "zero-measurement": zero_meas,
    }


@pytest.mark.parametrize("key", CRANE_POLICIES, ids=lambda k: k[1])
@pytest.mark.parametrize("what", ["zeros", "+1e30", "-1e30", "int-cast", "zero-preview",
                                  "zero-measurement"])
@pytest.mark.parametrize("start", [True, False], ids=["at-start", "mid-episode"])
def test_crane_policy_does_not_raise_on_a_finite_observation(key, what, start):
    env, policy = _make(key)
    real = _real_observations(env)
    if not start:
        for k, obs in enumerate(real):
            policy.predict(obs, episode_start=np.array([k == 0]))
    bad = _bad_crane_inputs(env, real[-1])[what]
    action, _ = policy.predict(bad, episode_start=np.array([start]))
    _check_action(env, action)
    assert len(policy.last_fallback) == 1
    reason = policy.last_fallback[0]
    assert reason is None or (isinstance(reason, str) and reason)
    if what == "zeros":  # no rope geometry anywhere: the policy's law cannot give an input
        assert reason is not None
    # and a batch of two, one env good and one bad, gives the good one its own action
    both, _ = policy.predict(np.stack([real[0], bad]), episode_start=np.array([True, True]))
    alone, _ = POLICIES[key](env).predict(real[0], episode_start=np.array([True]))
    np.testing.assert_array_equal(both[0], alone)
    _check_action(env, both[1])


def test_crane_zero_preview_for_one_step_keeps_the_previous_plan():
    """A zero preview mid-episode (no geometry for the feedforward) gives the shifted
    previous plan, and the next good observation is controlled as usual."""
    env, policy = _make(("crane", "nmpc"))
    real = _real_observations(env, 4)
    for k, obs in enumerate(real[:3]):
        policy.predict(obs, episode_start=np.array([k == 0]))
    plan = policy._memory[0]["U"].copy()
    action, _ = policy.predict(_zero_preview(env, real[3]))
    assert policy.last_stats[0]["status"] == "failed"
    assert policy.last_fallback[0] is not None
    lo, hi = env.unwrapped.u_low, env.unwrapped.u_high
    np.testing.assert_allclose(action, 2 * (plan[1] - lo) / (hi - lo) - 1, rtol=0, atol=1e-6)
    policy.predict(real[3])
    assert policy.last_fallback[0] is None


def test_crane_feedforward_is_nan_without_a_rope_geometry():
    from nmpc_gym.plants.crane.feedforward import crane_feedforward
    from nmpc_gym.plants.crane.model import CraneParams

    env = gym.make(ENVS["crane"])
    cols = env.unwrapped.reference_columns
    rows = np.zeros((3, len(cols)))
    rows[1] = env.reset(seed=0)[0][env.unwrapped.preview_slice].reshape(
        env.unwrapped.preview_shape)[0]
    u = crane_feedforward(CraneParams(), rows, cols)
    assert np.all(np.isnan(u[[0, 2]]))
    np.testing.assert_array_equal(u[1], crane_feedforward(CraneParams(), rows[1:2], cols)[0])
    assert np.all(np.isfinite(u[1]))


# ------------------------------------------------------------------ non-finite (item 11)
@pytest.mark.parametrize("key", POLICY_PARAMS)
def test_non_finite_observation_raises_naming_the_entries(key):
    env, policy = _make(key)
    obs = _real_observations(env, 1)[0]
    bad = obs.copy()
    bad[1] = np.nan
    bad[-1] = np.inf
    with pytest.raises(ValueError, match="not finite") as err:
        policy.predict(bad, episode_start=np.array([True]))
    msg = str(err.value)
    assert "[1]" in msg or " 1" in msg
    assert str(obs.shape[0] - 1) in msg
    with pytest.raises(ValueError, match="not finite"):
        policy.predict(np.stack([obs, bad]), episode_start=np.array([True, True]))
    with pytest.raises(ValueError, match="shape"):
        policy.predict(obs[:-1], episode_start=np.array([True]))
    # the policy still works
    action, _ = policy.predict(obs, episode_start=np.array([True]))
    _check_action(env, action)


# ------------------------------------------------------------------ property test
def _bad_observations(env, real: list[np.ndarray]):
    """Finite observations of the right shape: arbitrary floats (huge ones included),
    zeros, +-1e30, int casts of real observations, real ones with a zero preview or
    with entries replaced by arbitrary floats."""
    dim = real[0].shape[0]
    finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
    anything = hnp.arrays(np.float64, dim, elements=finite)
    real_obs = st.sampled_from(real)

    def patched(args):
        obs, idx, vals = args
        out = obs.copy()
        out[idx] = vals
        return out

    patch = st.tuples(real_obs, st.lists(st.integers(0, dim - 1), min_size=1, max_size=6),
                      finite).map(patched)
    return st.one_of(
        st.just(np.zeros(dim)), st.just(np.full(dim, 1e30)), st.just(np.full(dim, -1e30)),
        real_obs.map(lambda o: o.astype(np.int64)),
        real_obs.map(lambda o: _zero_preview(env, o)),
        anything, patch,
    )


@pytest.mark.parametrize("key", POLICY_PARAMS)
def test_any_finite_observation_gives_a_bounded_action_and_no_lasting_harm(key):
    env, policy = _make(key)
    real = _real_observations(env)
    examples = []

    @SETTINGS
    @given(bad=_bad_observations(env, real), at_start=st.booleans(),
           batch=st.integers(1, 2))
    def feed(bad, at_start, batch):
        examples.append(bad)
        if not at_start:  # mid-episode: some good samples first
            policy.predict(np.stack([real[0]] * batch), episode_start=np.ones(batch, bool))
            policy.predict(np.stack([real[1]] * batch))
        action, _ = policy.predict(np.stack([bad] * batch),
                                   episode_start=np.full(batch, at_start))
        assert action.shape == (batch,) + env.action_space.shape
        for a in action:
            _check_action(env, a)
        assert len(policy.last_fallback) == batch
        action, _ = policy.predict(np.stack([real[2]] * batch))  # and on, mid-episode
        for a in action:
            _check_action(env, a)

    feed()
    assert len(examples) >= MAX_EXAMPLES
    # a new episode runs exactly as with a fresh policy
    after = _normal_episode(env, policy)
    env_fresh, fresh = _make(key)
    truth = _normal_episode(env_fresh, fresh)
    np.testing.assert_allclose(after, truth, rtol=1e-9, atol=1e-12)

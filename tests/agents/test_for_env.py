"""``for_env`` on vector envs and wrapped envs: vector envs and pass-through wrappers give
the single env's policy, wrappers that change observations or actions are refused."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import (
    ClipAction,
    FlattenObservation,
    FrameStackObservation,
    NormalizeObservation,
    NormalizeReward,
    RecordEpisodeStatistics,
    RescaleAction,
    TransformObservation,
)
from gymnasium.wrappers import vector as vector_wrappers
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    SubprocVecEnv,
    VecFrameStack,
    VecMonitor,
    VecNormalize,
)

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.baselines import baseline_for
from nmpc_gym.agents.layout import EnvLayout

ROBOT = "nmpc_gym/MobileRobot-v0"
SEED = 5
N_ENVS = 2
FACTORIES = {"nmpc": NMPCPolicy.for_env, "kanayama": baseline_for("mobile_robot")[1]}


class _SB3:
    """A stable-baselines3 VecEnv behind the reset/step calls of a Gymnasium vector env."""

    def __init__(self, venv):
        self.venv = venv

    def reset(self, seed):
        self.venv.seed(seed)  # sub-env i is reset with seed + i, as Gymnasium does
        return self.venv.reset(), None

    def step(self, actions):
        obs, _, dones, _ = self.venv.step(actions)
        return obs, dones


class _Gym:
    def __init__(self, envs):
        self.venv = envs

    def reset(self, seed):
        return self.venv.reset(seed=seed)

    def step(self, actions):
        obs, _, terminated, truncated, _ = self.venv.step(actions)
        return obs, terminated | truncated


VECTORS = {
    "DummyVecEnv": lambda: _SB3(make_vec_env(ROBOT, n_envs=N_ENVS)),
    "SyncVectorEnv": lambda: _Gym(gym.make_vec(ROBOT, N_ENVS, vectorization_mode="sync")),
    "TrackingVectorEnv": lambda: _Gym(gym.make_vec(
        ROBOT, N_ENVS, vectorization_mode="vector_entry_point", threads=1)),
}


@pytest.mark.parametrize("factory", FACTORIES.values(), ids=FACTORIES.keys())
@pytest.mark.parametrize("vector", VECTORS.values(), ids=VECTORS.keys())
def test_a_vector_env_gives_the_actions_of_single_env_policies(vector, factory):
    """The policy built from a vector env, run on it, gives row by row the actions of
    policies built from single envs run on their own envs, each reset with the seed of its
    sub-env (``seed + i``)."""
    venv = vector()
    batched = factory(venv.venv)
    singles = [gym.make(ROBOT) for _ in range(N_ENVS)]
    policies = [factory(env) for env in singles]
    obs, _ = venv.reset(SEED)
    own = [env.reset(seed=SEED + i)[0] for i, env in enumerate(singles)]
    starts = np.ones(N_ENVS, dtype=bool)
    for _ in range(3):
        np.testing.assert_array_equal(obs, np.stack(own))
        actions, _ = batched.predict(obs, episode_start=starts)
        for i, (env, policy) in enumerate(zip(singles, policies)):
            action, _ = policy.predict(own[i], episode_start=starts[i:i + 1])
            np.testing.assert_array_equal(actions[i], action)
            own[i] = env.step(action)[0]
        obs, starts = venv.step(actions)
        assert not starts.any()
    venv.venv.close()


def _raw_layout() -> EnvLayout:
    return EnvLayout.from_env(gym.make(ROBOT).unwrapped)


class _Tagged(gym.Wrapper):
    """A user's wrapper that touches neither observations nor actions."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, dict(info, tagged=True)


class _Widened(gym.Wrapper):
    """A user's wrapper that declares another observation space."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, env.observation_space.shape)


PASS_THROUGH = {
    "make": lambda: gym.make(ROBOT),  # TimeLimit, OrderEnforcing, PassiveEnvChecker
    "stats+monitor": lambda: RecordEpisodeStatistics(Monitor(gym.make(ROBOT))),
    "clip-action": lambda: ClipAction(gym.make(ROBOT)),
    "normalize-reward": lambda: NormalizeReward(gym.make(ROBOT)),
    "user-wrapper": lambda: _Tagged(gym.make(ROBOT)),
    "VecMonitor": lambda: VecMonitor(DummyVecEnv([lambda: gym.make(ROBOT)] * 2)),
    "VecNormalize-reward-only": lambda: VecNormalize(make_vec_env(ROBOT, n_envs=1),
                                                     norm_obs=False),
    "vector-stats+clip": lambda: vector_wrappers.ClipAction(
        vector_wrappers.RecordEpisodeStatistics(gym.make_vec(ROBOT, 2))),
}


@pytest.mark.parametrize("make", PASS_THROUGH.values(), ids=PASS_THROUGH.keys())
def test_pass_through_wrappers_are_accepted(make):
    env = make()
    assert EnvLayout.from_env(env) == _raw_layout()
    assert FACTORIES["kanayama"](env).layout == _raw_layout()


def _rescaled():
    return RescaleAction(gym.make(ROBOT), np.float32(-2), np.float32(2))


def _vec_robot(**kwargs):
    return make_vec_env(ROBOT, n_envs=1, **kwargs)


REFUSED = [  # (the wrapper the message names, the env)
    ("NormalizeObservation", lambda: NormalizeObservation(gym.make(ROBOT))),
    ("RescaleAction", lambda: _rescaled()),
    ("FrameStackObservation", lambda: FrameStackObservation(gym.make(ROBOT), 4)),
    ("TransformObservation", lambda: TransformObservation(
        gym.make(ROBOT), lambda o: 2 * o, gym.make(ROBOT).observation_space)),
    ("FlattenObservation", lambda: FlattenObservation(gym.make(ROBOT))),
    ("_Widened", lambda: _Widened(gym.make(ROBOT))),
    ("ClipAction", lambda: ClipAction(_rescaled())),
    ("VecNormalize", lambda: VecNormalize(_vec_robot())),
    ("VecFrameStack", lambda: VecFrameStack(_vec_robot(), 4)),
    ("NormalizeObservation (sub-env 0)", lambda: _vec_robot(wrapper_class=NormalizeObservation)),
    ("NormalizeObservation", lambda: vector_wrappers.NormalizeObservation(
        gym.make_vec(ROBOT, 2, vectorization_mode="sync"))),
]
REFUSED_IDS = [f"{name}-{i}" for i, (name, _) in enumerate(REFUSED)]


@pytest.mark.parametrize("factory", FACTORIES.values(), ids=FACTORIES.keys())
@pytest.mark.parametrize("name, make", REFUSED, ids=REFUSED_IDS)
def test_wrappers_that_change_observations_or_actions_are_refused(name, make, factory):
    with pytest.raises(ValueError, match=rf"^{re.escape(name)} changes .* after building the"):
        factory(make())


def test_sub_envs_must_share_one_layout():
    venv = DummyVecEnv([lambda: gym.make(ROBOT), lambda: gym.make(ROBOT, action="residual")])
    with pytest.raises(ValueError, match="sub-env 1 differs from sub-env 0 in action_mode"):
        EnvLayout.from_env(venv)
    assert EnvLayout.from_env(DummyVecEnv([lambda: gym.make(ROBOT)] * 2)) == _raw_layout()


REMOTE = {
    "SubprocVecEnv": lambda wrapper=None: make_vec_env(
        ROBOT, n_envs=2, vec_env_cls=SubprocVecEnv, wrapper_class=wrapper,
        vec_env_kwargs={"start_method": "fork"}),
    "AsyncVectorEnv": lambda wrapper=None: gym.vector.AsyncVectorEnv(
        [lambda: (wrapper or (lambda e: e))(gym.make(ROBOT))] * 2, context="fork"),
}


@pytest.mark.parametrize("make", REMOTE.values(), ids=REMOTE.keys())
def test_sub_envs_of_other_processes_are_read_through_get_attr(make):
    venv = make()
    try:
        assert EnvLayout.from_env(venv) == _raw_layout()
    finally:
        venv.close()
    venv = make(NormalizeObservation)
    try:
        with pytest.raises(ValueError, match=r"^NormalizeObservation \(sub-env 0\)"):
            NMPCPolicy.for_env(venv)
    finally:
        venv.close()


def test_a_remote_non_tracking_env_is_refused_and_stays_usable():
    venv = gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="async",
                        vector_kwargs={"context": "fork"})
    try:
        with pytest.raises(TypeError, match="sub-env 0 of the AsyncVectorEnv is not an nmpc_gym"):
            EnvLayout.from_env(venv)
        assert venv.get_attr("dt") == (0.05, 0.05)  # its workers did not end
    finally:
        venv.close()

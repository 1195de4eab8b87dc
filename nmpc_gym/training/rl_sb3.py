"""The stable-baselines3 side of ``nmpc-gym train`` (:mod:`nmpc_gym.training.rl`): the env
factory (monitored envs without their diagnostics, in a ``DummyVecEnv``), the agent from
its hyperparameters and the periodic evaluation callback (the learning curve)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym

try:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"nmpc_gym.training.rl_sb3 needs the rl extra: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

from nmpc_gym.training.rl_hyperparams import ALGOS, ExperimentManager, _quiet

__all__ = ["DropInfo", "PeriodicEval", "make_agent", "make_env", "make_vec_env"]


class DropInfo(gym.Wrapper):
    """Hands an empty ``info`` on: training reads none of the env's diagnostics (state,
    reference, per-sample arrays with ``control_steps > 1``, ...), and SB3's
    ``DummyVecEnv`` deep-copies every info dict in every step (on the robot and the arm
    that copy cost a third of the env's step time). Observations, rewards, terminations
    and truncations are untouched; ``Monitor`` (outside this wrapper) still adds its
    ``episode`` record."""

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, _ = self.env.step(action)
        return obs, reward, terminated, truncated, {}

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        obs, _ = self.env.reset(**kwargs)
        return obs, {}


def make_env(env_id: str, seed: int, monitor_file: Path | None = None,
             append: bool = False, wrapper: Callable[[gym.Env], gym.Env] | None = None,
             **env_kwargs: Any) -> Callable[[], gym.Env]:
    """A thunk building one (monitored) env, wrapped by ``wrapper`` (rl_zoo3's
    ``env_wrapper``) over the monitor as rl_zoo3 wraps it; the vec env seeds its first
    reset."""

    def thunk() -> gym.Env:
        env = DropInfo(gym.make(env_id, **env_kwargs))
        env = Monitor(env, None if monitor_file is None else str(monitor_file),
                      override_existing=not append)
        if wrapper is not None:
            env = wrapper(env)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vec_env(env_id: str, n_envs: int, seed: int, monitor_dir: Path | None,
                 append: bool = False, wrapper: Callable[[gym.Env], gym.Env] | None = None,
                 **env_kwargs: Any) -> VecEnv:
    """``n_envs`` envs in a ``DummyVecEnv`` (env ``i`` seeded with ``seed + i``; monitor
    files ``<monitor_dir>/<i>.monitor.csv`` as rl_zoo3 names them; ``wrapper``: see
    :func:`make_env`)."""
    thunks = [
        make_env(env_id, seed + i, None if monitor_dir is None else monitor_dir / str(i),
                 append, wrapper, **env_kwargs)
        for i in range(n_envs)
    ]
    venv = DummyVecEnv(thunks)
    venv.seed(seed)
    return venv


def _env_modes(venv: VecEnv) -> dict[str, Any]:
    """The env's observation, action and control modes (where it has them)."""
    env = venv.envs[0].unwrapped if hasattr(venv, "envs") else None
    out: dict[str, Any] = {}
    for attr in ("observation_mode", "action_mode", "control_steps"):
        value = getattr(env, attr, None)
        if value is not None:
            out[attr] = value.item() if hasattr(value, "item") else value
    return out


# ---------------------------------------------------------------------------- agent
def make_agent(algo: str, venv: VecEnv, hyperparams: dict[str, Any], seed: int,
               device: str = "cpu", tensorboard_log: str | None = None) -> BaseAlgorithm:
    """The agent of ``algo`` with the constructor arguments of ``hyperparams``
    (:attr:`Hyperparams.kwargs`); ``noise_type``/``noise_std`` become its action noise
    for the env's action space, by rl_zoo3's ``_preprocess_action_noise``."""
    # a deep copy: SB3 adds keys to the policy_kwargs dict it is given
    kwargs = copy.deepcopy(hyperparams)
    if kwargs.get("noise_type") is not None:
        kwargs = _quiet(ExperimentManager._preprocess_action_noise,
                        SimpleNamespace(n_actions=0), kwargs, {}, venv)
    policy = kwargs.pop("policy", "MlpPolicy")
    return ALGOS[algo](policy, venv, seed=seed, device=device, tensorboard_log=tensorboard_log,
                       verbose=0, **kwargs)


# ---------------------------------------------------------------------------- callbacks
class PeriodicEval(EvalCallback):
    """SB3's ``EvalCallback`` (same ``evaluations.npz``), evaluating between collections
    once ``num_timesteps`` reaches each multiple of ``every``, and at the end of training;
    every evaluation replays the same episodes (the eval env is reseeded)."""

    def __init__(self, eval_env: VecEnv, every: int, eval_seed: int, **kwargs: Any) -> None:
        super().__init__(eval_env, eval_freq=1, **kwargs)
        self.every = every
        self.eval_seed = eval_seed
        self._next = every

    def _init_callback(self) -> None:
        super()._init_callback()
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def evaluate(self) -> bool:
        """One evaluation now (SB3's, recorded at the current ``num_timesteps``)."""
        self.num_timesteps = self.model.num_timesteps  # not updated between collections
        self.eval_env.seed(self.eval_seed)
        self.eval_freq, self.n_calls = 1, 1
        return super()._on_step()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next:
            self.evaluate()
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_training_end(self) -> None:
        done = self.model.num_timesteps
        if not self.evaluations_timesteps or self.evaluations_timesteps[-1] < done:
            self.evaluate()

"""RL on top of the NMPC: a learned residual over NMPC + adaptive EKF.

:class:`NMPCResidualWrapper` turns a tracking env into the env of a residual agent: each
step its own :class:`~nmpc_gym.agents.nmpc.NMPCPolicy` (NMPC + adaptive EKF by default)
computes the NMPC's action on the current observation, and the agent's action, a residual
``rho`` in [-1, 1] per input, changes what happens with it:

- mode ``"action"``: the plant gets ``clip(a_nmpc + scale * rho, -1, 1)`` (a residual
  added after the solve, clipped where the input saturates), and the NMPC's EKF is told
  that input (:meth:`NMPCPolicy.set_applied_action
  <nmpc_gym.agents.nmpc.NMPCPolicy.set_applied_action>`): without it the EKF's
  disturbance estimate absorbs the residual and the NMPC cancels it;
- mode ``"ocp"``: the residual, in input units ``r = scale * rho * (u_high - u_low) / 2``
  [N*m for the arm], enters the next solve's optimal control problem as a known input
  disturbance over the horizon (the NMPC plans with ``d_hat + r`` and keeps its input
  limits, :meth:`NMPCPolicy.set_known_disturbance
  <nmpc_gym.agents.nmpc.NMPCPolicy.set_known_disturbance>`); the plant gets the NMPC's own
  first input, and the EKF keeps estimating ``d`` from that input without ``r`` (``r``
  is a learned correction of the prediction model: an EKF that predicted with ``u + r``
  would converge to ``d - r`` and cancel it). The residual chosen at step ``k`` acts from
  the solve of step ``k + 1`` on (that solve is the one the agent sees next).

The agent observes the env's observation with the NMPC's action (in [-1, 1], float32)
appended, so it sees what the NMPC will do. ``info`` carries ``nmpc_action`` (the
NMPC's action for the returned observation), ``nmpc_stats`` (its solve statistics, the
solve's wall time left out so that the same seed and actions give the same info), and
after a step ``residual`` and ``applied_action`` (what the plant got).

:class:`NMPCResidualPolicy` is the trained pair for the plain env: an NMPCPolicy and the
SB3 model (with its ``VecNormalize`` statistics, loaded through the agent store), with
``predict(obs, state, episode_start, deterministic)`` on batches of env rows (one NMPC
memory per row), doing per row exactly what the wrapper does around the agent, so the
evaluation (which calls ``predict`` on the plain env's observations) runs it as it ran in
training. :meth:`NMPCResidualPolicy.from_run` builds it from a run of the store (the
wrapper's mode, scale and estimator are read from the run's ``config.yml``).

Training uses rl_zoo3's ``env_wrapper`` hyperparameter, set by the store's variants
``nmpc-residual`` (mode ``"action"``) and ``nmpc-residual-ocp`` (mode ``"ocp"``, the shipped
one: ``nmpc-gym train --algo ppo --variant nmpc-residual-ocp --hyperparams
train/hyperparams/ppo_nmpc_residual.yml ...``), so a run is in rl_zoo3's layout and
``rl_zoo3.enjoy`` rebuilds the same env stack.
"""

from __future__ import annotations

import math
from numbers import Real
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.agents.estimation import EstimatorSettings
from nmpc_gym.agents.nmpc import NMPCPolicy

__all__ = [
    "ESTIMATORS",
    "MODES",
    "WRAPPER",
    "NMPCResidualPolicy",
    "NMPCResidualWrapper",
    "residual_settings",
]

#: How the residual acts (see the module docstring).
MODES = ("action", "ocp")
#: The NMPC's estimator by name: the adaptive EKF (parameters and noise, the
#: ``nmpc-adaptive`` policy) or the plant's plain EKF (``nmpc``).
ESTIMATORS = ("adaptive", "plain")
#: The wrapper's import path, as rl_zoo3's ``env_wrapper`` hyperparameter names it.
WRAPPER = "nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper"


# ---------------------------------------------------------------------------- checks
def _check_mode(mode: object) -> str:
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)} (how the residual acts: on the "
                         f"applied action, or as a known disturbance in the NMPC's problem), "
                         f"got {mode!r}")
    return mode


def _check_scale(scale: object) -> float:
    if isinstance(scale, bool) or not isinstance(scale, Real):
        raise TypeError(f"scale must be a number (the residual's reach as a fraction of each "
                        f"input's half range), got {type(scale).__name__} {scale!r}")
    value = float(scale)
    if not math.isfinite(value) or not 0.0 < value <= 1.0:
        raise ValueError(f"scale must be in (0, 1] (the residual's reach as a fraction of "
                         f"each input's half range), got {scale!r}")
    return value


def _estimator_settings(env: gym.Env, estimator: object) -> EstimatorSettings | None:
    """The NMPC's :class:`EstimatorSettings` for ``estimator`` (a name of
    :data:`ESTIMATORS` or settings); ``None``: the plant's plain EKF."""
    if isinstance(estimator, EstimatorSettings):
        return estimator
    if not isinstance(estimator, str) or estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {list(ESTIMATORS)} or EstimatorSettings, "
                         f"got {estimator!r}")
    if estimator == "plain":
        return None
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.plants.registry import plant_info

    spec = env.unwrapped.plant_spec
    tuning = plant_info(spec).tuning
    if tuning is None or tuning.adaptive is None:
        raise ValueError(f"estimator='adaptive' needs the plant's adaptive estimator (the "
                         f"adaptive of its tuning); the plant {spec.name!r} declares none: "
                         f"use estimator='plain'")
    return adaptive_settings(spec, parameters=True, noise=True)


def _check_nmpc(nmpc: object) -> NMPCPolicy:
    if not isinstance(nmpc, NMPCPolicy):
        raise TypeError(f"nmpc must be an NMPCPolicy, got {type(nmpc).__name__}")
    return nmpc


class _Residual:
    """The arithmetic both the wrapper and the policy use (so they agree bit for bit):
    the applied action and the known disturbance of one row, and what the NMPC is told."""

    def __init__(self, nmpc: NMPCPolicy, mode: str, scale: float) -> None:
        self.nmpc = nmpc
        self.mode = mode
        self.scale = scale
        self.nu = int(nmpc.spec.nu)
        #: half of each input's range [plant units]
        self.half = 0.5 * (nmpc.layout.u_high - nmpc.layout.u_low)

    def residual(self, action: object) -> np.ndarray:
        """The residual of ``action``: ``nu`` finite numbers, clipped to [-1, 1]."""
        rho = np.asarray(action, dtype=np.float64)
        if rho.shape != (self.nu,) or not np.isfinite(rho).all():
            raise ValueError(f"the residual must be {self.nu} finite numbers in [-1, 1], got "
                             f"{action!r}")
        return np.clip(rho, -1.0, 1.0)

    def apply(self, a_nmpc: np.ndarray, rho: np.ndarray, i: int) -> np.ndarray:
        """The action the plant gets for row ``i`` (float32, in [-1, 1]); tells row
        ``i``'s NMPC what it needs for its next call."""
        if self.mode == "action":
            applied = np.clip(a_nmpc.astype(np.float64) + self.scale * rho, -1.0, 1.0)
            applied = applied.astype(np.float32)
            if np.any(applied != a_nmpc):  # (else the NMPC's own input stands, as without
                # a residual: the same numbers as the NMPC alone)
                self.nmpc.set_applied_action(applied.astype(np.float64), i)
            return applied
        self.nmpc.set_known_disturbance(self.scale * rho * self.half, i)
        return np.asarray(a_nmpc, dtype=np.float32).copy()


def _augment(obs: np.ndarray, a_nmpc: np.ndarray) -> np.ndarray:
    """The agent's observation: ``obs`` with the NMPC's action appended (float32; rows of
    a batch alike)."""
    return np.concatenate([np.asarray(obs, dtype=np.float32),
                           np.asarray(a_nmpc, dtype=np.float32)], axis=-1)


# ---------------------------------------------------------------------------- the wrapper
class NMPCResidualWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The env of a residual agent over NMPC + EKF (see the module docstring).

    :param env: a tracking env (wrapped or not, with its plain observations and actions:
        :meth:`NMPCPolicy.for_env <nmpc_gym.agents.nmpc.NMPCPolicy.for_env>` reads its
        layout).
    :param mode: ``"action"`` or ``"ocp"`` (:data:`MODES`).
    :param scale: the residual's reach, a fraction of each input's half range in (0, 1]:
        in mode ``"action"`` ``scale`` in action units, in mode ``"ocp"``
        ``scale * (u_high - u_low) / 2`` in input units.
    :param estimator: the NMPC's EKF: ``"adaptive"`` (parameters and noise, as
        ``nmpc-adaptive``), ``"plain"`` (as ``nmpc``) or :class:`EstimatorSettings`.

    The action space is ``Box(-1, 1, (nu,))`` (the residual); the observation space the
    env's with ``nu`` entries in [-1, 1] appended (the NMPC's action). The wrapper's NMPC
    is :attr:`nmpc` (row 0 of its memory); :meth:`reset` restarts it.
    """

    def __init__(self, env: gym.Env, mode: str = "action", scale: float = 0.1,
                 estimator: str | EstimatorSettings = "adaptive") -> None:
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be a Gymnasium env, got {type(env).__name__}")
        if getattr(env.unwrapped, "plant_spec", None) is None:
            raise ValueError(f"NMPCResidualWrapper needs an nmpc_gym tracking env (one with a "
                             f"plant_spec), got {type(env.unwrapped).__name__}")
        mode, scale = _check_mode(mode), _check_scale(scale)
        settings = _estimator_settings(env, estimator)
        # recorded in env.spec, so that the spec's make() rebuilds the wrapped env
        gym.utils.RecordConstructorArgs.__init__(self, mode=mode, scale=scale,
                                                 estimator=estimator)
        gym.Wrapper.__init__(self, env)
        #: the wrapper's NMPC + EKF
        self.nmpc = NMPCPolicy.for_env(env, estimator=settings)
        self.mode, self.scale = mode, scale
        self.estimator = estimator if isinstance(estimator, str) else "settings"
        self._core = _Residual(self.nmpc, mode, scale)
        nu = self._core.nu
        base = env.observation_space
        if not isinstance(base, gym.spaces.Box) or len(base.shape) != 1:
            raise ValueError(f"NMPCResidualWrapper needs a flat Box observation space, got "
                             f"{base}")
        self.observation_space = gym.spaces.Box(
            np.concatenate([base.low.astype(np.float32), -np.ones(nu, np.float32)]),
            np.concatenate([base.high.astype(np.float32), np.ones(nu, np.float32)]),
            dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (nu,), dtype=np.float32)
        self._a_nmpc: np.ndarray | None = None

    def _nmpc_step(self, obs: np.ndarray, start: bool) -> tuple[np.ndarray, dict]:
        a, _ = self.nmpc.predict(obs, episode_start=np.array([start]))
        self._a_nmpc = np.asarray(a, dtype=np.float32).reshape(self._core.nu)
        # the wall time of the solve left out: the same seed and actions give the same info
        stats = {k: v for k, v in self.nmpc.last_stats[0].items() if k != "solve_time"}
        return self._a_nmpc, stats

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and the NMPC's memory (its EKF and warm start, any known
        disturbance); the observation carries the NMPC's first action."""
        obs, info = self.env.reset(seed=seed, options=options)
        a, stats = self._nmpc_step(obs, True)
        return _augment(obs, a), {**info, "nmpc_action": a.copy(), "nmpc_stats": stats}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the residual ``action`` (see the module docstring), step the env and run
        the NMPC on the new observation."""
        if self._a_nmpc is None:
            raise RuntimeError("NMPCResidualWrapper.step before reset(): call reset() first")
        rho = self._core.residual(action)
        applied = self._core.apply(self._a_nmpc, rho, 0)
        obs, reward, terminated, truncated, info = self.env.step(applied)
        a, stats = self._nmpc_step(obs, False)
        info = {**info, "nmpc_action": a.copy(), "nmpc_stats": stats,
                "residual": rho.astype(np.float32), "applied_action": applied}
        return _augment(obs, a), reward, terminated, truncated, info


# ---------------------------------------------------------------------------- the policy
def residual_settings(config_yml: dict[str, Any]) -> dict[str, Any]:
    """The wrapper's keyword arguments (``mode``, ``scale``, ``estimator``) that a run's
    ``config.yml`` (rl_zoo3's saved hyperparameters) names in its ``env_wrapper``;
    ``ValueError`` when it names no :class:`NMPCResidualWrapper`."""
    entries = config_yml.get("env_wrapper")
    entries = entries if isinstance(entries, list) else [entries]
    for entry in entries:
        if entry == WRAPPER:
            return {}
        if isinstance(entry, dict) and WRAPPER in entry:
            kwargs = dict(entry[WRAPPER] or {})
            unknown = sorted(set(kwargs) - {"mode", "scale", "estimator"})
            if unknown:
                raise ValueError(f"the run's env_wrapper gives {WRAPPER} unknown arguments "
                                 f"{unknown} (it takes mode, scale, estimator)")
            return kwargs
    raise ValueError(f"the run's config.yml has no env_wrapper {WRAPPER} (got "
                     f"{config_yml.get('env_wrapper')!r}): it is not a residual agent over "
                     f"the NMPC")


class NMPCResidualPolicy:
    """An NMPC + EKF and a residual agent trained on :class:`NMPCResidualWrapper`, as one
    policy of the plain env: ``predict(observation, state=None, episode_start=None,
    deterministic=True) -> (action, state)`` on one observation or a batch of ``n`` env
    rows (row ``i`` of the NMPC's memory per row), the same arithmetic per row as the
    wrapper's step.

    :param nmpc: the NMPC (an :class:`NMPCPolicy` for the env, with the estimator the
        agent was trained with).
    :param agent: the residual agent: any object with SB3's ``predict`` taking the
        wrapper's observations (e.g. a
        :class:`~nmpc_gym.agents.agent_loading.LoadedAgent`, which normalises them).
    :param mode: ``"action"`` or ``"ocp"``, as in training.
    :param scale: the residual's reach, as in training.

    Pass ``episode_start`` (as the evaluation does) so that each row's NMPC memory
    restarts with its episodes. ``last_stats`` / ``last_fallback`` are the NMPC's of the
    last call.
    """

    #: the SB3 network on a batch may round differently from one row at a time
    batch_equivalent = False

    def __init__(self, nmpc: NMPCPolicy, agent: Any, mode: str = "action",
                 scale: float = 0.1) -> None:
        self.nmpc = _check_nmpc(nmpc)
        if not callable(getattr(agent, "predict", None)):
            raise TypeError(f"agent must have a callable predict(obs, state, episode_start, "
                            f"deterministic), got {type(agent).__name__}")
        self.agent = agent
        self.mode, self.scale = _check_mode(mode), _check_scale(scale)
        self._core = _Residual(self.nmpc, self.mode, self.scale)
        #: the residuals of the last call, shape ``(n, nu)`` (clipped to [-1, 1])
        self.last_residual: np.ndarray | None = None

    @classmethod
    def from_run(cls, env: gym.Env, run: Any, device: str = "cpu") -> NMPCResidualPolicy:
        """The policy of a trained run for the plain env ``env``: ``run`` is a
        :class:`~nmpc_gym.agents.store.ZooRun` or a run folder (rl_zoo3's layout). The
        wrapper's settings are read from its ``config.yml``, the model and its statistics
        loaded through the store (checked against the wrapped env: env id, spaces)."""
        from nmpc_gym.agents import agent_loading, zoo_layout

        algo = getattr(run, "algo", None)
        folder = Path(getattr(run, "folder", run))
        info = agent_loading.agent_info(folder)
        kwargs = residual_settings(zoo_layout._read_mapping(info.params / "config.yml"))
        wrapped = NMPCResidualWrapper(env, **kwargs)
        agent = agent_loading.load_agent(folder, algo=algo, env=wrapped, device=device)
        return cls(wrapped.nmpc, agent, wrapped.mode, wrapped.scale)

    @property
    def last_stats(self) -> list[dict]:
        """The NMPC's statistics of the last call, one dict per row."""
        return self.nmpc.last_stats

    @property
    def last_fallback(self) -> list[str | None]:
        """The NMPC's fallbacks of the last call (see :mod:`nmpc_gym.agents.fallback`)."""
        return self.nmpc.last_fallback

    def set_applied_action(self, action: Any, i: int = 0) -> None:
        """Tell row ``i``'s NMPC the action the plant really got since the last call
        (in [-1, 1]), where it was not this policy's answer (a real-time plant's plan row,
        held or safe input): as :meth:`NMPCPolicy.set_applied_action
        <nmpc_gym.agents.nmpc.NMPCPolicy.set_applied_action>`, which in either mode is
        told what the plant got."""
        self.nmpc.set_applied_action(action, i)

    def reset(self) -> None:
        """Forget every row's NMPC memory (and the agent's, where it keeps any)."""
        self.nmpc.reset()
        reset = getattr(self.agent, "reset", None)
        if callable(reset):
            reset()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The actions the plant gets (float32 in [-1, 1], batched like ``observation``)
        and the agent's ``state``."""
        obs = np.asarray(observation)
        single = obs.ndim == 1
        a_nmpc, _ = self.nmpc.predict(obs, episode_start=episode_start)
        nu = self._core.nu
        a_nmpc = np.asarray(a_nmpc, dtype=np.float32).reshape(-1, nu)
        rows = obs.reshape(a_nmpc.shape[0], -1)
        seen = _augment(rows[0], a_nmpc[0]) if single else _augment(rows, a_nmpc)
        raw, state = self.agent.predict(seen, state=state, episode_start=episode_start,
                                        deterministic=deterministic)
        raw = np.asarray(raw).reshape(a_nmpc.shape[0], nu)
        out = np.empty_like(a_nmpc)
        residuals = np.empty(a_nmpc.shape, dtype=np.float64)
        for i in range(a_nmpc.shape[0]):
            residuals[i] = self._core.residual(raw[i])
            out[i] = self._core.apply(a_nmpc[i], residuals[i], i)
        self.last_residual = residuals
        return (out[0] if single else out), state

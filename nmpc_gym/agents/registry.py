"""The one registry of policy kinds: what ``--policy`` names, in every program.

The evaluation (``nmpc-gym evaluate``, the leaderboard, the robustness sweeps), the
real-time runner and the benchmarks all make their policies here. A *spec* is one of

- a built-in kind: the NMPC + EKF variants ``nmpc`` (Gauss-Newton), ``nmpc-cg`` (the
  paper's conjugate-gradient solver), ``nmpc-nf`` (the neuro-fuzzy friction model a plant
  declares, the arm's shipped one), ``nmpc-adaptive`` (adaptive EKF: parameters and
  noise) and its ablations ``nmpc-pe`` and ``nmpc-ar``; ``baseline`` (the classical
  controller the plant declares, :func:`nmpc_gym.agents.baselines.baseline_for`);
  ``random`` (:class:`RandomPolicy`) and
  ``zero`` (:class:`ZeroPolicy`);
- a shipped agent of the zoo: ``ppo``, ``sac``, ``td3`` and their variants
  ``ppo-residual``, ``ppo-stack``, ... (every training seed of it,
  :func:`agent_runs`);
- a shipped mix of NMPC and RL: ``nmpc-residual`` (a PPO residual over NMPC + adaptive
  EKF, :class:`~nmpc_gym.agents.residual_nmpc.NMPCResidualPolicy`; every training seed of
  the store's runs of the shipped mode, ``ppo-nmpc-residual-ocp``,
  :data:`nmpc_gym.agents.store.NMPC_MIXES`);
- ``ALGO:PATH``: a model trained with stable-baselines3, sb3-contrib (or SBX, where
  installed) by the algorithm ``ALGO`` under rl_zoo3's name (``a2c``, ``ddpg``, ``ppo``,
  ``sac``, ``td3``, ``tqc``, ``trpo``, ``ars``, ``crossq``, ``ppo_lstm``, ...:
  ``nmpc_gym.agents.store.ALGO_NAMES``); ``PATH`` is the model zip or its run folder
  (its ``vecnormalize.pkl`` and ``config.json`` are used). A recurrent policy's state is
  carried from step to step and reset at each episode's start. A run trained on top of
  the NMPC (its ``config.yml`` names the ``env_wrapper``
  :class:`~nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper`) is loaded as its mix;
- ``module:factory``: ``factory(env)`` from the importable ``module`` returns any object
  with a callable ``predict(obs, state, episode_start, deterministic)``;
- a kind registered with :func:`register_policy_kind` (register it in a module that the
  program imports, ``--import MODULE``, so that worker processes know it too).

``ALGO:PATH`` and ``module:factory`` are told apart by whether ``ALGO`` is a known
algorithm name. :func:`parse_policy` parses a spec into a :class:`PolicySpec`,
:func:`make_policy` makes its policy for an env, :func:`policy_env_kwargs` says which
``gym.make`` keyword arguments a learned agent's env needs (the interface it was trained
with, :data:`~nmpc_gym.agents.learned.AGENT_ENV_KWARGS`), and :func:`policy_kinds` lists
the kinds.

The specs and the registry of kinds are :mod:`nmpc_gym.agents.policy_specs`
(:func:`parse_policy` and :func:`register_policy_kind` are also importable from here),
the learned agents' runs and loading checks :mod:`nmpc_gym.agents.learned`. Trained
agents are read only through :mod:`nmpc_gym.agents.store` (the rl_zoo3 layout).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.agents.learned import AgentRun, _first_run, _learned

# parse_policy and register_policy_kind are documented as this module's (README, changelog):
# kept importable from here
from nmpc_gym.agents.policy_specs import (  # noqa: F401
    _KINDS,
    ADAPTIVE_NMPC,
    PolicySpec,
    _as_spec,
    _info,
    _known,
    _tuning,
    _zoo_kw,
    parse_policy,
    policy_unavailable,
    register_policy_kind,
)

__all__ = [
    "RandomPolicy",
    "ZeroPolicy",
    "check_policy",
    "load_policy_factory",
    "make_policy",
    "parse_policy",
    "policy_env_kwargs",
    "register_policy_kind",
]


# ---------------------------------------------------------------------------- policies
class ZeroPolicy:
    """Always action 0 (the middle of each input range)."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Zeros of the action's shape (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return np.zeros(shape, dtype=np.float32), state


class RandomPolicy(ZeroPolicy):
    """Uniform random actions in [-1, 1], reseeded with each episode's seed."""

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        super().__init__(action_dim)
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int) -> None:
        """Restart the random stream (called by the evaluation at each reset)."""
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Uniform random actions (batched like ``observation``)."""
        zeros, state = super().predict(observation, state)
        return self.rng.uniform(-1.0, 1.0, size=zeros.shape).astype(np.float32), state


# ---------------------------------------------------------------------------- built-ins
def _nmpc(env: Any, spec: PolicySpec) -> Any:
    from nmpc_gym.agents.nmpc import NMPCPolicy

    if spec.kind == "nmpc-cg":
        return NMPCPolicy.for_env(env, method="cg")
    if spec.kind in ADAPTIVE_NMPC:
        from nmpc_gym.agents.estimator_settings import adaptive_settings

        _, parameters, noise = ADAPTIVE_NMPC[spec.kind]
        est = adaptive_settings(env.unwrapped.plant_spec, parameters=parameters, noise=noise)
        return NMPCPolicy.for_env(env, estimator=est)
    if spec.kind == "nmpc-nf":
        tuning = _tuning(env.unwrapped.plant_spec)
        return NMPCPolicy.for_env(env, friction=tuning.neuro_fuzzy())
    return NMPCPolicy.for_env(env)


def _nmpc_mix(env: Any, spec: PolicySpec, run: AgentRun | None = None,
              zoo: str | Path | None = None) -> Any:
    """The NMPC mix of ``spec`` (``nmpc-residual``, or ``ALGO:PATH`` of a run trained on
    the wrapper) for the plain env ``env``: its NMPC and the trained model of ``run``
    (default: the first of :func:`agent_runs`), the wrapper's settings read from the run."""
    from nmpc_gym.agents.learned import _check_agent_env, _env_id
    from nmpc_gym.agents.residual_nmpc import NMPCResidualPolicy

    env_id = _env_id(env)
    if run is None:
        run = _first_run(spec, env_id, zoo)
    _check_agent_env(spec, run, env, env_id)
    source = run.zoo_run if run.zoo_run is not None else run.folder
    try:
        return NMPCResidualPolicy.from_run(env, source)
    except (FileNotFoundError, ValueError, RuntimeError, ImportError):
        raise
    except Exception as exc:  # a damaged model or statistics file
        raise ValueError(f"agent {spec.spec!r} (seed {run.train_seed}) at {run.folder} could "
                         f"not be loaded ({type(exc).__name__}: {exc}); retrain it with "
                         f"`nmpc-gym train --algo {spec.kind} --variant "
                         f"{spec.variant or 'nmpc-residual'} --env {env_id}`") from None


def _trained_on_nmpc(spec: PolicySpec) -> bool:
    """Whether the model of ``ALGO:PATH`` was trained on top of the NMPC (its run's
    ``config.yml`` names the residual wrapper)."""
    if spec.path is None or not Path(spec.path).is_dir():
        return False
    from nmpc_gym.agents import agent_loading, zoo_layout
    from nmpc_gym.agents.residual_nmpc import residual_settings

    try:
        params = agent_loading.agent_info(spec.path).params
        residual_settings(zoo_layout._read_mapping(params / "config.yml"))
    except (OSError, ValueError, TypeError):
        return False
    return True


def _store_module() -> Any:
    return importlib.import_module("nmpc_gym.agents.store")


def _baseline(env: Any, spec: PolicySpec) -> Any:
    return _info(env.unwrapped.plant_spec).baseline.factory(env)


def _action_dim(env: Any) -> int:
    return int(env.action_space.shape[-1])


def _random(env: Any, spec: PolicySpec) -> Any:
    return RandomPolicy(_action_dim(env))


def _zero(env: Any, spec: PolicySpec) -> Any:
    return ZeroPolicy(_action_dim(env))


def policy_env_kwargs(spec: str | PolicySpec, env_id: str, zoo: str | Path | None = None
                      ) -> dict[str, Any]:
    """The ``gym.make(env_id, ...)`` keyword arguments the policy of ``spec`` needs: the
    interface a learned agent was trained with (:data:`AGENT_ENV_KWARGS`, e.g.
    ``{"control_steps": 10}``; of its lowest training seed), ``{}`` for the others."""
    spec = _as_spec(spec)
    if not spec.is_rl:
        return {}
    return dict(_first_run(spec, env_id, zoo).env_kwargs)


# ---------------------------------------------------------------------------- factories
def load_policy_factory(target: str) -> Callable[[Any], Any]:
    """The factory ``f(env) -> policy`` named by ``"module:factory"`` (imported; the
    factory may be a dotted attribute path).

    :raises ValueError: if ``target`` is not ``module:factory``, the module cannot be
        imported or has no such callable.
    """
    module_name, sep, attr = str(target).partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"a policy factory is 'module:factory', got {target!r}; {_known()}")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # ImportError, or whatever the module raises on import
        raise ValueError(f"cannot load the policy factory {target!r}: cannot import "
                         f"{module_name!r} ({type(exc).__name__}: {exc})") from None
    factory: Any = module
    for part in attr.split("."):
        try:
            factory = getattr(factory, part)
        except AttributeError:
            raise ValueError(f"cannot load the policy factory {target!r}: {module_name!r} "
                             f"has no attribute {attr!r}") from None
    if not callable(factory):
        raise ValueError(f"the policy factory {target!r} is not callable "
                         f"(a {type(factory).__name__})")
    return factory


def _checked(policy: Any, what: str) -> Any:
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"{what} returned {type(policy).__name__}, which has no callable "
                        "predict(obs, state, episode_start, deterministic)")
    return policy


def make_policy(spec: str | PolicySpec, env: Any, *, zoo: str | Path | None = None,
                run: AgentRun | None = None) -> Any:
    """The policy of ``spec`` for ``env`` (an object with ``predict()``).

    ``make_policy("nmpc", env)``, ``make_policy("ppo", env)`` (the shipped PPO, its
    lowest training seed; ``env`` must be made with the agent's env kwargs,
    :func:`policy_env_kwargs`), ``make_policy("a2c:model.zip", env)``,
    ``make_policy("mypkg.mod:make_policy", env)``.

    :param zoo: the store of the shipped agents (default: the store's).
    :param run: the trained model of a learned spec (one of :func:`agent_runs`; default:
        the first).
    :raises ValueError: for an unknown spec, a policy the env's plant has none of
        (``baseline``, ``nmpc-nf``), an env without the agent's training interface
        (naming the kwargs to pass) or a model trained on another env or damaged.
    :raises FileNotFoundError: for a missing model.
    :raises TypeError: when ``env`` is not a Gymnasium env or a factory's result has no
        ``predict()``.
    """
    spec = _as_spec(spec)
    if not isinstance(getattr(env, "unwrapped", None), gym.Env):
        raise TypeError(f"make_policy needs a Gymnasium env (e.g. gym.make(env_id)), got "
                        f"{type(env).__name__}")
    plant = getattr(env.unwrapped, "plant_spec", None)
    if plant is not None:
        why = policy_unavailable(spec, plant, zoo)
        if why is not None:
            raise ValueError(f"policy {spec.spec!r}: {why}")
    standalone = spec.mix is not None and spec.mix in _store_module().STANDALONE_MIXES
    if (spec.mix is not None and not standalone) or (spec.is_rl and _trained_on_nmpc(spec)):
        return _nmpc_mix(env, spec, run, zoo)
    if spec.is_rl:
        return _learned(env, spec, run, zoo)
    if spec.is_factory:
        return _checked(load_policy_factory(str(spec.path))(env), repr(spec.spec))
    kind = _KINDS[spec.kind]
    return _checked(kind.factory(env, spec, **_zoo_kw(kind, zoo)), f"policy kind {spec.kind!r}")


def _plant_of_env(env_id: str) -> Any:
    """The plant spec of the tracking env registered as ``env_id``, read from its entry
    point's ``plant`` attribute (the env is not made).

    :raises ValueError: if ``env_id`` is not registered or not an nmpc_gym tracking env.
    """
    from nmpc_gym.plants.registry import get_plant

    if env_id not in gym.registry:
        raise ValueError(f"no env {env_id!r} is registered with Gymnasium")
    entry = gym.registry[env_id].entry_point
    try:
        creator = (gym.envs.registration.load_env_creator(entry) if isinstance(entry, str)
                   else entry)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"cannot load the entry point {entry!r} of {env_id!r}: {exc}") \
            from None
    name = getattr(creator, "plant", None)
    if not isinstance(name, str):
        raise ValueError(f"{env_id!r} is not an nmpc_gym tracking env (its entry point has "
                         "no plant name)")
    return get_plant(name)


def check_policy(spec: str | PolicySpec, env_id: str, *, zoo: str | Path | None = None
                 ) -> PolicySpec:
    """Check, without building it, that ``spec`` can be made for ``env_id``: a known
    spec, a kind the env's plant has, an importable factory, a learned agent with a
    model. Returns the parsed spec.

    :raises ValueError: if it cannot (the reason in the message).
    :raises FileNotFoundError: for a learned agent without a model.
    """
    spec = _as_spec(spec)
    why = policy_unavailable(spec, _plant_of_env(env_id), zoo)
    if why is not None:
        raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
    if spec.is_factory:
        load_policy_factory(str(spec.path))
    elif spec.is_rl:
        _first_run(spec, env_id, zoo)
    return spec

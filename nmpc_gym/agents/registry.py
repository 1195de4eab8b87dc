"""The one registry of policy kinds: what ``--policy`` names, in every program.

The evaluation (``nmpc-gym evaluate``, the leaderboard, the robustness sweeps), the
real-time runner and the benchmarks all make their policies here. A *spec* is one of

- a built-in kind: the NMPC + EKF variants ``nmpc`` (Gauss-Newton), ``nmpc-cg`` (the
  paper's conjugate-gradient solver), ``nmpc-nf`` (the shipped neuro-fuzzy friction model
  of the arm), ``nmpc-adaptive`` (adaptive EKF: parameters and noise) and its ablations
  ``nmpc-pe`` and ``nmpc-ar``; ``baseline`` (the plant's classical controller,
  :func:`nmpc_gym.agents.baselines.baseline_for`); ``random`` (:class:`RandomPolicy`) and
  ``zero`` (:class:`ZeroPolicy`);
- a shipped agent of the zoo: ``ppo``, ``sac``, ``td3`` and their variants
  ``ppo-residual``, ``ppo-stack``, ... (every training seed of it,
  :func:`agent_runs`);
- ``ALGO:PATH``: a model trained with stable-baselines3, sb3-contrib (or SBX, where
  installed) by the algorithm ``ALGO`` under rl_zoo3's name (``a2c``, ``ddpg``, ``ppo``,
  ``sac``, ``td3``, ``tqc``, ``trpo``, ``ars``, ``crossq``, ``ppo_lstm``, ...:
  ``nmpc_gym.agents.store.ALGO_NAMES``); ``PATH`` is the model zip or its run folder
  (its ``vecnormalize.pkl`` and ``config.json`` are used). A recurrent policy's state is
  carried from step to step and reset at each episode's start;
- ``module:factory``: ``factory(env)`` from the importable ``module`` returns any object
  with a callable ``predict(obs, state, episode_start, deterministic)``;
- a kind registered with :func:`register_policy_kind` (register it in a module that the
  program imports, ``--import MODULE``, so that worker processes know it too).

``ALGO:PATH`` and ``module:factory`` are told apart by whether ``ALGO`` is a known
algorithm name. :func:`parse_policy` parses a spec into a :class:`PolicySpec`,
:func:`make_policy` makes its policy for an env, :func:`policy_env_kwargs` says which
``gym.make`` keyword arguments a learned agent's env needs (the interface it was trained
with, :data:`AGENT_ENV_KWARGS`), and :func:`policy_kinds` lists the kinds.

Trained agents are read only through :mod:`nmpc_gym.agents.store` (the rl_zoo3 layout).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "AGENT_ENV_KWARGS",
    "FACTORY_KIND",
    "NEURO_FUZZY_PLANT",
    "AgentRun",
    "PolicyKind",
    "PolicySpec",
    "RandomPolicy",
    "ZeroPolicy",
    "agent_runs",
    "algo_names",
    "check_policy",
    "controller_fingerprint",
    "load_policy_factory",
    "make_policy",
    "missing_agent_hint",
    "model_fingerprint",
    "parse_policy",
    "policy_env_kwargs",
    "policy_kinds",
    "policy_kinds_help",
    "policy_unavailable",
    "register_policy_kind",
    "shipped_agents",
    "unregister_policy_kind",
]

#: The env keyword arguments of an agent's training run that its env must have (the
#: agent's interface to the env); the plant itself (friction, disturbance, noise,
#: params) is whatever the caller's env has.
AGENT_ENV_KWARGS = ("observation", "action", "control_steps", "reward", "preview_steps",
                    "feedforward_params")
#: The env attribute of each interface kwarg that an agent's env is checked against.
_ENV_ATTRS = {"observation": "observation_mode", "action": "action_mode",
              "control_steps": "control_steps", "preview_steps": "preview_steps"}
#: The plant the shipped neuro-fuzzy friction model of ``nmpc-nf`` was identified on.
NEURO_FUZZY_PLANT = "arm"
#: The :attr:`PolicySpec.kind` of a ``module:factory`` spec (no registered name has a
#: colon).
FACTORY_KIND = "module:factory"
#: The store's algorithms and variants of the shipped agents, where the store does not
#: name them itself.
_SHIPPED_ALGOS = ("ppo", "sac", "td3")
_SHIPPED_VARIANTS = ("", "residual", "stack")
#: rl_zoo3's algorithm names, for telling ``ALGO:PATH`` from ``module:factory`` where the
#: RL libraries are not installed (loading then says which extra to install).
_RL_ZOO_ALGOS = ("a2c", "ddpg", "dqn", "ppo", "sac", "td3", "ars", "crossq", "qrdqn", "tqc",
                 "trpo", "ppo_lstm")
_ALGO_LIST = f"{', '.join(_RL_ZOO_ALGOS)}, sbx_<name> (SBX, where installed)"


# ---------------------------------------------------------------------------- the store
def _store() -> Any:
    """The store of trained agents (:mod:`nmpc_gym.agents.store`)."""
    return importlib.import_module("nmpc_gym.agents.store")


def algo_names() -> tuple[str, ...]:
    """The algorithms of ``ALGO:PATH`` (rl_zoo3's names; SBX's where installed)."""
    try:
        return tuple(_store().ALGO_NAMES)
    except ImportError:  # no rl extra: rl_zoo3's names all the same
        return _RL_ZOO_ALGOS


def shipped_agents() -> tuple[str, ...]:
    """The names of the shipped zoo agents: ``("ppo", "sac", "td3", "ppo-residual", ...)``."""
    names = getattr(_store(), "agent_names", None)
    if callable(names):
        return tuple(names())
    return tuple(f"{a}-{v}" if v else a for v in _SHIPPED_VARIANTS for a in _SHIPPED_ALGOS)


def _default_zoo() -> Path | None:
    root = _store().default_zoo()
    return None if root is None else Path(root)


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


# ---------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` spec.

    :param spec: the spec as given (the ``agent`` name in the results).
    :param kind: the policy kind (``nmpc``, ``baseline``, a registered name, ...), the
        algorithm of a learned agent (``ppo``, ``a2c``, ``ppo_lstm``) or
        :data:`FACTORY_KIND`.
    :param path: the model of ``ALGO:PATH`` (``None``: a shipped agent), or the
        ``module:factory`` of a factory spec.
    :param variant: the zoo variant of a shipped agent (``""``, ``"residual"``, ...).
    """

    spec: str
    kind: str
    path: str | None = None
    variant: str = ""

    @property
    def is_rl(self) -> bool:
        """A learned agent: a shipped one or ``ALGO:PATH``."""
        return self.kind != FACTORY_KIND and (self.path is not None or self.agent in
                                              shipped_agents())

    @property
    def is_shipped(self) -> bool:
        """A shipped agent of the zoo (all its training seeds), not a user's model."""
        return self.is_rl and self.path is None

    @property
    def is_factory(self) -> bool:
        """A ``module:factory`` spec."""
        return self.kind == FACTORY_KIND

    @property
    def agent(self) -> str:
        """The zoo agent name (``ppo``, ``ppo-residual``) or the policy kind."""
        return f"{self.kind}-{self.variant}" if self.variant else self.kind

    def model_path(self) -> Path:
        """The model zip of ``ALGO:PATH``: ``PATH`` itself, or in a folder the model its
        ``config.json`` names, ``model.zip``, or a run folder's ``<EnvName>.zip``
        (rl-baselines3-zoo layout, ``<EnvName>_<exp id>/``)."""
        if not self.is_rl or self.path is None:
            raise ValueError(f"{self.spec!r} is not a user-trained RL agent (ALGO:PATH)")
        path = Path(self.path)
        if not path.is_dir():
            return path
        try:
            return _store().agent_info(path).model_file
        except (OSError, ValueError):  # no model, or a damaged record (reported at loading)
            return _store().model_path(path) or path / "model.zip"

    def label(self, plant: str | None = None) -> str:
        """A readable name for the reports (``plant``: the env's plant name, which names
        its classical baseline)."""
        if self.is_factory:
            return str(self.path)
        if self.is_rl:
            return (self.kind.upper() + (f" ({self.variant})" if self.variant else "")
                    + ("" if self.path is None else f" ({self.path})"))
        kind = _KINDS.get(self.kind)
        if kind is None:
            return self.kind
        return kind.label(plant) if callable(kind.label) else kind.label


@dataclass(frozen=True)
class PolicyKind:
    """One kind of policy of the registry.

    :param name: its ``--policy`` name.
    :param label: its name in the reports, or a function of the plant's name giving it.
    :param factory: ``factory(env, spec) -> policy`` (an object with ``predict()``).
    :param unavailable: ``unavailable(plant_spec) -> str | None``: why it cannot control
        a plant (``None``: it can; no function: every plant).
    :param learned: whether it is a shipped agent with trained runs (:func:`agent_runs`).
    :param builtin: whether it is one of this package's kinds (not registered by a user).
    """

    name: str
    label: str | Callable[[str | None], str]
    factory: Callable[..., Any]
    unavailable: Callable[[Any], str | None] | None = None
    learned: bool = False
    builtin: bool = True


# ---------------------------------------------------------------------------- built-ins
#: The adaptive NMPC variants: ``kind -> (label, estimate parameters, adapt R)``
#: (:func:`nmpc_gym.agents.estimator_settings.adaptive_settings`); ``nmpc-pe`` and
#: ``nmpc-ar`` are the ablations of ``nmpc-adaptive``.
ADAPTIVE_NMPC = {
    "nmpc-adaptive": ("NMPC+adaptive EKF (parameters + noise)", True, True),
    "nmpc-pe": ("NMPC+EKF (parameter estimation)", True, False),
    "nmpc-ar": ("NMPC+EKF (adaptive noise)", False, True),
}
#: The NMPC + EKF policy kinds (built by :class:`~nmpc_gym.agents.NMPCPolicy`).
NMPC_KINDS = ("nmpc", "nmpc-cg", "nmpc-nf", *ADAPTIVE_NMPC)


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
        from nmpc_gym.models.friction import load_shipped_neuro_fuzzy_friction
        from nmpc_gym.plants.spec import get_plant

        eps = get_plant(NEURO_FUZZY_PLANT).controller_friction().smoothing_velocity
        return NMPCPolicy.for_env(env, friction=load_shipped_neuro_fuzzy_friction(eps))
    return NMPCPolicy.for_env(env)


def _no_baseline(plant: Any) -> str | None:
    from nmpc_gym.agents.baselines import BASELINES, baseline_for

    if baseline_for(plant.name) is not None:
        return None
    return (f"the plant {plant.name!r} has no classical baseline (plants with one: "
            f"{sorted(BASELINES)}; add one with nmpc_gym.agents.baselines.register_baseline)")


def _baseline(env: Any, spec: PolicySpec) -> Any:
    from nmpc_gym.agents.baselines import baseline_for

    return baseline_for(env.unwrapped.plant_spec.name)[1](env)


def _baseline_label(plant: str | None) -> str:
    from nmpc_gym.agents.baselines import baseline_for

    entry = baseline_for(plant) if plant is not None else None
    return "baseline" if entry is None else entry[0]


def _no_neuro_fuzzy(plant: Any) -> str | None:
    if plant.name == NEURO_FUZZY_PLANT:
        return None
    return (f"nmpc-nf uses the shipped neuro-fuzzy friction model of the "
            f"{NEURO_FUZZY_PLANT!r} plant, not of {plant.name!r}")


def _no_adaptive(kind: str) -> Callable[[Any], str | None]:
    def why(plant: Any) -> str | None:
        if plant.adaptive_estimator:
            return None
        return (f"{kind} needs the plant's adaptive_estimator (what its EKF estimates "
                f"beside the disturbance); the plant {plant.name!r} has no adaptive "
                "estimator (use nmpc)")
    return why


def _action_dim(env: Any) -> int:
    return int(env.action_space.shape[-1])


def _builtin_kinds() -> dict[str, PolicyKind]:
    kinds = {
        "nmpc": PolicyKind("nmpc", "NMPC+EKF (Gauss-Newton)", _nmpc),
        "nmpc-cg": PolicyKind("nmpc-cg", "NMPC+EKF (CG, paper)", _nmpc),
        "nmpc-nf": PolicyKind("nmpc-nf", "NMPC+EKF (neuro-fuzzy friction)", _nmpc,
                              _no_neuro_fuzzy),
    }
    for name, (label, _, _) in ADAPTIVE_NMPC.items():
        kinds[name] = PolicyKind(name, label, _nmpc, _no_adaptive(name))
    kinds["baseline"] = PolicyKind("baseline", _baseline_label, _baseline, _no_baseline)
    kinds["random"] = PolicyKind("random", "random",
                                 lambda env, spec: RandomPolicy(_action_dim(env)))
    kinds["zero"] = PolicyKind("zero", "zero", lambda env, spec: ZeroPolicy(_action_dim(env)))
    for name in shipped_agents():
        algo, _, variant = name.partition("-")
        label = algo.upper() + (f" ({variant})" if variant else "")
        kinds[name] = PolicyKind(name, label, lambda env, spec: _learned(env, spec),
                                 learned=True)
    return kinds


_KINDS: dict[str, PolicyKind] = _builtin_kinds()


def policy_kinds() -> dict[str, PolicyKind]:
    """Every named kind, built-in ones first, then the registered ones (``ALGO:PATH`` and
    ``module:factory`` are not named kinds: :func:`policy_kinds_help` lists them)."""
    return dict(_KINDS)


def policy_kinds_help() -> str:
    """The ``--policy`` choices in words (for the programs' help texts)."""
    return (f"{', '.join(_KINDS)}, ALGO:PATH (a trained model; ALGO: "
            f"{_ALGO_LIST}), module:factory (factory(env) -> policy)")


def register_policy_kind(name: str, factory: Callable[..., Any], *, label: str | None = None,
                         unavailable: Callable[[Any], str | None] | None = None
                         ) -> PolicyKind:
    """Register a policy kind ``name``: ``--policy name`` then makes ``factory(env, spec)``.

    :param name: a new name (letters, digits, ``-``, ``_``, ``.``; no ``:``); a kind
        registered before under it is replaced.
    :param factory: called as ``factory(env, spec)`` (the env and the
        :class:`PolicySpec`); returns an object with ``predict()``.
    :param label: its name in the reports (default: ``name``).
    :param unavailable: ``unavailable(plant_spec) -> str | None``: why it cannot control
        a plant (``None`` when it can).
    :raises ValueError: for a name of a built-in kind, an algorithm or a bad name.
    :raises TypeError: when ``factory`` (or ``unavailable``) is not callable with those
        arguments, or ``label`` is not a string.
    """
    if not isinstance(name, str):
        raise TypeError(f"a policy kind is named by a string, got {name!r}")
    key = name.strip().lower()
    if not key or not all(c.isalnum() or c in "-_." for c in key):
        raise ValueError(f"a policy kind's name is letters, digits, '-', '_' and '.', got "
                         f"{name!r}")
    existing = _KINDS.get(key)
    if (existing is not None and existing.builtin) or _is_algo(key) or key.startswith("sbx_"):
        raise ValueError(f"{key!r} is a built-in policy kind or algorithm; pick another "
                         f"name (built-in: {', '.join(k for k, v in _KINDS.items() if v.builtin)}"
                         f"; algorithms: {_ALGO_LIST})")
    _check_callable("factory", factory, 2)
    if unavailable is not None:
        _check_callable("unavailable", unavailable, 1)
    if label is not None and not isinstance(label, str):
        raise TypeError(f"label must be a string, got {label!r}")
    kind = PolicyKind(key, label or key, factory, unavailable, builtin=False)
    _KINDS[key] = kind
    return kind


def unregister_policy_kind(name: str) -> None:
    """Remove a kind registered with :func:`register_policy_kind` (``ValueError`` for a
    built-in or unknown one)."""
    kind = _KINDS.get(str(name).strip().lower())
    if kind is None or kind.builtin:
        raise ValueError(f"{name!r} is not a registered policy kind (registered: "
                         f"{[k for k, v in _KINDS.items() if not v.builtin]})")
    del _KINDS[kind.name]


def _check_callable(what: str, fn: Any, n_args: int) -> None:
    if not callable(fn):
        raise TypeError(f"{what} must be callable, got {type(fn).__name__}")
    try:
        inspect.signature(fn).bind(*range(n_args))
    except TypeError:
        raise TypeError(f"{what} must take {n_args} positional argument(s) "
                        f"({'env, spec' if n_args == 2 else 'plant_spec'}), got "
                        f"{getattr(fn, '__name__', fn)}{inspect.signature(fn)}") from None
    except ValueError:  # a builtin without a signature: trusted
        pass


def _is_algo(name: str) -> bool:
    """Whether ``name`` is an algorithm of ``ALGO:PATH`` (rl_zoo3's names are known
    without importing the RL libraries; SBX's ``sbx_*`` ones are asked of the store)."""
    return name in _RL_ZOO_ALGOS or (name.startswith("sbx_") and name in algo_names())


def _known() -> str:
    return f"known: {policy_kinds_help()}"


def parse_policy(spec: str) -> PolicySpec:
    """Parse ``nmpc``, ``ppo``, ``a2c:path/model.zip``, ``mypkg.mod:make_policy``, ...;
    ``ValueError`` (listing the kinds) for anything else."""
    if not isinstance(spec, str):
        raise TypeError(f"a policy spec is a string, got {type(spec).__name__} {spec!r}; "
                        f"{_known()}")
    if not spec.strip():
        raise ValueError(f"empty policy spec {spec!r}; {_known()}")
    text = spec.strip()
    head, sep, tail = text.partition(":")
    name = head.strip().lower()
    if sep:
        if _is_algo(name):
            if not tail:
                raise ValueError(f"policy spec {text!r} needs a model path after ':'")
            return PolicySpec(text, name, tail)
        if name in _KINDS:
            raise ValueError(f"policy {name!r} takes no path (got {text!r}; a user's model "
                             f"is ALGO:PATH with ALGO one of {_ALGO_LIST})")
        parts = [*head.split("."), *tail.split(".")]
        if not all(p.isidentifier() for p in parts):
            raise ValueError(f"unknown policy {text!r}: neither ALGO:PATH (ALGO one of "
                             f"{_ALGO_LIST}) nor module:factory; {_known()}")
        return PolicySpec(text, FACTORY_KIND, text)
    if name not in _KINDS:
        hint = f" ({name} needs a model: {name}:PATH)" if _is_algo(name) else ""
        raise ValueError(f"unknown policy {text!r}{hint}; {_known()}")
    if _KINDS[name].learned:
        algo, _, variant = name.partition("-")
        return PolicySpec(text, algo, None, variant)
    return PolicySpec(text, name)


def _as_spec(spec: str | PolicySpec) -> PolicySpec:
    if isinstance(spec, PolicySpec):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"a policy spec is a string or a PolicySpec, got {spec!r}")
    return parse_policy(spec)


def policy_unavailable(spec: str | PolicySpec, plant: Any) -> str | None:
    """Why the policy of ``spec`` cannot control ``plant`` (a plant name or spec), or
    ``None`` when it can (learned models are checked when they are loaded)."""
    from nmpc_gym.plants.spec import get_plant

    spec = _as_spec(spec)
    kind = None if spec.is_rl or spec.is_factory else _KINDS.get(spec.kind)
    if kind is None or kind.unavailable is None:
        return None
    return kind.unavailable(get_plant(plant))


def controller_fingerprint(spec: str | PolicySpec, plant: Any) -> str | None:
    """``"settings-<16 hex digits>"``: a hash of what an NMPC variant of ``spec`` builds
    itself from (the policy kind, the plant spec's ``nmpc_defaults``,
    ``estimator_defaults``, the ``adaptive_estimator`` of the adaptive variants and the
    nominal parameters), ``None`` for other policies. It is an episode's ``model`` (as a
    learned policy's model fingerprint is), so that retuned weights or covariances make
    the episodes run again instead of being reused from a results file; code changes are
    not tracked (start a new results file for those)."""
    spec = _as_spec(spec)
    if spec.kind not in NMPC_KINDS or spec.path is not None:
        return None
    import json

    from nmpc_gym.plants.spec import get_plant

    p = get_plant(plant)
    parts = {"kind": spec.kind, "nmpc": dict(p.nmpc_defaults),
             "estimator": dict(p.estimator_defaults),
             "adaptive": dict(p.adaptive_estimator) if spec.kind in ADAPTIVE_NMPC else None,
             "params": repr(p.params_cls())}
    text = json.dumps(parts, sort_keys=True, default=repr)
    return "settings-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def model_fingerprint(path: str | Path) -> str:
    """The first 16 hex digits of the SHA-256 of a model file: part of an episode's
    identity, so that a retrained agent's episodes are run again, never reused."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------- learned runs
def _interface_kwargs(env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """The keys of :data:`AGENT_ENV_KWARGS` of an agent's training env kwargs."""
    return {k: v for k, v in (env_kwargs or {}).items() if k in AGENT_ENV_KWARGS}


@dataclass(frozen=True)
class AgentRun:
    """One trained model of a learned policy.

    :param train_seed: its training seed (``None`` when its config does not say).
    :param model_file: the model zip.
    :param fingerprint: :func:`model_fingerprint` of ``model_file``.
    :param env_kwargs: the agent's training env kwargs of :data:`AGENT_ENV_KWARGS`, as
        sorted ``(name, value)`` pairs (hashable; ``dict(run.env_kwargs)``).
    :param config: the run's config (``config.json``; versions, command, wall time).
    :param zoo_run: the store's ``ZooRun`` of a shipped agent (``None``: a user's).
    """

    train_seed: int | None
    model_file: Path
    fingerprint: str
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    config: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)
    zoo_run: Any = field(default=None, compare=False, hash=False)

    @property
    def folder(self) -> Path:
        """The run's folder (its ``evaluations.npz`` learning curve and config)."""
        return Path(self.zoo_run.folder) if self.zoo_run is not None else self.model_file.parent


def _user_run(spec: PolicySpec) -> AgentRun:
    """The one run of ``ALGO:PATH`` (a model zip, a folder holding ``model.zip`` or a run
    folder of the zoo layout): training seed and env kwargs as the store reads them
    (:func:`nmpc_gym.agents.store.agent_info`: rl_zoo3's files, else ``config.json``)."""
    path = spec.model_path()
    if not path.is_file():
        raise FileNotFoundError(f"policy {spec.spec!r}: no model {path}")
    try:
        info = _store().agent_info(spec.path)
    except (OSError, ValueError):  # a damaged record: reported when the agent is loaded
        return AgentRun(None, path, model_fingerprint(path))
    return AgentRun(info.seed, path, model_fingerprint(path),
                    tuple(sorted(_interface_kwargs(info.env_kwargs).items())),
                    dict(info.config))


def _zoo_root(zoo: str | Path | None) -> Path | None:
    return Path(zoo) if zoo is not None else _default_zoo()


def agent_runs(spec: str | PolicySpec, env_id: str, zoo: str | Path | None = None
               ) -> list[AgentRun]:
    """The trained models of a learned spec for ``env_id``, sorted by training seed:
    every shipped training seed of a zoo agent (``store.zoo_runs`` under ``zoo``, default
    the store's; ``[]`` when none is shipped or there is no such zoo), or the one model
    of ``ALGO:PATH`` (``FileNotFoundError`` when it is missing)."""
    spec = _as_spec(spec)
    if not spec.is_rl:
        raise ValueError(f"{spec.spec!r} is not a learned agent")
    if spec.path is not None:
        return [_user_run(spec)]
    root = _zoo_root(zoo)
    if root is not None and root.exists() and not root.is_dir():
        raise ValueError(f"the zoo {root} is a file: a zoo is a folder of runs in rl_zoo3's "
                         f"layout (a log folder of rl_zoo3.train or a copy of agents_zoo/)")
    if root is None or not root.is_dir():  # no zoo: no shipped agent (missing_agent_hint)
        return []
    runs = []
    for r in _store().zoo_runs(spec.agent, env_id, root=root):
        runs.append(AgentRun(int(r.seed), Path(r.model_file), model_fingerprint(r.model_file),
                             tuple(sorted(_interface_kwargs(r.env_kwargs).items())),
                             dict(r.config or {}), r))
    return sorted(runs, key=lambda r: r.train_seed)


def missing_agent_hint(spec: str | PolicySpec, env_id: str, zoo: str | Path | None = None
                       ) -> str:
    """Why a shipped agent has no run for ``env_id`` and how to make one (the zoo named
    as given, ``agents_zoo/`` for the default one: the text goes into the reports)."""
    spec = _as_spec(spec)
    if zoo is None and _default_zoo() is None:
        store = _store()
        return (f"no shipped {spec.agent} agent for {env_id}: this installation has no zoo "
                f"of shipped agents (they live in a checkout's agents_zoo/); give one with "
                f"--zoo PATH or the environment variable {store.ZOO_ENV_VAR}, or give a "
                f"model as {spec.kind}:PATH")
    default = zoo is None or Path(zoo) == _default_zoo()
    where = "agents_zoo/" if default else str(zoo)
    flag = "--ship" if default else f"-f {zoo}"
    variant = f" --variant {spec.variant}" if spec.variant else ""
    return (f"no shipped {spec.agent} agent for {env_id} in {where} (train one with "
            f"`nmpc-gym train --algo {spec.kind}{variant} --env {env_id} {flag}`, or "
            f"give a model as {spec.kind}:PATH)")


def _first_run(spec: PolicySpec, env_id: str, zoo: str | Path | None) -> AgentRun:
    runs = agent_runs(spec, env_id, zoo)
    if not runs:
        raise FileNotFoundError(f"policy {spec.spec!r}: {missing_agent_hint(spec, env_id, zoo)}")
    return runs[0]


def policy_env_kwargs(spec: str | PolicySpec, env_id: str, zoo: str | Path | None = None
                      ) -> dict[str, Any]:
    """The ``gym.make(env_id, ...)`` keyword arguments the policy of ``spec`` needs: the
    interface a learned agent was trained with (:data:`AGENT_ENV_KWARGS`, e.g.
    ``{"control_steps": 10}``; of its lowest training seed), ``{}`` for the others."""
    spec = _as_spec(spec)
    if not spec.is_rl:
        return {}
    return dict(_first_run(spec, env_id, zoo).env_kwargs)


def _env_id(env: Any) -> str:
    spec = getattr(env, "spec", None)
    if spec is None or not getattr(spec, "id", None):
        raise ValueError("a learned policy needs an env made with gym.make (its spec names "
                         "the env id the agent was trained on)")
    return str(spec.id)


def _check_agent_env(spec: PolicySpec, run: AgentRun, env: Any, env_id: str) -> None:
    """``ValueError`` naming the kwargs when ``env`` lacks the agent's training interface."""
    base = env.unwrapped
    wrong = {k: v for k, v in run.env_kwargs if k in _ENV_ATTRS
             and getattr(base, _ENV_ATTRS[k], v) != v}
    if not wrong:
        return
    have = ", ".join(f"{k}={getattr(base, _ENV_ATTRS[k])!r}" for k in wrong)
    need = ", ".join(f"{k}={v!r}" for k, v in run.env_kwargs)
    raise ValueError(f"policy {spec.spec!r} was trained with {need}; this env ({env_id}) has "
                     f"{have}: make it with gym.make({env_id!r}, {need}) "
                     f"(policy_env_kwargs({spec.spec!r}, {env_id!r}))")


def _load_checked(path: Path, algo: str, env: Any, env_id: str) -> Any:
    """The trained agent of ``path`` through the store. A damaged or incomplete agent
    folder (a truncated or corrupted model zip, ``config.json`` or ``vecnormalize.pkl``,
    or a missing ``vecnormalize.pkl`` the agent was trained with) gives a ``ValueError``
    naming the file, what is wrong and how to recover."""
    import json
    import pickle
    import zipfile

    retrain = (f"retrain it with `nmpc-gym train --algo {algo} --env {env_id}` (or restore "
               "the agent's folder)")
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()  # reads every entry and checks its CRC
            names = archive.namelist()
    except Exception as exc:  # BadZipFile, zlib.error, EOFError, ... of a damaged zip
        raise ValueError(f"agent model {path} is not a readable zip archive (truncated or "
                         f"corrupted: {type(exc).__name__}: {exc}); {retrain}") from None
    if bad is not None:
        raise ValueError(f"agent model {path} is corrupted (entry {bad!r} fails its CRC "
                         f"check); {retrain}")
    missing = [n for n in ("data", "policy.pth") if n not in names]
    if missing:  # a truncated model.zip can open as the last .pth archive it holds
        raise ValueError(f"agent model {path} is truncated or corrupted, or not a "
                         f"stable-baselines3 model: it has no {' or '.join(missing)} entry "
                         f"({len(names)} other entries); {retrain}")
    config_file = path.parent / "config.json"
    config: Any = {}
    if config_file.is_file():
        try:
            config = json.loads(config_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"agent config {config_file} is not readable JSON (truncated "
                             f"or corrupted: {exc}); {retrain}") from None
        if not isinstance(config, dict):
            raise ValueError(f"agent config {config_file} must be a JSON object; {retrain}")
    named = config.get("vecnormalize")
    zoo_vn = path.parent / path.stem / "vecnormalize.pkl"  # the rl_zoo3 layout's place
    beside = path.parent / "vecnormalize.pkl"
    default_vn = zoo_vn if (path.parent / path.stem).is_dir() else beside
    vn_file = path.parent / named if isinstance(named, str) and named else default_vn
    if named and not vn_file.is_file():
        raise ValueError(f"agent {path} was trained with observation normalisation, but its "
                         f"statistics {vn_file} are missing (without them the agent would see "
                         f"unnormalised observations); {retrain}")
    if vn_file.is_file():
        try:
            with open(vn_file, "rb") as fh:
                vecnorm = pickle.load(fh)
        except Exception as exc:  # UnpicklingError, EOFError, ... of a damaged pickle
            raise ValueError(f"observation normalisation {vn_file} is not readable "
                             f"(truncated or corrupted: {type(exc).__name__}: {exc}); "
                             f"{retrain}") from None
        if not hasattr(vecnorm, "normalize_obs"):
            raise ValueError(f"{vn_file} does not hold a VecNormalize (got "
                             f"{type(vecnorm).__name__}); {retrain}")
    try:
        return _store().load_agent(path, algo=algo, env=env)
    except (FileNotFoundError, ValueError, RuntimeError):
        raise
    except Exception as exc:  # e.g. AssertionError("No data found") of a damaged model
        raise ValueError(f"agent model {path} could not be loaded ({type(exc).__name__}: "
                         f"{exc}); {retrain}") from None


def _learned(env: Any, spec: PolicySpec, run: AgentRun | None = None,
             zoo: str | Path | None = None) -> Any:
    """The trained agent of a learned spec (``run``: one of :func:`agent_runs`; default
    the first)."""
    env_id = _env_id(env)
    if run is None:
        run = _first_run(spec, env_id, zoo)
    _check_agent_env(spec, run, env, env_id)
    if run.zoo_run is None:
        return _load_checked(run.model_file, spec.kind, env, env_id)
    try:
        return _store().load_run(run.zoo_run, env)
    except (FileNotFoundError, ValueError, RuntimeError):
        raise
    except Exception as exc:  # a damaged model or statistics file
        raise ValueError(f"shipped agent {spec.agent} (seed {run.train_seed}) at "
                         f"{run.folder} could not be loaded ({type(exc).__name__}: "
                         f"{exc}); retrain it with `nmpc-gym train --algo {spec.kind} "
                         f"--env {env_id} --ship`") from None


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
        why = policy_unavailable(spec, plant)
        if why is not None:
            raise ValueError(f"policy {spec.spec!r}: {why}")
    if spec.is_rl:
        return _learned(env, spec, run, zoo)
    if spec.is_factory:
        return _checked(load_policy_factory(str(spec.path))(env), repr(spec.spec))
    return _checked(_KINDS[spec.kind].factory(env, spec), f"policy kind {spec.kind!r}")


def check_policy(spec: str | PolicySpec, env_id: str, *, zoo: str | Path | None = None
                 ) -> PolicySpec:
    """Check, without building it, that ``spec`` can be made for ``env_id``: a known
    spec, a kind the env's plant has, an importable factory, a learned agent with a
    model. Returns the parsed spec.

    :raises ValueError: if it cannot (the reason in the message).
    :raises FileNotFoundError: for a learned agent without a model.
    """
    from nmpc_gym.envs.registry import plant_of

    spec = _as_spec(spec)
    why = policy_unavailable(spec, plant_of(env_id))
    if why is not None:
        raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
    if spec.is_factory:
        load_policy_factory(str(spec.path))
    elif spec.is_rl:
        _first_run(spec, env_id, zoo)
    return spec

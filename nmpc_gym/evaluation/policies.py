"""The policies ``nmpc-gym evaluate`` evaluates: their ``--policy`` specs and factories.

A spec (see :mod:`nmpc_gym.evaluation.run` for the list) is parsed by :func:`parse_policy_spec`
into a :class:`PolicySpec`; :func:`policy_unavailable` says whether it can control a
plant and :func:`build_policy` makes the policy for an env (NMPC + EKF, the plant's
classical baseline, a trained SB3 agent, :class:`RandomPolicy` or :class:`ZeroPolicy`).

A learned policy has one or more trained models, each an :class:`AgentRun`
(:func:`agent_runs`): the shipped agents ``ppo``, ``sac``, ``td3`` and their residual
variants ``ppo-residual``, ``ppo-stack``, ... are every training seed of that agent in
the zoo (``nmpc_gym.training.zoo.zoo_runs``: ``agents_zoo/`` in the rl-baselines3-zoo layout,
residual variants under ``agents_zoo/residual/``, frame-stacked ones under
``agents_zoo/stack/``); ``ppo:PATH`` is the one model at ``PATH``. A run
carries its training seed, a fingerprint of its model file and the env keyword arguments
the agent was trained with that shape its interface (:data:`AGENT_ENV_KWARGS`:
observation, action, control_steps, reward, preview_steps, feedforward_params); the
evaluation env is made with those plus the scenario's plant (:mod:`nmpc_gym.evaluation.episodes`).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym.training.zoo as _zoo_layout

__all__ = [
    "AGENTS_ZOO",
    "AGENT_ENV_KWARGS",
    "NEURO_FUZZY_PLANT",
    "POLICY_KINDS",
    "RL_AGENTS",
    "RL_ALGOS",
    "RL_VARIANTS",
    "AgentRun",
    "PolicySpec",
    "RandomPolicy",
    "ZeroPolicy",
    "agent_runs",
    "build_policy",
    "controller_fingerprint",
    "missing_agent_hint",
    "model_fingerprint",
    "parse_policy_spec",
    "policy_unavailable",
]

#: The shipped trained agents (rl-baselines3-zoo layout, read through
#: ``nmpc_gym.training.zoo``), its
#: algorithms and the variants of its agents (agent name ``<algo>-<variant>``): the
#: store's own definitions (``nmpc_gym.training.zoo``, which needs no RL library to import).
AGENTS_ZOO = _zoo_layout.AGENTS_ZOO
RL_ALGOS = tuple(_zoo_layout.ALGO_NAMES)
RL_VARIANTS = tuple(v for v in _zoo_layout.VARIANTS if v)
#: The shipped agents' names (``nmpc_gym.training.zoo.agent_names()``).
RL_AGENTS = tuple(_zoo_layout.agent_names())
#: The env keyword arguments of an agent's training run that the evaluation env takes
#: over (the agent's interface to the env); the plant itself (friction, disturbance,
#: noise, params) is always the scenario's, the same for every policy of a scenario.
AGENT_ENV_KWARGS = ("observation", "action", "control_steps", "reward", "preview_steps",
                    "feedforward_params")
#: The plant the shipped neuro-fuzzy friction model of ``nmpc-nf`` was identified on.
NEURO_FUZZY_PLANT = "arm"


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


class RandomPolicy:
    """Uniform random actions in [-1, 1], reseeded with each episode's seed."""

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        self.action_dim = action_dim
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int) -> None:
        """Restart the random stream (called by :func:`run_episode` at each reset)."""
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Uniform random actions (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32), state


@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` spec.

    :param spec: the spec as given (the ``agent`` name in the results).
    :param kind: nmpc, nmpc-cg, nmpc-nf, baseline, random, zero, ppo, sac or td3 (the
        algorithm of an RL agent).
    :param path: the model of a user-trained agent (``None``: the shipped one).
    :param variant: the zoo variant of a shipped agent (``""`` or ``"residual"``).
    """

    spec: str
    kind: str
    path: str | None = None
    variant: str = ""

    @property
    def is_rl(self) -> bool:
        return self.kind in RL_ALGOS

    @property
    def is_shipped(self) -> bool:
        """A shipped agent of the zoo (all its training seeds), not a user's model."""
        return self.is_rl and self.path is None

    @property
    def agent(self) -> str:
        """The zoo agent name (``ppo``, ``ppo-residual``) or the policy kind."""
        return f"{self.kind}-{self.variant}" if self.variant else self.kind

    def model_path(self) -> Path:
        """The model zip of a user-trained agent (``ppo:PATH``): ``PATH`` itself, or in a
        folder the model its ``config.json`` names, ``model.zip``, or a run folder's
        ``<EnvName>.zip`` (rl-baselines3-zoo layout, ``<EnvName>_<exp id>/``)."""
        if not self.is_rl or self.path is None:
            raise ValueError(f"{self.spec!r} is not a user-trained RL agent (ALGO:PATH)")
        path = Path(self.path)
        if not path.is_dir():
            return path
        candidates = []
        named = _read_config(path / "config.json").get("model")
        if isinstance(named, str) and named:
            candidates.append(path / named)
        candidates.append(path / "model.zip")
        if "_" in path.name:
            candidates.append(path / (path.name.rsplit("_", 1)[0] + ".zip"))
        return next((c for c in candidates if c.is_file()), candidates[0])

    def label(self, plant: str | None = None) -> str:
        """A readable name for the reports (``plant``: the env's plant name, which names
        its classical baseline)."""
        if self.kind == "nmpc":
            return "NMPC+EKF (Gauss-Newton)"
        if self.kind == "nmpc-cg":
            return "NMPC+EKF (CG, paper)"
        if self.kind == "nmpc-nf":
            return "NMPC+EKF (neuro-fuzzy friction)"
        if self.kind in ADAPTIVE_NMPC:
            return ADAPTIVE_NMPC[self.kind][0]
        if self.kind == "baseline":
            from nmpc_gym.agents.baselines import baseline_for

            entry = baseline_for(plant) if plant is not None else None
            return "baseline" if entry is None else entry[0]
        if self.is_rl:
            return (self.kind.upper() + (f" ({self.variant})" if self.variant else "")
                    + ("" if self.path is None else f" ({self.path})"))
        return self.kind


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
POLICY_KINDS = (*NMPC_KINDS, "baseline", "random", "zero", *RL_AGENTS)


def parse_policy_spec(spec: str) -> PolicySpec:
    """Parse ``nmpc``, ``ppo``, ``sac:path/model.zip``, ...; ``ValueError`` otherwise."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"empty policy spec {spec!r}")
    kind, sep, path = spec.strip().partition(":")
    kind = kind.lower()
    if kind not in POLICY_KINDS:
        raise ValueError(
            f"unknown policy {spec!r}; known: {', '.join(POLICY_KINDS)} "
            f"(and ppo:PATH, sac:PATH, td3:PATH for a trained model)"
        )
    algo, _, variant = kind.partition("-") if kind in RL_AGENTS else (kind, "", "")
    if sep:
        if kind not in RL_ALGOS:
            raise ValueError(f"policy {kind!r} takes no path (got {spec!r}; a user's "
                             "model is ALGO:PATH, e.g. ppo:PATH, whatever its env kwargs)")
        if not path:
            raise ValueError(f"policy spec {spec!r} needs a model path after ':'")
        return PolicySpec(spec.strip(), kind, path)
    return PolicySpec(spec.strip(), algo, None, variant)


def policy_unavailable(spec: PolicySpec, plant: Any) -> str | None:
    """Why the policy of ``spec`` cannot control ``plant`` (a plant name or spec), or
    ``None`` when it can (RL models are checked when they are loaded)."""
    from nmpc_gym.agents.baselines import BASELINES, baseline_for
    from nmpc_gym.models.spec import get_plant

    name = get_plant(plant).name
    if spec.kind == "baseline" and baseline_for(name) is None:
        return (f"the plant {name!r} has no classical baseline (plants with one: "
                f"{sorted(BASELINES)}; add one with "
                "nmpc_gym.agents.baselines.register_baseline)")
    if spec.kind == "nmpc-nf" and name != NEURO_FUZZY_PLANT:
        return (f"nmpc-nf uses the shipped neuro-fuzzy friction model of the "
                f"{NEURO_FUZZY_PLANT!r} plant, not of {name!r}")
    if spec.kind in ADAPTIVE_NMPC and not get_plant(plant).adaptive_estimator:
        return (f"{spec.kind} needs the plant's adaptive_estimator (what its EKF "
                f"estimates beside the disturbance); the plant {name!r} has none")
    return None


def _load_rl_agent(path: Path, algo: str, env: gym.Env) -> Any:
    """The trained agent of ``path`` (a model zip, a run folder of the rl_zoo3 layout or an
    older folder holding ``model.zip``). A damaged or incomplete agent folder (a truncated or
    corrupted model zip, ``config.json`` or ``vecnormalize.pkl``, or a missing
    ``vecnormalize.pkl`` the agent was trained with) gives a ``ValueError`` naming the
    file, what is wrong and how to recover."""
    import json
    import pickle
    import zipfile

    load_agent = _train_module("rl").load_agent
    path = Path(path)
    if path.is_dir():  # a run folder <EnvName>_<id>/ holds <EnvName>.zip; older ones model.zip
        stem = path.name.rsplit("_", 1)[0] if "_" in path.name else ""
        zoo_model = path / f"{stem}.zip"
        path = zoo_model if stem and zoo_model.is_file() else path / "model.zip"
    if not path.is_file():
        raise FileNotFoundError(f"no agent model {path}")
    env_id = env.spec.id if getattr(env, "spec", None) is not None else None
    retrain = (f"retrain it with `nmpc-gym train --algo {algo}"
               f"{f' --env {env_id}' if env_id else ''}` (or restore the agent's folder)")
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
    default_vn = zoo_vn if (path.parent / path.stem).is_dir() else path.parent / "vecnormalize.pkl"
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
        return load_agent(path, algo=algo, env=env)
    except (FileNotFoundError, ValueError, RuntimeError):
        raise
    except Exception as exc:  # e.g. AssertionError("No data found") of a damaged model
        raise ValueError(f"agent model {path} could not be loaded ({type(exc).__name__}: "
                         f"{exc}); {retrain}") from None


def controller_fingerprint(spec: PolicySpec, plant: Any) -> str | None:
    """``"settings-<16 hex digits>"``: a hash of what an NMPC variant of ``spec`` builds
    itself from (the policy kind, the plant spec's ``nmpc_defaults``,
    ``estimator_defaults``, the ``adaptive_estimator`` of the adaptive variants and the
    nominal parameters), ``None`` for other policies. It is an episode's ``model`` (as a
    learned policy's model fingerprint is), so that retuned weights or covariances make
    the episodes run again instead of being reused from a results file; code changes are
    not tracked (start a new results file for those)."""
    if spec.kind not in NMPC_KINDS:
        return None
    import json

    from nmpc_gym.models.spec import get_plant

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
    :param zoo_run: the ``nmpc_gym.training.zoo.ZooRun`` of a shipped agent (``None``: a user's).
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


def _train_module(name: str) -> Any:
    """The module ``nmpc_gym.training.<name>``, or a ``RuntimeError`` naming the extra to
    install."""
    import importlib

    try:
        return importlib.import_module(f"nmpc_gym.training.{name}")
    except ImportError as exc:
        msg = str(exc)
        raise RuntimeError(msg if "nmpc_gym[rl]" in msg else
                           f"the RL agents need the rl extra: pip install "
                           f"'nmpc_gym[rl]' ({msg})") from None


def _zoo() -> Any:
    """The ``nmpc_gym.training.zoo`` module (see :func:`_train_module`)."""
    return _train_module("zoo")


def _read_config(path: Path) -> dict[str, Any]:
    """A run's ``config.json`` (``{}`` when it is missing or unreadable: a damaged one is
    reported with the retrain hint when the agent is loaded)."""
    import json

    if not path.is_file():
        return {}
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return config if isinstance(config, dict) else {}


def _user_run(spec: PolicySpec) -> AgentRun:
    """The one run of ``ALGO:PATH`` (a model zip, a folder holding ``model.zip`` or a run
    folder of the zoo layout): training seed and env kwargs from the ``config.json`` next
    to the model (``seed``, ``env_kwargs``) when it has them."""
    path = spec.model_path()
    if not path.is_file():
        raise FileNotFoundError(f"policy {spec.spec!r}: no model {path}")
    config = _read_config(path.parent / "config.json")
    seed = config.get("seed")
    seed = int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None
    kwargs = config.get("env_kwargs") if isinstance(config.get("env_kwargs"), dict) else {}
    return AgentRun(seed, path, model_fingerprint(path),
                    tuple(sorted(_interface_kwargs(kwargs).items())), config)


def agent_runs(spec: PolicySpec, env_id: str, zoo: str | Path | None = None
               ) -> list[AgentRun]:
    """The trained models of an RL spec for ``env_id``, sorted by training seed: every
    shipped training seed of a zoo agent (``nmpc_gym.training.zoo.zoo_runs`` under ``zoo``, default
    :data:`AGENTS_ZOO`; ``[]`` when none is shipped), or the one model of ``ALGO:PATH``
    (``FileNotFoundError`` when it is missing)."""
    if not spec.is_rl:
        raise ValueError(f"{spec.spec!r} is not an RL agent")
    if spec.path is not None:
        return [_user_run(spec)]
    root = Path(zoo) if zoo is not None else AGENTS_ZOO
    runs = []
    for r in _zoo().zoo_runs(spec.agent, env_id, root=root):
        runs.append(AgentRun(int(r.seed), Path(r.model_file), model_fingerprint(r.model_file),
                             tuple(sorted(_interface_kwargs(r.env_kwargs).items())),
                             dict(r.config or {}), r))
    return sorted(runs, key=lambda r: r.train_seed)


def missing_agent_hint(spec: PolicySpec, env_id: str, zoo: str | Path | None = None) -> str:
    """Why a shipped agent has no run for ``env_id`` and how to make one (the zoo named
    as given, ``agents_zoo/`` for the default one: the text goes into the reports)."""
    where = "agents_zoo/" if zoo is None or Path(zoo) == AGENTS_ZOO else str(zoo)
    flag = "--ship" if zoo is None or Path(zoo) == AGENTS_ZOO else f"-f {zoo}"
    variant = f" --variant {spec.variant}" if spec.variant else ""
    return (f"no shipped {spec.agent} agent for {env_id} in {where} (train one with "
            f"`nmpc-gym train --algo {spec.kind}{variant} --env {env_id} {flag}`, or "
            f"give a model as {spec.kind}:PATH)")


def build_policy(spec: PolicySpec, env: gym.Env, env_id: str, run: AgentRun | None = None
                 ) -> tuple[Any, int | None]:
    """The policy of ``spec`` for ``env`` and its training seed (RL agents; else None).

    ``run``: the trained model of an RL spec (one of :func:`agent_runs`); default: the
    first one (the lowest training seed of a shipped agent, the model of ``ALGO:PATH``).
    The env must have the run's env kwargs (``ValueError`` from the space checks
    otherwise).

    Raises ``ValueError`` for a policy the env's plant has none of (``baseline``,
    ``nmpc-nf``) and for a model trained on another env or with other spaces,
    ``FileNotFoundError`` for a missing model and ``RuntimeError`` when the RL extra is
    not installed."""
    plant = env.unwrapped.plant_spec
    why = policy_unavailable(spec, plant)
    if why is not None:
        raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
    nu = int(env.action_space.shape[0])
    if spec.kind in NMPC_KINDS:
        from nmpc_gym.agents import NMPCPolicy

        if spec.kind == "nmpc":
            return NMPCPolicy.for_env(env), None
        if spec.kind in ADAPTIVE_NMPC:
            from nmpc_gym.agents.estimator_settings import adaptive_settings

            _, parameters, noise = ADAPTIVE_NMPC[spec.kind]
            est = adaptive_settings(plant, parameters=parameters, noise=noise)
            return NMPCPolicy.for_env(env, estimator=est), None
        if spec.kind == "nmpc-cg":
            return NMPCPolicy.for_env(env, method="cg"), None
        from nmpc_gym.models.friction import load_shipped_neuro_fuzzy_friction
        from nmpc_gym.models.spec import get_plant

        eps = get_plant(NEURO_FUZZY_PLANT).controller_friction().smoothing_velocity
        return NMPCPolicy.for_env(env, friction=load_shipped_neuro_fuzzy_friction(eps)), None
    if spec.kind == "baseline":
        from nmpc_gym.agents.baselines import baseline_for

        return baseline_for(plant.name)[1](env), None
    if spec.kind == "random":
        return RandomPolicy(nu), None
    if spec.kind == "zero":
        return ZeroPolicy(nu), None
    if run is None:
        runs = agent_runs(spec, env_id)
        if not runs:
            raise FileNotFoundError(f"policy {spec.spec!r}: {missing_agent_hint(spec, env_id)}")
        run = runs[0]
    if run.zoo_run is not None:
        try:
            agent = _zoo().load_run(run.zoo_run, env)
        except (FileNotFoundError, ValueError, RuntimeError):
            raise
        except Exception as exc:  # a damaged model or statistics file
            raise ValueError(f"shipped agent {spec.agent} (seed {run.train_seed}) at "
                             f"{run.folder} could not be loaded ({type(exc).__name__}: "
                             f"{exc}); retrain it with nmpc_gym.training.zoo") from None
        return agent, run.train_seed
    agent = _load_rl_agent(run.model_file, spec.kind, env)
    return agent, run.train_seed

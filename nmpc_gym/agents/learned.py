"""The learned policies of the registry (:mod:`nmpc_gym.agents.registry`): the trained
models of a shipped agent or of ``ALGO:PATH`` (:func:`agent_runs`, one :class:`AgentRun`
each), why a shipped agent is missing and how to train it (:func:`missing_agent_hint`),
and loading one for an env with its checks: the env must have the agent's training
interface (:data:`AGENT_ENV_KWARGS`), and a damaged or incomplete agent folder gives a
``ValueError`` naming the file and how to recover. Trained agents are read only through
the store (:mod:`nmpc_gym.agents.store`, the rl_zoo3 layout).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nmpc_gym.agents.policy_specs import (
    PolicySpec,
    _as_spec,
    _default_zoo,
    _store,
    model_fingerprint,
)

__all__ = [
    "AGENT_ENV_KWARGS",
    "AgentRun",
    "agent_runs",
    "missing_agent_hint",
]

#: The env keyword arguments of an agent's training run that its env must have (the
#: agent's interface to the env); the plant itself (friction, disturbance, noise,
#: params) is whatever the caller's env has.
AGENT_ENV_KWARGS = ("observation", "action", "control_steps", "reward", "preview_steps",
                    "feedforward_params")
#: The env attribute of each interface kwarg that an agent's env is checked against.
_ENV_ATTRS = {"observation": "observation_mode", "action": "action_mode",
              "control_steps": "control_steps", "preview_steps": "preview_steps"}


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
    (:func:`nmpc_gym.agents.agent_loading.agent_info`: rl_zoo3's files, else ``config.json``)."""
    path = spec.model_path()
    if not path.is_file():
        raise FileNotFoundError(f"policy {spec.spec!r}: no model {path}")
    try:
        info = _store("agent_loading").agent_info(spec.path)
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
        layout = _store("zoo_layout")
        return (f"no shipped {spec.agent} agent for {env_id}: this installation has no zoo "
                f"of shipped agents (they live in a checkout's agents_zoo/); give one with "
                f"--zoo PATH or the environment variable {layout.ZOO_ENV_VAR}, or give a "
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
        return _store("agent_loading").load_agent(path, algo=algo, env=env)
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
        return _store("agent_loading").load_run(run.zoo_run, env)
    except (FileNotFoundError, ValueError, RuntimeError):
        raise
    except Exception as exc:  # a damaged model or statistics file
        raise ValueError(f"shipped agent {spec.agent} (seed {run.train_seed}) at "
                         f"{run.folder} could not be loaded ({type(exc).__name__}: "
                         f"{exc}); retrain it with `nmpc-gym train --algo {spec.kind} "
                         f"--env {env_id} --ship`") from None

"""The store of trained RL agents, in the rl-baselines3-zoo layout.

The shipped agents live in ``agents_zoo/`` (:data:`AGENTS_ZOO`), laid out exactly as
``rl_zoo3`` writes and reads them, so ::

    python -m rl_zoo3.enjoy --algo ppo --env nmpc_gym/MobileRobot-v0 --gym-packages nmpc_gym \\
        -f agents_zoo --exp-id 1 -n 1000 --no-render

runs the shipped PPO agent of the robot (training seed ``s`` is exp id ``s + 1``).
Agents trained with other env arguments than the plain ones (a *variant*, e.g. the
residual-action agents, ``gym.make(..., action="residual")``, or other hyperparameters, the
frame-stacked agents' ``frame_stack: 4``) live in a subfolder of the same layout
(:data:`VARIANTS`; ``-f agents_zoo/residual``, ``-f agents_zoo/stack``). One run of ``algo`` on
``env_id`` with training seed ``s`` is the folder::

    <root>/<variant>/<algo>/<EnvName>_<s + 1>/      (EnvName: env_id with "/" -> "-",
        <EnvName>.zip                                 e.g. nmpc_gym-MobileRobot-v0)
        <EnvName>/config.yml      hyperparameters (rl_zoo3's saved_hyperparams)
        <EnvName>/args.yml        the run's arguments; ``env_kwargs`` rebuilds its env
        <EnvName>/vecnormalize.pkl  VecNormalize statistics (observations, rewards)
        <EnvName>/command.txt     the command that made it
        config.json               this project's record: versions, budget, wall time, ...
        evaluations.npz           SB3 EvalCallback learning curve
        progress.csv              SB3's training log
        <i>.monitor.csv           the training episodes of sub-env i

``nmpc-gym train`` writes such runs (a run folder appears only once complete: it is
trained in a hidden ``.<EnvName>_<id>.partial`` folder next to it and renamed into place
with all its files); ``nmpc-gym train-sweep`` trains the shipped set. This module reads
them; it needs numpy and PyYAML, and :func:`load_run` the rl extra (torch,
stable-baselines3).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym

    from nmpc_gym.training.rl import LoadedAgent

__all__ = [
    "AGENTS_ZOO",
    "ALGO_NAMES",
    "VARIANTS",
    "VARIANT_ENV_KWARGS",
    "VARIANT_HYPERPARAMS",
    "ZooRun",
    "agent_name",
    "agent_names",
    "env_name",
    "is_complete",
    "learning_curve",
    "load_run",
    "parse_agent",
    "read_yaml",
    "run_files",
    "run_folder",
    "staging_folder",
    "zoo_runs",
]

#: The shipped agents' store (``<repo>/agents_zoo``).
AGENTS_ZOO = Path(__file__).resolve().parents[2] / "agents_zoo"
#: The algorithms of the store.
ALGO_NAMES = ("ppo", "sac", "td3")
#: Agent-name suffix -> subfolder of the store holding that variant ("" = the plain agents).
VARIANTS: dict[str, str] = {"": "", "residual": "residual", "stack": "stack"}
#: The ``gym.make`` keyword arguments that make each variant.
VARIANT_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "": {}, "residual": {"action": "residual"}, "stack": {}}
#: The hyperparameters each variant sets over its algorithm's file (rl-zoo keys, saved in
#: the run's ``config.yml`` so that ``rl_zoo3.enjoy`` rebuilds the same env stack):
#: ``stack`` gives a memoryless MLP policy the last 4 observations (``VecFrameStack`` on
#: the normalised observations, oldest first, zeros before the episode's first).
VARIANT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "": {}, "residual": {}, "stack": {"frame_stack": 4}}
#: The project's record of a run, written last: a run without it is not complete.
CONFIG_JSON = "config.json"


def agent_names() -> tuple[str, ...]:
    """Every agent name: ``("ppo", "sac", "td3", "ppo-residual", "sac-residual", ...)``."""
    return tuple(agent_name(algo, v) for v in VARIANTS for algo in ALGO_NAMES)


def agent_name(algo: str, variant: str = "") -> str:
    """``("ppo", "")`` -> ``"ppo"``; ``("ppo", "residual")`` -> ``"ppo-residual"``."""
    return f"{algo}-{variant}" if variant else algo


def parse_agent(agent: str) -> tuple[str, str]:
    """``"ppo-residual"`` -> ``("ppo", "residual")``; ``"sac"`` -> ``("sac", "")``.

    Raises ``ValueError`` for an unknown algorithm or variant."""
    if not isinstance(agent, str):
        raise TypeError(f"an agent is named by a string, got {agent!r}")
    algo, _, variant = agent.strip().lower().partition("-")
    if algo not in ALGO_NAMES:
        raise ValueError(f"unknown agent {agent!r}: the algorithm must be one of "
                         f"{list(ALGO_NAMES)} (agents: {list(agent_names())})")
    if variant not in VARIANTS:
        raise ValueError(f"unknown agent {agent!r}: the variant must be one of "
                         f"{[v for v in VARIANTS if v]} or none (agents: {list(agent_names())})")
    return algo, variant


def env_name(env_id: str) -> str:
    """rl_zoo3's folder name of an env id (``huggingface_sb3.EnvironmentName``):
    ``nmpc_gym/MobileRobot-v0`` -> ``nmpc_gym-MobileRobot-v0``."""
    name = env_id.replace("/", "-")
    if ":" in name:  # "module:Env-v0" ids: rl_zoo3 keeps what follows the colon
        parts = name.split(":")
        if len(parts) != 2:
            raise ValueError(f"env id {env_id!r} has more than one colon")
        name = parts[1]
    return name


def _variant_root(root: Path | str, variant: str) -> Path:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; known: {list(VARIANTS)}")
    root = Path(root)
    return root / VARIANTS[variant] if VARIANTS[variant] else root


def run_folder(root: Path | str, algo: str, env_id: str, seed: int, variant: str = "") -> Path:
    """``<root>/<variant>/<algo>/<EnvName>_<seed + 1>`` (rl_zoo3's ``--exp-id seed + 1``)."""
    if int(seed) < 0:
        raise ValueError(f"a training seed is >= 0 (exp id seed + 1), got {seed}")
    return _variant_root(root, variant) / algo / f"{env_name(env_id)}_{int(seed) + 1}"


def staging_folder(folder: Path) -> Path:
    """Where the run of ``folder`` is trained until it is complete (hidden from rl_zoo3's
    ``<EnvName>_<id>`` listing): ``<parent>/.<name>.partial``."""
    return folder.with_name(f".{folder.name}.partial")


def run_files(folder: Path | str, env_id: str) -> dict[str, Path]:
    """The files of the run in ``folder`` by role: ``model``, ``config_yml``, ``args_yml``,
    ``vecnormalize``, ``command``, ``config_json``, ``evaluations``, ``progress``."""
    folder = Path(folder)
    name = env_name(env_id)
    params = folder / name
    return {
        "model": folder / f"{name}.zip",
        "params": params,
        "config_yml": params / "config.yml",
        "args_yml": params / "args.yml",
        "vecnormalize": params / "vecnormalize.pkl",
        "command": params / "command.txt",
        "config_json": folder / CONFIG_JSON,
        "evaluations": folder / "evaluations.npz",
        "progress": folder / "progress.csv",
    }


def read_yaml(path: Path | str) -> Any:
    """A YAML file written by this project or by rl_zoo3 (whose ``args.yml`` and
    ``config.yml`` hold ``OrderedDict`` tags), without running arbitrary constructors."""
    import yaml

    class _Loader(yaml.SafeLoader):
        pass

    def _ordered(loader: yaml.Loader, node: yaml.Node) -> dict:
        # !!python/object/apply:collections.OrderedDict [[[key, value], ...]]
        seq = loader.construct_sequence(node, deep=True)
        pairs = seq[0] if seq else []
        return {k: v for k, v in pairs}

    _Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict",
                            _ordered)
    with open(path, encoding="utf-8") as f:
        return yaml.load(f, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass


def _normalizes(config_yml: dict[str, Any]) -> bool:
    norm = config_yml.get("normalize", False)
    if isinstance(norm, str):
        return norm.strip() not in ("", "False", "false", "None", "{}")
    return bool(norm)


def is_complete(folder: Path | str, env_id: str) -> bool:
    """Whether ``folder`` holds a complete run: its model, ``config.yml``, ``args.yml``,
    ``config.json`` and (when its hyperparameters normalise) ``vecnormalize.pkl``."""
    files = run_files(folder, env_id)
    if not all(files[k].is_file() for k in ("model", "config_yml", "args_yml", "config_json")):
        return False
    try:
        cfg = read_yaml(files["config_yml"]) or {}
        record = json.loads(files["config_json"].read_text(encoding="utf-8"))
    except Exception:  # a damaged or unreadable file: not a complete run
        return False
    if not isinstance(record, dict) or not record.get("complete", False):
        return False
    return not (isinstance(cfg, dict) and _normalizes(cfg)) or files["vecnormalize"].is_file()


@dataclass(frozen=True)
class ZooRun:
    """One complete run of the store."""

    agent: str
    """Agent name: ``"ppo"`` or ``"ppo-residual"``."""
    algo: str
    """Algorithm: ``"ppo"``, ``"sac"`` or ``"td3"``."""
    variant: str
    """``""`` (plain) or ``"residual"``."""
    env_id: str
    """Env id, e.g. ``"nmpc_gym/Crane-v0"``."""
    seed: int
    """Training seed (rl_zoo3 exp id ``seed + 1``)."""
    folder: Path
    """The run's folder (rl_zoo3 layout)."""
    model_file: Path
    """``<folder>/<EnvName>.zip``."""
    env_kwargs: dict = field(default_factory=dict)
    """``gym.make`` keyword arguments the agent was trained with (from its ``args.yml``),
    e.g. ``{"action": "residual", "control_steps": 10}``."""
    n_timesteps: int = 0
    """Env steps trained."""
    config: dict = field(default_factory=dict)
    """The project's ``config.json`` of the run (versions, command, wall time, ...)."""

    @property
    def exp_id(self) -> int:
        """rl_zoo3's ``--exp-id`` of the run."""
        return self.seed + 1

    @property
    def vecnormalize_file(self) -> Path | None:
        """The run's ``VecNormalize`` statistics, ``None`` when it has none."""
        path = run_files(self.folder, self.env_id)["vecnormalize"]
        return path if path.is_file() else None


def _read_run(folder: Path, algo: str, variant: str, env_id: str) -> ZooRun | None:
    if not is_complete(folder, env_id):
        return None
    files = run_files(folder, env_id)
    try:
        config = json.loads(files["config_json"].read_text(encoding="utf-8"))
        args = read_yaml(files["args_yml"]) or {}
    except (OSError, ValueError):
        return None
    exp_id = int(folder.name.rsplit("_", 1)[1])
    seed = int(config.get("seed", exp_id - 1))
    if seed + 1 != exp_id:  # a folder renamed by hand: the folder name is what rl_zoo3 uses
        return None
    env_kwargs = args.get("env_kwargs") if isinstance(args, dict) else None
    return ZooRun(agent=agent_name(algo, variant), algo=algo, variant=variant, env_id=env_id,
                  seed=seed, folder=folder, model_file=files["model"],
                  env_kwargs=dict(env_kwargs or {}),
                  n_timesteps=int(config.get("num_timesteps_done",
                                             config.get("n_timesteps", 0))),
                  config=config)


def zoo_runs(agent: str, env_id: str, root: Path | str = AGENTS_ZOO) -> list[ZooRun]:
    """The complete runs of ``agent`` (``"ppo"``, ``"td3-residual"``, ...) on ``env_id``
    in the store ``root``, sorted by training seed; ``[]`` when there are none."""
    algo, variant = parse_agent(agent)
    base = _variant_root(root, variant) / algo
    if not base.is_dir():
        return []
    name = env_name(env_id)
    runs = []
    for folder in base.glob(f"{name}_[0-9]*"):
        suffix = folder.name[len(name) + 1:]
        if not folder.is_dir() or not suffix.isdigit() or int(suffix) < 1:
            continue
        run = _read_run(folder, algo, variant, env_id)
        if run is not None:
            runs.append(run)
    return sorted(runs, key=lambda r: r.seed)


def load_run(run: ZooRun, env: gym.Env | None = None, device: str = "cpu") -> LoadedAgent:
    """The trained agent of ``run`` with its ``VecNormalize`` observation statistics
    (``predict()`` normalises the observations as in training).

    :param env: when given, the agent must fit it: the same observation and action spaces,
        and (where the env tells them) the same env id, observation, action and control
        modes as the run's ``env_kwargs``; a mismatch raises ``ValueError``.
    """
    from nmpc_gym.training.rl import load_agent

    return load_agent(run.folder, algo=run.algo, env=env, device=device)


def learning_curve(run: ZooRun) -> tuple[np.ndarray, np.ndarray]:
    """``(timesteps, mean evaluation return)`` of ``run`` from its ``evaluations.npz``
    (deterministic returns on the run's evaluation episodes; empty arrays if it has none)."""
    path = run_files(run.folder, run.env_id)["evaluations"]
    if not path.is_file():
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    with np.load(path) as data:
        steps = np.asarray(data["timesteps"], dtype=np.int64).reshape(-1)
        results = np.asarray(data["results"], dtype=float)
    means = results.reshape(len(steps), -1).mean(axis=1) if len(steps) else np.zeros(0)
    return steps, means

"""The one store of trained RL agents: rl-baselines3-zoo's layout, any of its algorithms.

An agent zoo is a folder laid out as ``rl_zoo3`` writes and reads it: the shipped agents
(:data:`AGENTS_ZOO`, ``agents_zoo/`` of a checkout), the runs of ``nmpc-gym train`` and
*any* log folder of ``python -m rl_zoo3.train -f FOLDER``. So ::

    python -m rl_zoo3.enjoy --algo ppo --env nmpc_gym/MobileRobot-v0 --gym-packages nmpc_gym \\
        -f agents_zoo --exp-id 1 -n 1000 --no-render

replays the shipped PPO agent of the robot, and :func:`zoo_runs` / :func:`load_run` read a
run that ``rl_zoo3.train`` wrote. One run of ``algo`` on ``env_id`` is the folder::

    <root>/[<variant>/]<algo>/<EnvName>_<exp id>/  (EnvName: env_id with "/" -> "-",
        <EnvName>.zip                                 e.g. nmpc_gym-MobileRobot-v0)
        <EnvName>/config.yml      hyperparameters (rl_zoo3's saved_hyperparams)
        <EnvName>/args.yml        the run's arguments (``seed``, ``env_kwargs``, ...)
        <EnvName>/vecnormalize.pkl  VecNormalize statistics (observations, rewards)
        config.json               this project's record (only in runs of ``nmpc-gym
                                  train``: versions, budget, wall time, ``complete``)
        evaluations.npz           SB3 EvalCallback learning curve

The model of a run is chosen by ``rl_zoo3.enjoy``'s rules: ``<EnvName>.zip``, else
``best_model.zip``, else the newest ``rl_model_<steps>_steps.zip``. A run of ``nmpc-gym
train`` (training seed ``s`` is exp id ``s + 1``) counts only once its ``config.json``
says it is complete; a run of ``rl_zoo3.train`` once it has a model. Agents trained with
other env arguments than the plain ones (a *variant*: the residual-action agents,
``gym.make(..., action="residual")``, the frame-stacked ``frame_stack: 4`` ones) live in a
subfolder of the same layout (:data:`VARIANTS`; agent names ``ppo-residual``,
``ppo-stack``).

**Trust.** Model zips and ``vecnormalize.pkl`` are pickles: loading one runs the code it
names. Load agent folders only from sources you trust. The file names a ``config.json``
gives (``model``, ``vecnormalize``) are resolved inside the agent's folder only.

Importing this module needs numpy alone (PyYAML to read runs); :func:`load_agent`,
:func:`algo_class` and :data:`ALGO_NAMES` need the rl extra (``pip install
'nmpc_gym[rl]'``: torch, stable-baselines3, sb3_contrib, rl_zoo3).
"""

from __future__ import annotations

import json
import os
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize

__all__ = [
    "AGENTS_ZOO",
    "ALGO_NAMES",  # noqa: F822 - computed on first use (module __getattr__)
    "CONFIG_JSON",
    "RL_EXTRA",
    "SHIPPED_ALGOS",
    "SHIPPED_ENV_IDS",
    "SHIPPED_SEEDS",
    "SHIPPED_SET",
    "VARIANTS",
    "ZOO_ALGOS",
    "VARIANT_ENV_KWARGS",
    "VARIANT_HYPERPARAMS",
    "ZOO_ENV_VAR",
    "LoadedAgent",
    "ZooRun",
    "agent_name",
    "agent_names",
    "algo_class",
    "import_rl_zoo3",
    "default_zoo",
    "env_name",
    "frame_stack",
    "is_complete",
    "learning_curve",
    "load_agent",
    "load_run",
    "model_path",
    "parse_agent",
    "read_record",
    "read_yaml",
    "require_zoo",
    "run_files",
    "run_folder",
    "saved_env_kwargs",
    "AgentInfo",
    "agent_info",
    "staging_folder",
    "zoo_runs",
]

#: The checkout's store of the shipped agents (``<checkout>/agents_zoo``; it exists in a
#: checkout or an editable install, not in a wheel: see :func:`default_zoo`).
AGENTS_ZOO = Path(__file__).resolve().parents[2] / "agents_zoo"
#: The environment variable naming the agent zoo (:func:`default_zoo`).
ZOO_ENV_VAR = "NMPC_GYM_ZOO"
#: How to install what loading an agent needs.
RL_EXTRA = "pip install 'nmpc_gym[rl]'"
#: The algorithms of the shipped agents (the agent names of :func:`agent_names`).
SHIPPED_ALGOS = ("ppo", "sac", "td3")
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
#: The shipped training set, what ``nmpc-gym train-sweep`` trains into ``agents_zoo/``:
#: ``(algo, variant, env ids)`` in priority order, each with the seeds
#: :data:`SHIPPED_SEEDS`; the leaderboard notes a missing member.
SHIPPED_ENV_IDS = ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0")
SHIPPED_SEEDS = (0, 1, 2)
SHIPPED_SET: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("ppo", "", SHIPPED_ENV_IDS), ("ppo", "residual", SHIPPED_ENV_IDS),
    ("sac", "", SHIPPED_ENV_IDS), ("td3", "", SHIPPED_ENV_IDS),
    ("ppo", "stack", SHIPPED_ENV_IDS[:2]))
#: The project's record of a run, written last: a run of ``nmpc-gym train`` without it
#: is not complete.
CONFIG_JSON = "config.json"
#: rl_zoo3's checkpoint names (``CheckpointCallback(name_prefix="rl_model")``).
_CHECKPOINT_RE = re.compile(r"rl_model_(\d+)_steps\.zip")
#: Env keyword argument -> the env attribute that holds it: what an agent's interface to
#: the env is made of (beyond the spaces), checked by :func:`load_agent`.
_ENV_MODES = {"observation": "observation_mode", "action": "action_mode",
              "control_steps": "control_steps", "preview_steps": "preview_steps"}

#: rl_zoo3's algorithm names (``rl_zoo3.utils.ALGOS`` of rl_zoo3 2.9; a test compares the
#: two) -> ``(module, class)``. Read here instead of importing rl_zoo3: its import patches
#: Gymnasium's ``TimeLimit`` for the whole process (``rl_zoo3.gym_patches``), and it
#: imports torch.
ZOO_ALGOS: dict[str, tuple[str, str]] = {
    "a2c": ("stable_baselines3", "A2C"), "ddpg": ("stable_baselines3", "DDPG"),
    "dqn": ("stable_baselines3", "DQN"), "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"), "td3": ("stable_baselines3", "TD3"),
    "ars": ("sb3_contrib", "ARS"), "crossq": ("sb3_contrib", "CrossQ"),
    "qrdqn": ("sb3_contrib", "QRDQN"), "tqc": ("sb3_contrib", "TQC"),
    "trpo": ("sb3_contrib", "TRPO"), "ppo_lstm": ("sb3_contrib", "RecurrentPPO"),
}

_sbx_names: tuple[str, ...] | None = None


def _sbx_algos() -> tuple[str, ...]:
    """SBX's algorithms as ``sbx_<name>`` where sbx is installed (rl_zoo3 2.x itself does
    not list SBX, stable-baselines3 in Jax); ``()`` without it."""
    global _sbx_names
    if _sbx_names is None:
        import importlib.util

        names: list[str] = []
        if importlib.util.find_spec("sbx") is not None:
            import sbx

            for name in getattr(sbx, "__all__", ()):
                cls = getattr(sbx, name, None)
                if isinstance(cls, type) and hasattr(cls, "load"):
                    names.append(f"sbx_{name.lower()}")
        _sbx_names = tuple(names)
    return _sbx_names


def _algo_table() -> dict[str, tuple[str, str]]:
    """Every loadable algorithm name -> ``(module, class)``."""
    table = dict(ZOO_ALGOS)
    for name in _sbx_algos():
        table[name] = ("sbx", name)
    return table


def import_rl_zoo3(module: str = "rl_zoo3") -> Any:
    """The rl_zoo3 module ``module``, imported without rl_zoo3's process-wide replacement of
    Gymnasium's ``TimeLimit`` (``rl_zoo3.gym_patches``, for old gym versions; it adds a
    ``TimeLimit.truncated`` info key to every env made afterwards, in this process): the
    originals are put back once rl_zoo3 is imported. ``ImportError`` naming the extra
    without it."""
    import importlib

    import gymnasium.envs.registration
    import gymnasium.wrappers
    import gymnasium.wrappers.common

    places = (gymnasium.wrappers, gymnasium.wrappers.common, gymnasium.envs.registration)
    saved = [(place, place.__dict__.get("TimeLimit")) for place in places]
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{module} needs the rl extra: {RL_EXTRA} ({exc})") from exc
    finally:
        for place, original in saved:
            if original is not None:
                place.TimeLimit = original
            else:  # rl_zoo3 added a name the module did not have
                place.__dict__.pop("TimeLimit", None)


def __getattr__(name: str) -> Any:
    # ALGO_NAMES is computed on first use: SBX is looked for only then
    if name == "ALGO_NAMES":
        return tuple(_algo_table())
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def algo_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 (or sb3_contrib, SBX) class of the rl_zoo3 algorithm ``name`` (``"ppo"``,
    ``"ppo_lstm"``, ``"tqc"``, ...).

    :raises ValueError: for a name rl_zoo3 does not know (the message lists those it does).
    :raises ImportError: without the rl extra.
    """
    if not isinstance(name, str):
        raise TypeError(f"an algorithm is named by a string, got {name!r}")
    table = _algo_table()
    key = name.strip().lower()
    if key not in table:
        raise ValueError(f"unknown algorithm {name!r}; rl_zoo3 knows {sorted(table)} "
                         f"(installed with {RL_EXTRA})")
    module, cls_name = table[key]
    import importlib

    try:
        lib = importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"the algorithm {key!r} needs {module}: {RL_EXTRA} ({exc})") \
            from exc
    if module == "sbx":  # sbx_<name>: the class of that lower-case name
        return next(getattr(lib, n) for n in lib.__all__ if f"sbx_{n.lower()}" == key)
    return getattr(lib, cls_name)


def _known_algo(algo: str) -> bool:
    return algo in SHIPPED_ALGOS or algo in _algo_table()


# ---------------------------------------------------------------------------- the zoo
def default_zoo() -> Path | None:
    """The agent zoo: the folder the environment variable ``NMPC_GYM_ZOO`` names if it is
    set, else the checkout's ``agents_zoo/`` (:data:`AGENTS_ZOO`) when it exists, else
    ``None`` (an installed package ships no agents)."""
    named = os.environ.get(ZOO_ENV_VAR, "").strip()
    if named:
        return Path(named).expanduser()
    return AGENTS_ZOO if AGENTS_ZOO.is_dir() else None


def require_zoo(root: Path | str | None = None) -> Path:
    """``root``, else :func:`default_zoo`; ``FileNotFoundError`` saying how to give one
    when there is none (or it is not a folder)."""
    zoo = Path(root) if root is not None else default_zoo()
    hint = (f"give one with --zoo PATH or the environment variable {ZOO_ENV_VAR}=PATH (a "
            "folder in rl_zoo3's layout, e.g. a log folder of `python -m rl_zoo3.train -f "
            "PATH`, or the agents_zoo/ of a checkout)")
    if zoo is None:
        raise FileNotFoundError(f"no agent zoo: this installation has no agents_zoo/ folder "
                                f"and {ZOO_ENV_VAR} is not set; {hint}")
    if not zoo.is_dir():
        raise FileNotFoundError(f"the agent zoo {zoo} is not a folder; {hint}")
    return zoo


def agent_names() -> tuple[str, ...]:
    """Every shipped agent name: ``("ppo", "sac", "td3", "ppo-residual", ...)``."""
    return tuple(agent_name(algo, v) for v in VARIANTS for algo in SHIPPED_ALGOS)


def agent_name(algo: str, variant: str = "") -> str:
    """``("ppo", "")`` -> ``"ppo"``; ``("ppo", "residual")`` -> ``"ppo-residual"``."""
    return f"{algo}-{variant}" if variant else algo


def parse_agent(agent: str) -> tuple[str, str]:
    """``"ppo-residual"`` -> ``("ppo", "residual")``; ``"ppo_lstm"`` -> ``("ppo_lstm", "")``.

    The algorithm is any of :data:`ALGO_NAMES`. Raises ``ValueError`` for an unknown
    algorithm or variant."""
    if not isinstance(agent, str):
        raise TypeError(f"an agent is named by a string, got {agent!r}")
    algo, _, variant = agent.strip().lower().partition("-")
    if not _known_algo(algo):
        raise ValueError(f"unknown agent {agent!r}: the algorithm must be one of rl_zoo3's "
                         f"{sorted(_algo_table())} (shipped agents: {list(agent_names())})")
    if variant not in VARIANTS:
        raise ValueError(f"unknown agent {agent!r}: the variant must be one of "
                         f"{[v for v in VARIANTS if v]} or none (agents: {list(agent_names())})")
    return algo, variant


# ---------------------------------------------------------------------------- the layout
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
    """``<root>/<variant>/<algo>/<EnvName>_<seed + 1>`` (rl_zoo3's ``--exp-id seed + 1``).

    Not rl_zoo3's ``get_latest_run_id() + 1``: a run of ``nmpc-gym train`` has its folder
    before it starts, so that it can be locked, resumed or skipped as done."""
    if int(seed) < 0:
        raise ValueError(f"a training seed is >= 0 (exp id seed + 1), got {seed}")
    return _variant_root(root, variant) / algo / f"{env_name(env_id)}_{int(seed) + 1}"


def staging_folder(folder: Path) -> Path:
    """Where the run of ``folder`` is trained until it is complete (hidden from rl_zoo3's
    ``<EnvName>_<id>`` listing): ``<parent>/.<name>.partial``."""
    return folder.with_name(f".{folder.name}.partial")


def run_files(folder: Path | str, env_id: str) -> dict[str, Path]:
    """The files of the run in ``folder`` by role: ``model``, ``params``, ``config_yml``,
    ``args_yml``, ``vecnormalize``, ``command``, ``config_json``, ``evaluations``,
    ``progress``."""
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
        try:
            return yaml.load(f, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
        except yaml.YAMLError as exc:
            raise ValueError(f"{path} is not valid YAML (truncated or edited by hand: "
                             f"{exc}); restore the run's folder or retrain it") from None


def _read_mapping(path: Path, reader: Any = read_yaml) -> dict[str, Any]:
    """The mapping in ``path`` (``{}`` when it is missing or holds no mapping)."""
    if not path.is_file():
        return {}
    value = reader(path)
    return value if isinstance(value, dict) else {}


def _read_json(path: Path) -> dict[str, Any]:
    return _read_mapping(path, lambda p: json.loads(p.read_text(encoding="utf-8")))


def read_record(folder: Path | str) -> dict[str, Any]:
    """The ``config.json`` record of the run in ``folder`` (``{}`` when it has none)."""
    return _read_json(Path(folder) / CONFIG_JSON)


def _normalizes(config_yml: dict[str, Any]) -> bool:
    norm = config_yml.get("normalize", False)
    if isinstance(norm, str):
        return norm.strip() not in ("", "False", "false", "None", "{}")
    return bool(norm)


def frame_stack(hp: dict[str, Any]) -> int:
    """The number of stacked observations of ``hp`` (rl-zoo's ``frame_stack``; 1 = none).

    Raises ``ValueError`` unless it is an integer >= 1 (or absent)."""
    value = hp.get("frame_stack")
    return 1 if value is None else _check_frame_stack(value)


def _check_frame_stack(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"frame_stack must be an integer >= 1 (the number of stacked "
                         f"observations; 1 = none), got {value!r}")
    return int(value)


def model_path(folder: Path | str, env_id: str | None = None) -> Path | None:
    """The model ``rl_zoo3.enjoy`` loads from the run folder ``folder``
    (``rl_zoo3.utils.get_model_path``'s choices, in its order, without importing torch):
    ``<EnvName>.zip``, else ``best_model.zip``, else the newest
    ``rl_model_<steps>_steps.zip``; ``None`` when there is none. ``env_id`` defaults to
    the folder's name (``<EnvName>_<exp id>``)."""
    folder = Path(folder)
    name = env_name(env_id) if env_id else folder.name.rsplit("_", 1)[0]
    for candidate in (folder / f"{name}.zip", folder / "best_model.zip"):
        if candidate.is_file():
            return candidate
    found = [(int(m.group(1)), p) for p in (folder.iterdir() if folder.is_dir() else ())
             if (m := _CHECKPOINT_RE.fullmatch(p.name)) and p.is_file()]
    return max(found)[1] if found else None


def is_complete(folder: Path | str, env_id: str) -> bool:
    """Whether ``folder`` holds a complete run: a model (:func:`model_path`), ``args.yml``,
    ``vecnormalize.pkl`` when its ``config.yml`` normalises, and for a run of ``nmpc-gym
    train`` (one with a ``config.json``) its model ``<EnvName>.zip``, ``config.yml`` and
    a ``config.json`` that says ``complete``."""
    files = run_files(folder, env_id)
    # a staging folder (.<name>.partial) is always one of nmpc-gym train's: its checkpoints
    # do not make it a complete run
    ours = files["config_json"].is_file() or Path(folder).name.startswith(".")
    model = files["model"] if ours else model_path(folder, env_id)
    needed = [files["args_yml"], *((files["config_yml"],) if ours else ())]
    if model is None or not model.is_file() or not all(p.is_file() for p in needed):
        return False
    try:
        cfg = _read_mapping(files["config_yml"])
        record = _read_json(files["config_json"]) if ours else {"complete": True}
    except Exception:  # a damaged or unreadable file: not a complete run
        return False
    if not record.get("complete", False):
        return False
    return not _normalizes(cfg) or files["vecnormalize"].is_file()


def saved_env_kwargs(params: Path | str) -> dict[str, Any]:
    """The env kwargs ``rl_zoo3.enjoy`` rebuilds a run's env with, from the run's
    ``<EnvName>/`` folder ``params``: ``config.yml``'s ``env_kwargs``, replaced as a whole
    by ``args.yml``'s when that is not ``None`` (the command line's ``--env-kwargs`` of
    the training run), as ``rl_zoo3.enjoy`` does."""
    params = Path(params)
    env_kwargs = dict(_read_mapping(params / "config.yml").get("env_kwargs") or {})
    args = _read_mapping(params / "args.yml")
    if args.get("env_kwargs") is not None:
        env_kwargs = dict(args["env_kwargs"])
    return env_kwargs


# ---------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class ZooRun:
    """One complete run of a zoo."""

    agent: str
    """Agent name: ``"ppo"``, ``"ppo-residual"``, ``"ppo_lstm"``."""
    algo: str
    """rl_zoo3 algorithm name (one of :data:`ALGO_NAMES`)."""
    variant: str
    """``""`` (plain), ``"residual"`` or ``"stack"``."""
    env_id: str
    """Env id, e.g. ``"nmpc_gym/Crane-v0"``."""
    seed: int
    """Training seed (``args.yml``'s ``seed``)."""
    folder: Path
    """The run's folder (rl_zoo3 layout)."""
    model_file: Path
    """The model :func:`model_path` chooses (``<folder>/<EnvName>.zip`` for a finished run)."""
    env_kwargs: dict = field(default_factory=dict)
    """``gym.make`` keyword arguments the agent was trained with (:func:`saved_env_kwargs`),
    e.g. ``{"action": "residual", "control_steps": 10}``."""
    n_timesteps: int = 0
    """Env steps trained."""
    config: dict = field(default_factory=dict)
    """The project's ``config.json`` of the run (``{}`` for a run of ``rl_zoo3.train``)."""
    exp_id: int = 0
    """rl_zoo3's ``--exp-id`` of the run (the number its folder name ends with)."""

    def __post_init__(self) -> None:
        if not self.exp_id:
            object.__setattr__(self, "exp_id", self.seed + 1)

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
        config = _read_json(files["config_json"])
        args = _read_mapping(files["args_yml"])
        env_kwargs = saved_env_kwargs(files["params"])
    except (OSError, ValueError, TypeError):
        return None
    exp_id = int(folder.name.rsplit("_", 1)[1])
    if config:  # a run of nmpc-gym train: exp id = training seed + 1
        seed = int(config.get("seed", exp_id - 1))
        if seed + 1 != exp_id:  # renamed by hand: the folder name is what rl_zoo3 uses
            return None
        steps = int(config.get("num_timesteps_done", config.get("n_timesteps", 0)))
    else:  # a run of rl_zoo3.train: any exp id, the seed of its arguments
        seed = int(args.get("seed") or 0)
        steps = int(args.get("n_timesteps") or 0)
        if steps <= 0:
            steps = int(_read_mapping(files["config_yml"]).get("n_timesteps") or 0)
    model = files["model"] if config else model_path(folder, env_id)
    return ZooRun(agent=agent_name(algo, variant), algo=algo, variant=variant, env_id=env_id,
                  seed=seed, folder=folder, model_file=model, env_kwargs=env_kwargs,
                  n_timesteps=steps, config=config, exp_id=exp_id)


def zoo_runs(agent: str, env_id: str, root: Path | str | None = None) -> list[ZooRun]:
    """The complete runs of ``agent`` (``"ppo"``, ``"td3-residual"``, ``"ppo_lstm"``, ...)
    on ``env_id`` in the zoo ``root`` (default :func:`default_zoo`; ``FileNotFoundError``
    saying how to give one when there is none), sorted by training seed and exp id;
    ``[]`` when there are none (a ``root`` that does not exist holds none). ``root``
    may be any log folder of ``rl_zoo3.train``."""
    algo, variant = parse_agent(agent)
    if root is not None and Path(root).exists() and not Path(root).is_dir():
        raise ValueError(f"the zoo {root} is a file: a zoo is a folder of runs in rl_zoo3's "
                         f"layout (a log folder of rl_zoo3.train or a copy of agents_zoo/)")
    base = _variant_root(require_zoo() if root is None else Path(root), variant) / algo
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
    return sorted(runs, key=lambda r: (r.seed, r.exp_id))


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


# ---------------------------------------------------------------------------- loading
class LoadedAgent:
    """A trained agent with what ``rl_zoo3.enjoy`` wraps around it, behind SB3's
    ``predict``: the run's ``VecNormalize`` observation statistics, its frame stack and,
    for a recurrent policy (``ppo_lstm``), the LSTM state.

    :param model: the SB3 model.
    :param vecnormalize: the training ``VecNormalize`` (its observation statistics;
        ``None``: no normalisation).
    :param config: the agent's ``config.json`` (empty when there is none).
    :param frame_stack: observations the policy sees at once (the run's ``frame_stack``;
        1: none). The agent then keeps, per row of the batch it is given, the last
        ``frame_stack`` normalised observations as ``VecFrameStack`` does: oldest first,
        zeros before an episode's first observation.
    :param env_kwargs: the ``gym.make`` keyword arguments the agent was trained with.

    Mark each episode's first observation with ``episode_start`` (SB3's convention; what
    ``evaluate_policy`` and the evaluation's episode runner pass): it restarts that row's
    frame stack and LSTM state. The first call and a change of batch size start every
    row afresh, :meth:`reset` too. A recurrent agent called with ``state=None`` carries
    its LSTM state from call to call itself; a ``state`` given is used instead.
    """

    def __init__(self, model: BaseAlgorithm, vecnormalize: VecNormalize | None,
                 config: dict[str, Any], frame_stack: int = 1,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        self.model = model
        self.vecnormalize = vecnormalize
        self.config = config
        self.frame_stack = _check_frame_stack(frame_stack)
        self.env_kwargs: dict[str, Any] = dict(env_kwargs or {})
        #: Whether the policy is recurrent (sb3_contrib's LSTM policies).
        self.recurrent = hasattr(getattr(model, "policy", None), "lstm_hidden_state_shape")
        self._stack: np.ndarray | None = None
        self._state: Any = None

    def reset(self) -> None:
        """Forget the stacked observations and the LSTM state (new episodes next)."""
        self._stack = None
        self._state = None

    def _stacked(self, obs: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        dim = int(np.prod(self.model.observation_space.shape)) // self.frame_stack
        single = obs.ndim == 1
        rows = obs.reshape(1, -1) if single else obs.reshape(obs.shape[0], -1)
        if rows.shape[1] != dim:
            raise ValueError(f"the agent stacks {self.frame_stack} observations of {dim} "
                             f"values, got observations of {rows.shape[1]}")
        n = rows.shape[0]
        if self._stack is None or self._stack.shape[0] != n:
            self._stack = np.zeros((n, dim * self.frame_stack), dtype=np.float32)
        elif episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            self._stack[starts] = 0.0
        self._stack[:, :-dim] = self._stack[:, dim:]
        self._stack[:, -dim:] = rows
        return self._stack[0].copy() if single else self._stack.copy()

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The action for ``observation`` (one or a batch), normalised and stacked as in
        training; for a recurrent policy also its next LSTM state (carried here too)."""
        obs = np.asarray(observation, dtype=np.float32)
        if self.vecnormalize is not None and self.vecnormalize.norm_obs:
            obs = self.vecnormalize.normalize_obs(obs).astype(np.float32)
        if self.frame_stack > 1:
            obs = self._stacked(obs, episode_start)
        if not self.recurrent:
            return self.model.predict(obs, state=state, episode_start=episode_start,
                                      deterministic=deterministic)
        if state is None:
            n = 1 if obs.ndim == len(self.model.observation_space.shape) else obs.shape[0]
            if self._state is not None and self._state[0].shape[1] != n:
                self._state = None  # another batch size: new episodes
            state = self._state
        if episode_start is None and state is None:
            episode_start = np.ones(1 if obs.ndim == 1 else obs.shape[0], dtype=bool)
        action, self._state = self.model.predict(obs, state=state, episode_start=episode_start,
                                                 deterministic=deterministic)
        return action, self._state


def _inside(folder: Path, name: object, what: str) -> Path:
    """``folder / name``, refused (``ValueError``) unless it lies inside ``folder``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{folder / CONFIG_JSON}: {what} must be a file name inside the "
                         f"agent folder, got {name!r}")
    path = (folder / name).resolve()
    if not path.is_relative_to(folder.resolve()):
        raise ValueError(f"{folder / CONFIG_JSON}: {what} {name!r} lies outside the agent "
                         f"folder {folder}; an agent folder's files must be inside it")
    return path


def _locate(path: Path) -> tuple[Path, Path, dict[str, Any]]:
    """``(model file, folder, config.json)`` of a run folder (rl_zoo3 layout), an older
    agent folder holding ``model.zip``, or a model zip."""
    if not path.is_dir():
        if not path.is_file():
            raise FileNotFoundError(f"no model file {path}")
        return path, path.parent, _read_json(path.parent / CONFIG_JSON)
    config = _read_json(path / CONFIG_JSON)
    if config.get("model"):
        model = _inside(path, config["model"], "the model")
        if not model.is_file():
            raise FileNotFoundError(f"{path / CONFIG_JSON} names the model {model.name}, "
                                    f"which is missing")
        return model, path, config
    model = model_path(path, config.get("env_id"))
    if model is None and (path / "model.zip").is_file():
        model = path / "model.zip"
    if model is None:
        raise FileNotFoundError(f"no model in {path} (rl_zoo3's <EnvName>.zip, "
                                f"best_model.zip, rl_model_<steps>_steps.zip, or model.zip)")
    return model, path, config


@dataclass(frozen=True)
class AgentInfo:
    """Where a trained agent's files are and what it was trained with, read without
    loading it (:func:`agent_info`)."""

    model_file: Path
    """The model zip (rl_zoo3's choice in a run folder: :func:`model_path`)."""
    folder: Path
    """The agent's folder (a run folder, or the folder holding the model zip)."""
    config: dict = field(default_factory=dict)
    """Its ``config.json`` record (``{}`` for a run of ``rl_zoo3.train`` or a bare zip)."""
    params: Path = Path()
    """The run's ``<EnvName>/`` folder of ``config.yml`` and ``args.yml``."""
    env_kwargs: dict = field(default_factory=dict)
    """The ``gym.make`` keyword arguments it was trained with, as ``rl_zoo3.enjoy`` reads
    them (:func:`saved_env_kwargs`; the record's ``env_kwargs`` for a folder without
    rl_zoo3's files)."""
    seed: int | None = None
    """Its training seed (the record's, else ``args.yml``'s; ``None`` when neither says)."""


def agent_info(path: str | Path) -> AgentInfo:
    """The files and training env kwargs of the agent at ``path`` (a run folder of the
    rl_zoo3 layout, of ``nmpc-gym train`` or ``rl_zoo3.train``, an older agent folder
    holding ``model.zip``, or a model zip); ``FileNotFoundError`` when it has no model,
    ``ValueError`` when its ``config.json`` names a file outside the folder."""
    model_file, folder, config = _locate(Path(path))
    params = _params_folder(model_file, folder)
    args = _read_mapping(params / "args.yml")
    if _read_mapping(params / "config.yml") or args:
        env_kwargs = saved_env_kwargs(params)
    else:
        env_kwargs = dict(config.get("env_kwargs") or {})
    seed = config.get("seed", args.get("seed"))
    seed = int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None
    return AgentInfo(model_file, folder, config, params, env_kwargs, seed)


def _params_folder(model: Path, folder: Path) -> Path:
    """The run's ``<EnvName>/`` folder of hyperparameters and arguments."""
    stem = model.stem if model.parent == folder else ""
    if stem and (folder / stem).is_dir() and stem not in ("best_model",) \
            and not _CHECKPOINT_RE.fullmatch(model.name):
        return folder / stem
    return folder / (folder.name.rsplit("_", 1)[0] if "_" in folder.name else stem)


def _vecnormalize_file(folder: Path, params: Path, config: dict[str, Any],
                       config_yml: dict[str, Any], model: Path) -> Path | None:
    """The statistics the agent was trained with (``ValueError`` when they are missing)."""
    if config.get("vecnormalize"):
        wanted = _inside(folder, config["vecnormalize"], "the vecnormalize statistics")
    elif config_yml:  # rl_zoo3.enjoy: <EnvName>/vecnormalize.pkl when config.yml normalises
        if not _normalizes(config_yml):
            return None
        wanted = params / "vecnormalize.pkl"
    else:  # a bare model: statistics beside it, if any
        found = [c for c in (params / "vecnormalize.pkl", folder / "vecnormalize.pkl")
                 if c.is_file()]
        return found[0] if found else None
    if not wanted.is_file():
        raise ValueError(f"{model} was trained with observation normalisation, but its "
                         f"statistics {wanted} are missing")
    return wanted


def _trained_modes(env_id: str | None, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env interface (:data:`_ENV_MODES`, by env kwarg name) of
    ``gym.make(env_id, **env_kwargs)``, the env the agent was trained on (only its
    ``env_kwargs`` where that env cannot be made here)."""
    modes = {k: v for k, v in env_kwargs.items() if k in _ENV_MODES}
    if env_id is None:
        return modes
    import gymnasium as gym

    try:
        e = gym.make(env_id, **env_kwargs)
    except Exception:  # an id this process has not registered, or kwargs it refuses
        return modes
    try:
        for key, attr in _ENV_MODES.items():
            value = getattr(e.unwrapped, attr, None)
            if value is not None:
                modes[key] = value.item() if hasattr(value, "item") else value
    finally:
        e.close()
    return modes


def _check_env(model: BaseAlgorithm, trained_on: str | None, modes: dict[str, Any],
               env_kwargs: dict[str, Any], e: gym.Env, path: Path, n_stack: int) -> None:
    """``ValueError`` naming the first difference between the env the agent was trained on
    and ``e``: env id, observation and action spaces, observation/action mode, control
    period, preview."""
    env_id = e.spec.id if e.spec is not None else None
    make = f"make it with gym.make({trained_on or env_id!r}, **{env_kwargs})"
    if trained_on is not None and env_id is not None and trained_on != env_id:
        raise ValueError(f"{path} was trained on {trained_on}, not {env_id}")
    base = e.unwrapped
    for key, attr in _ENV_MODES.items():
        value = getattr(base, attr, None)
        if key in modes and value is not None and value != modes[key]:
            raise ValueError(f"{path} was trained with {key}={modes[key]!r}, the env has "
                             f"{attr}={value!r} ({make})")
    shape = e.observation_space.shape
    stacked = shape[:-1] + (shape[-1] * n_stack,) if shape else shape
    if model.observation_space.shape != stacked:
        raise ValueError(
            f"{path} expects observations of shape {model.observation_space.shape}"
            f"{f' ({n_stack} stacked)' if n_stack > 1 else ''}, {env_id} gives {shape} "
            f"({make})")
    if type(model.action_space) is not type(e.action_space) \
            or model.action_space.shape != e.action_space.shape:
        raise ValueError(f"{path} gives actions {model.action_space}, {env_id} takes "
                         f"{e.action_space} ({make})")


def _algo_of(algo: str | None, config: dict[str, Any], args: dict[str, Any],
             folder: Path, model: Path) -> str:
    name = algo or config.get("algorithm") or args.get("algo")
    if not name and _known_algo(folder.parent.name):  # <root>/<algo>/<EnvName>_<id>/
        name = folder.parent.name
    if not name:
        raise ValueError(f"which algorithm made {model} is not recorded; give algo= (one "
                         f"of {sorted(_algo_table())})")
    return str(name).lower()


def _check_vecnormalize(vecnorm: Any, vn_file: Path, model: Any, n_stack: int | None) -> None:
    """``ValueError`` when the observation statistics ``vecnorm`` are not of the model's
    observations (before frame stacking): e.g. a ``vecnormalize.pkl`` of another env."""
    mean = getattr(getattr(vecnorm, "obs_rms", None), "mean", None)
    shape = tuple(getattr(model.observation_space, "shape", None) or ())
    if not isinstance(mean, np.ndarray) or not shape:  # dict observations: not checked
        return
    want = shape[:-1] + (shape[-1] // max(int(n_stack or 1), 1),)
    if mean.shape != want:
        raise ValueError(f"{vn_file} holds statistics of observations of shape {mean.shape}, "
                         f"but the model's observations have shape {want}: it belongs to "
                         "another agent or env; restore the agent's own vecnormalize.pkl")


def load_agent(path: str | Path, algo: str | None = None, env: gym.Env | str | None = None,
               device: str = "cpu") -> LoadedAgent:
    """Load a trained agent as ``rl_zoo3.enjoy`` runs it: ``path`` is a run folder of the
    rl_zoo3 layout (of ``nmpc-gym train`` or ``rl_zoo3.train``), an older agent folder
    holding ``model.zip``, or a model zip; any algorithm of :data:`ALGO_NAMES`.

    :param algo: the rl_zoo3 algorithm name (default: the run's record, ``args.yml``'s
        ``algo`` or the ``<algo>/`` folder the run lies in).
    :param env: an env or env id the agent must fit: the env id it was trained on, the
        observation and action spaces, and the observation/action mode, control period
        (``control_steps``) and preview of its training env; a mismatch raises
        ``ValueError`` naming it. An env id is made with the agent's env kwargs.
    :param device: torch device.
    """
    info = agent_info(path)
    model_file, folder, config, params = info.model_file, info.folder, info.config, info.params
    config_yml = _read_mapping(params / "config.yml")
    args = _read_mapping(params / "args.yml")
    env_kwargs = dict(info.env_kwargs)
    cls = algo_class(_algo_of(algo, config, args, folder, model_file))
    kwargs: dict[str, Any] = {}
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    if issubclass(cls, OffPolicyAlgorithm):  # as rl_zoo3.enjoy: no replay buffer to fill
        kwargs["buffer_size"] = 1
    try:
        model = cls.load(str(model_file), device=device, **kwargs)
    except (TypeError, AttributeError, KeyError) as exc:  # e.g. a TD3 zip loaded as PPO
        raise ValueError(f"{model_file} cannot be loaded as a {cls.__name__} model "
                         f"({type(exc).__name__}: {exc}); was it trained with another "
                         f"algorithm? Name the one it was trained with (ALGO:PATH, "
                         f"algo=...)") from None
    n_stack = frame_stack(config) if "frame_stack" in config else frame_stack(config_yml)
    if env is not None:
        import gymnasium as gym

        trained_on = config.get("env_id") or args.get("env")
        made = isinstance(env, str)
        if made:  # a user plant's module registers its id
            from nmpc_gym.envs.registry import import_modules

            import_modules(config.get("imports") or ())
        e = gym.make(env, **env_kwargs) if made else env
        modes = dict(config.get("env_modes") or {})
        if not modes:
            modes = _trained_modes(trained_on, env_kwargs)
        else:  # the record's attribute names -> env kwarg names
            inverse = {attr: key for key, attr in _ENV_MODES.items()}
            modes = {inverse.get(k, k): v for k, v in modes.items()}
        try:
            _check_env(model, trained_on, modes, env_kwargs, e, model_file, n_stack)
        finally:
            if made:
                e.close()
    vecnorm = None
    vn_file = _vecnormalize_file(folder, params, config, config_yml, model_file)
    if vn_file is not None:
        with open(vn_file, "rb") as f:
            vecnorm = pickle.load(f)  # noqa: S301 - agent folders are trusted (see above)
        _check_vecnormalize(vecnorm, vn_file, model, n_stack)
        vecnorm.training = False
        vecnorm.norm_reward = False
    return LoadedAgent(model, vecnorm, config, n_stack, env_kwargs)


def load_run(run: ZooRun, env: gym.Env | str | None = None, device: str = "cpu"
             ) -> LoadedAgent:
    """The trained agent of ``run`` (:func:`load_agent` of its folder and algorithm)."""
    return load_agent(run.folder, algo=run.algo, env=env, device=device)

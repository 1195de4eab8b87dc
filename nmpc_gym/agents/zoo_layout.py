"""The folder layout of an agent zoo (rl-baselines3-zoo's, as ``rl_zoo3`` writes and reads
it; see :mod:`nmpc_gym.agents.store`) and the records of a run: where the zoo is
(:func:`default_zoo`), the folder of a run (:func:`run_folder`) and its files by role
(:func:`run_files`), the model ``rl_zoo3.enjoy`` chooses (:func:`model_path`), whether a
run is complete (:func:`is_complete`), and its YAML and JSON records (:func:`read_yaml`,
:func:`read_record`, :func:`saved_env_kwargs`, :func:`frame_stack`).

Importing this module needs numpy alone (PyYAML to read the YAML files).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "AGENTS_ZOO",
    "CONFIG_JSON",
    "NMPC_VARIANTS",
    "VARIANTS",
    "ZOO_ENV_VAR",
    "default_zoo",
    "env_name",
    "frame_stack",
    "is_complete",
    "model_path",
    "read_record",
    "read_yaml",
    "require_zoo",
    "run_files",
    "run_folder",
    "saved_env_kwargs",
    "staging_folder",
]

#: The checkout's store of the shipped agents (``<checkout>/agents_zoo``; it exists in a
#: checkout or an editable install, not in a wheel: see :func:`default_zoo`).
AGENTS_ZOO = Path(__file__).resolve().parents[2] / "agents_zoo"
#: The environment variable naming the agent zoo (:func:`default_zoo`).
ZOO_ENV_VAR = "NMPC_GYM_ZOO"
#: Agent-name suffix -> subfolder of the store holding that variant ("" = the plain agents).
VARIANTS: dict[str, str] = {"": "", "residual": "residual", "stack": "stack"}
#: The variants whose agents act on top of an NMPC (an env wrapper runs the NMPC: the
#: policy kinds of :data:`nmpc_gym.agents.store.NMPC_MIXES`, not plain agents of the
#: env): agent-name suffix -> subfolder, as :data:`VARIANTS`.
NMPC_VARIANTS: dict[str, str] = {"nmpc-residual": "nmpc-residual",
                                 "nmpc-residual-ocp": "nmpc-residual/ocp",
                                 "distilled": "distilled"}
#: The project's record of a run, written last: a run of ``nmpc-gym train`` without it
#: is not complete.
CONFIG_JSON = "config.json"
#: rl_zoo3's checkpoint names (``CheckpointCallback(name_prefix="rl_model")``).
_CHECKPOINT_RE = re.compile(r"rl_model_(\d+)_steps\.zip")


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
    folders = {**VARIANTS, **NMPC_VARIANTS}
    if variant not in folders:
        raise ValueError(f"unknown variant {variant!r}; known: {list(folders)}")
    root = Path(root)
    return root / folders[variant] if folders[variant] else root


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

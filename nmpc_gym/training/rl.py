"""Train a stable-baselines3 agent (any algorithm rl_zoo3 knows) on an nmpc_gym environment.

    nmpc-gym train --algo ppo --env nmpc_gym/Arm-v0 [--seed 0] [--variant residual]
        [-f runs/zoo | --ship] [--overwrite] [--resume [CHECKPOINT.zip]] [-n N]
        [--hyperparams FILE] [--env-kwargs JSON] [--import MODULE ...]

``--env`` is any registered id of an nmpc_gym tracking env (a user plant registers its
id when ``--import MODULE`` imports it; give it a ``--hyperparams`` file with an entry
for that id) or a short name of a shipped env (``arm``, ``Crane-v0``, ``mobile_robot``).
Needs the rl extra: ``pip install 'nmpc_gym[rl]'`` (torch, stable-baselines3, pyyaml,
rl_zoo3; TensorBoard logs with ``-tb DIR``; the progress bar needs tqdm and rich).

**Output.** One run is written in the rl-baselines3-zoo layout
(:mod:`nmpc_gym.agents.store`) under the store ``-f/--folder`` (default ``runs/zoo``, not
versioned)::

    <folder>/[<variant>/]<algo>/<EnvName>_<seed + 1>/   e.g. runs/zoo/ppo/nmpc_gym-Arm-v0_1/

so that ``python -m rl_zoo3.enjoy --algo ppo --env nmpc_gym/Arm-v0 --gym-packages nmpc_gym
-f runs/zoo --exp-id 1 --no-render`` replays it and :func:`nmpc_gym.agents.store.zoo_runs` /
:func:`nmpc_gym.agents.store.load_run` read it. ``--ship`` writes into the shipped store
``agents_zoo/`` instead (``nmpc-gym train-sweep`` does that for the whole shipped set). A
complete run is never overwritten without ``--overwrite``; the run is trained in a hidden
``.<EnvName>_<id>.partial`` folder next to its place and renamed into place only when its
model, statistics and records are all written, so a run folder is always complete.

**Resume.** Checkpoints (model, ``VecNormalize`` statistics and, for SAC/TD3, the replay
buffer; only the newest set is kept, each written atomically) go to the partial folder
every ``--checkpoint-freq`` steps. ``--resume`` continues an interrupted run from its last
checkpoint to the budget (``--resume CHECKPOINT.zip``: from that checkpoint); an
interrupted run is not restarted without ``--resume`` or ``--overwrite``.

**Evaluation and checkpoint frequencies** are in env steps of what will actually run: PPO
(and every on-policy algorithm) collects whole rollouts of ``n_steps * n_envs`` steps and
SAC/TD3 (every off-policy one) ``train_freq * n_envs``,
so the budget is rounded up to a whole number of them, the frequencies are rounded up to
multiples of them (evaluations and checkpoints happen between rollouts), the defaults are
``--n-evaluations`` (20) and ``--n-checkpoints`` (10) over the budget, and a run never
makes more than 100 evaluations or 20 checkpoints (smaller frequencies are raised). The
last evaluation is at the end of training. Every evaluation replays the same
``--eval-episodes`` seeded episodes (deterministic actions).

The structure follows CleanRL's single-file scripts: :class:`Args` (the command line),
:func:`make_env` (the env factory), :func:`make_agent` (the SB3 agent from the
hyperparameters) and :func:`train` (the loop).

Hyperparameters come from ``nmpc_gym/training/hyperparams/<algo>.yml`` (PPO, SAC, TD3) or
``--hyperparams FILE`` (any algorithm of ``rl_zoo3.utils.ALGOS``: a2c, ddpg, ppo_lstm, tqc,
...) in the rl-baselines3-zoo layout (keys are env ids; ``n_timesteps``, ``policy``,
``n_envs``, ``normalize``, ``env_kwargs``, ``frame_stack``, ``policy_kwargs``,
``noise_type``/``noise_std`` and the algorithm's constructor arguments), read and
preprocessed by rl_zoo3's own ``ExperimentManager`` (schedules, ``policy_kwargs``,
normalisation, frame stack, action noise), so ``python -m rl_zoo3.train --conf-file
nmpc_gym/training/hyperparams/ppo.yml --gym-packages nmpc_gym`` trains with the same
files. The env's ``gym.make`` arguments are the file's ``env_kwargs``, then the variant's
(``residual``: ``action="residual"``), then ``--env-kwargs``; they are recorded in the
run's ``args.yml`` and ``config.yml``, so ``rl_zoo3.enjoy`` and
:func:`nmpc_gym.agents.store.load_run` rebuild the same env. A variant may also set
hyperparameters over the file's (:data:`nmpc_gym.agents.store.VARIANT_HYPERPARAMS`;
``stack``: ``frame_stack: 4``). Schedules are written as rl-zoo writes them: ``learning_rate:
lin_0.0003`` (also ``clip_range``, ``clip_range_vf``) falls linearly from 0.0003 at the start
to 0 at the end of the budget.

**Frame stacking** (``frame_stack: n`` in the file or the variant, rl-zoo's key): the
policy sees the last ``n`` normalised observations, concatenated oldest first, with zeros
in place of the observations before an episode's first (SB3's ``VecFrameStack`` over
``VecNormalize``, the order rl_zoo3 uses, so ``rl_zoo3.enjoy`` replays such a run);
:class:`LoadedAgent` keeps the same stack from ``predict``'s ``episode_start``.

Observations and rewards are normalised with SB3's ``VecNormalize`` (running mean and std);
the statistics are saved with the model and :func:`load_agent` applies the same
observation normalisation, so a loaded agent sees exactly what it saw in training.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import inspect
import io
import json
import math
import os
import platform
import re
import shlex
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np

try:
    import torch
    import yaml
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack, VecNormalize
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"nmpc_gym.training.rl needs the rl extra: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

from nmpc_gym.agents import store
from nmpc_gym.agents.store import LoadedAgent, frame_stack, load_agent
from nmpc_gym.envs.registry import add_env_arguments, resolve_env_id, short_name
from nmpc_gym.jobs import LockedError, atomic_path, atomic_write_text, versions
from nmpc_gym.jobs import RunLock as _FileLock

# rl_zoo3's own hyperparameter handling, imported without its process-wide TimeLimit patch
ExperimentManager = store.import_rl_zoo3("rl_zoo3.exp_manager").ExperimentManager
_zoo_utils = store.import_rl_zoo3("rl_zoo3.utils")
ALGOS, linear_schedule = _zoo_utils.ALGOS, _zoo_utils.linear_schedule

__all__ = [
    "ALGOS",
    "Args",
    "DEFAULT_FOLDER",
    "LoadedAgent",
    "RunExistsError",
    "RunLock",
    "env_short_name",
    "frame_stack",
    "load_agent",
    "load_hyperparams",
    "make_agent",
    "make_env",
    "plan_run",
    "prepare_hyperparams",
    "resolve_env_id",
    "train",
]

#: The algorithms this program trains: rl_zoo3's (``rl_zoo3.utils.ALGOS``), by name.
#: The shipped hyperparameter files cover ppo, sac and td3; any other needs
#: ``--hyperparams FILE`` with an entry for the env.
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: The default store of ``nmpc-gym train`` (relative to the working directory; not
#: versioned). ``--ship`` writes into :data:`nmpc_gym.agents.store.AGENTS_ZOO` instead.
DEFAULT_FOLDER = Path("runs") / "zoo"
#: Seed offset of the evaluation env (never the training env's episodes).
EVAL_SEED_OFFSET = 10_000
#: Upper bounds on what one run writes, whatever the frequencies asked for.
MAX_EVALUATIONS = 100
MAX_CHECKPOINTS = 20
CHECKPOINT_PREFIX = "rl_model"
_CHECKPOINT_RE = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip")


class RunExistsError(RuntimeError):
    """The run's folder already holds a complete run (or an interrupted one) and neither
    ``--overwrite`` nor ``--resume`` was given."""


@dataclass
class Args:
    """Command-line arguments of the training program."""

    algo: str
    """Algorithm: any of rl_zoo3's (``rl_zoo3.utils.ALGOS``)."""
    env: str
    """Env id (``nmpc_gym/Arm-v0``) or its short name (``Arm-v0``, ``arm``)."""
    seed: int = 0
    """Seed of the agent, the training envs (seed + i) and the evaluation env; the run's
    rl_zoo3 exp id is seed + 1."""
    variant: str = ""
    """"" (plain) or "residual" (``action="residual"``; stored under ``<folder>/residual``)."""
    n_timesteps: int | None = None
    """Budget in env steps (default: the hyperparameter file's ``n_timesteps``)."""
    hyperparams: Path | None = None
    """Hyperparameter file (default: ``nmpc_gym/training/hyperparams/<algo>.yml``)."""
    folder: Path = DEFAULT_FOLDER
    """The store the run is written to (rl_zoo3's ``-f``)."""
    overwrite: bool = False
    """Replace a complete (or interrupted) run of the same algo, variant, env and seed."""
    resume: str | None = None
    """``"last"``: continue the run's last checkpoint (a fresh start if it has none); a
    path: continue that checkpoint; ``None``: start a new run."""
    eval_freq: int = 0
    """Evaluate every this many env steps (0: ``n_evaluations`` over the budget)."""
    n_evaluations: int = 20
    """Evaluations over the budget when ``eval_freq`` is 0."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    checkpoint_freq: int = 0
    """Checkpoint every this many env steps (0: ``n_checkpoints`` over the budget)."""
    n_checkpoints: int = 10
    """Checkpoints over the budget when ``checkpoint_freq`` is 0."""
    keep_checkpoints: bool = False
    """Keep the last checkpoint (and replay buffer) in the finished run's folder."""
    tensorboard_log: str = ""
    """TensorBoard log folder ("" : none)."""
    progress_bar: bool = True
    """Show SB3's progress bar (needs tqdm and rich)."""
    threads: int = 1
    """torch threads."""
    device: str = "cpu"
    """torch device."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra ``gym.make`` keyword arguments (JSON on the command line)."""
    imports: list[str] = field(default_factory=list)
    """Modules imported before the env id is resolved (a user plant registering its id)."""


# ---------------------------------------------------------------------------- command line
def _int_at_least(low: int, what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") \
                from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{what} must be >= {low}, got {value}")
        return value

    return parse


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, e.g. "
                                         f"'{{\"control_steps\": 10}}', got {text!r}")
    return value


def _device(text: str) -> str:
    """A torch device name (``cpu``, ``cuda``, ``cuda:1``, ``auto``, ...)."""
    if text != "auto":
        try:
            torch.device(text)
        except (RuntimeError, ValueError):
            raise argparse.ArgumentTypeError(f"not a torch device: {text!r} (e.g. cpu, cuda, "
                                             f"cuda:1, mps or auto)") from None
    return text


def _variant(text: str) -> str:
    value = "" if text in ("", "plain") else text
    if value not in store.VARIANTS:
        raise argparse.ArgumentTypeError(
            f"unknown variant {text!r}; known: plain, "
            f"{', '.join(v for v in store.VARIANTS if v)}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``nmpc-gym train``."""
    p = argparse.ArgumentParser(prog="nmpc-gym train", description=__doc__.splitlines()[0])
    p.add_argument("--algo", required=True, choices=sorted(ALGOS))
    add_env_arguments(p, many=False, required=True, everywhere=False)
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0,
                   help="training seed (rl_zoo3 exp id seed + 1)")
    p.add_argument("--variant", type=_variant, default="",
                   help="plain (default) or residual (action='residual', stored under "
                        "<folder>/residual)")
    p.add_argument("-n", "--n-timesteps", type=_int_at_least(1, "--n-timesteps"),
                   default=None, help="budget in env steps (default: the hyperparameter file's)")
    p.add_argument("--hyperparams", "--conf-file", dest="hyperparams", type=Path, default=None,
                   help="rl-zoo style YAML file (default nmpc_gym/training/hyperparams/<algo>.yml)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("-f", "--folder", type=Path, default=None,
                       help=f"the store to write the run to (default {DEFAULT_FOLDER})")
    where.add_argument("--ship", action="store_true",
                       help=f"write to the shipped store {store.AGENTS_ZOO.name}/")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a complete or interrupted run of the same algo, variant, "
                        "env and seed")
    p.add_argument("--resume", nargs="?", const="last", default=None, metavar="CHECKPOINT",
                   help="continue the interrupted run from its last checkpoint (or from "
                        "CHECKPOINT.zip)")
    p.add_argument("--eval-freq", type=_int_at_least(0, "--eval-freq"), default=0,
                   help="evaluate every this many env steps (0: --n-evaluations over the "
                        "budget; rounded up to whole rollouts)")
    p.add_argument("--n-evaluations", type=_int_at_least(1, "--n-evaluations"), default=20)
    p.add_argument("--eval-episodes", type=_int_at_least(1, "--eval-episodes"), default=5)
    p.add_argument("--checkpoint-freq", "--save-freq", dest="checkpoint_freq",
                   type=_int_at_least(0, "--checkpoint-freq"), default=0,
                   help="checkpoint every this many env steps (0: --n-checkpoints over the "
                        "budget)")
    p.add_argument("--n-checkpoints", type=_int_at_least(1, "--n-checkpoints"), default=10)
    p.add_argument("--keep-checkpoints", action="store_true",
                   help="keep the last checkpoint and replay buffer in the finished run")
    p.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard log folder")
    p.add_argument("--no-progress-bar", dest="progress_bar", action="store_false")
    p.add_argument("--threads", "--num-threads", dest="threads",
                   type=_int_at_least(1, "--threads"), default=1)
    p.add_argument("--device", type=_device, default="cpu")
    p.add_argument("--env-kwargs", type=_json_object, default={},
                   help='gym.make keyword arguments as a JSON object, e.g. '
                        '\'{"disturbance_scale": 2}\'')
    return p


def parse_args(argv: Sequence[str] | None = None) -> Args:
    """Parse the command line into :class:`Args` (``argparse`` errors for nonsense)."""
    p = build_parser()
    ns = vars(p.parse_args(argv))
    ship = ns.pop("ship")
    ns["folder"] = store.AGENTS_ZOO if ship else (ns["folder"] or DEFAULT_FOLDER)
    args = Args(**ns)
    try:
        args.env = resolve_env_id(args.env, args.imports)
    except ValueError as exc:
        p.error(str(exc))
    if args.n_evaluations > MAX_EVALUATIONS:
        p.error(f"--n-evaluations must be <= {MAX_EVALUATIONS}, got {args.n_evaluations}")
    if args.n_checkpoints > MAX_CHECKPOINTS:
        p.error(f"--n-checkpoints must be <= {MAX_CHECKPOINTS}, got {args.n_checkpoints}")
    if args.resume not in (None, "last") and not Path(args.resume).is_file():
        p.error(f"--resume: no such checkpoint {args.resume}")
    if args.resume is not None and args.overwrite:
        p.error("--resume and --overwrite exclude each other (continue, or start again)")
    hp_file = args.hyperparams or HYPERPARAMS_DIR / f"{args.algo}.yml"
    if not Path(hp_file).is_file():
        p.error(f"--hyperparams: no such file {hp_file}")
    if Path(hp_file).suffix not in (".yml", ".yaml"):  # rl_zoo3 would import it as a module
        p.error(f"--hyperparams must be a YAML file (.yml or .yaml), got {hp_file}")
    try:  # a file without an entry for the env, or not YAML, fails here, not mid-setup
        content = yaml.safe_load(Path(hp_file).read_text(encoding="utf-8"))
        if not isinstance(content, dict):
            raise ValueError(f"it must map env ids to hyperparameters, got a "
                             f"{type(content).__name__}")
        prepare_hyperparams(args.algo, args.env, hp_file, args.variant, None,
                            args.n_timesteps, args.seed)
    except yaml.YAMLError as exc:
        p.error(f"--hyperparams {hp_file} is not valid YAML: {exc}")
    except (KeyError, ValueError, OSError, UnicodeDecodeError) as exc:
        p.error(f"--hyperparams {hp_file}: {exc.args[0] if exc.args else exc}")
    if Path(args.folder).exists() and not Path(args.folder).is_dir():
        p.error(f"--folder {args.folder} is not a folder")
    if args.env_kwargs:  # a misspelt or bad argument fails here, not after the run is set up
        try:
            gym.make(args.env, **args.env_kwargs).close()
        except (TypeError, ValueError) as exc:
            p.error(f"--env-kwargs {json.dumps(args.env_kwargs)}: {exc}")
    return args


# ---------------------------------------------------------------------------- env ids
def env_short_name(env_id: str) -> str:
    """``nmpc_gym/Arm-v0`` -> ``Arm-v0``."""
    return short_name(env_id)


# ---------------------------------------------------------------------- hyperparameters
#: Hyperparameters that may be rl-zoo schedules (``"lin_<initial value>"``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")


def schedule(key: str, text: str) -> Callable[[float], float]:
    """The rl-zoo schedule ``text`` of hyperparameter ``key``: ``"lin_<v>"`` is
    ``rl_zoo3.utils.linear_schedule(v)``, a linear fall from ``v`` (progress remaining 1)
    to 0. Checked here because rl_zoo3's parser takes any ``<word>_<v>`` for a linear
    schedule (``"exp_0.1"`` too): anything but ``lin_<positive number>`` raises
    ``ValueError``."""
    parts = text.split("_")
    try:
        v = float(parts[1]) if len(parts) == 2 else math.nan
    except ValueError:
        v = math.nan
    if parts[0] != "lin" or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{key} must be a positive number or a linear schedule "
                         f"'lin_<initial value>' (e.g. 'lin_0.0003'), got {text!r}")
    return linear_schedule(v)


@dataclass
class Hyperparams:
    """One run's hyperparameters, as rl_zoo3's ``ExperimentManager`` prepares them."""

    kwargs: dict[str, Any]
    """The algorithm's constructor arguments (``policy`` included; schedules and
    ``policy_kwargs`` evaluated; ``noise_type``/``noise_std`` until :func:`make_agent`
    turns them into ``action_noise`` for the env's action space)."""
    saved: dict[str, Any]
    """The entry as in the file, with the variant's and the run's ``env_kwargs``: the
    run's ``config.yml`` (rl_zoo3's saved_hyperparams)."""
    n_timesteps: int
    n_envs: int
    normalize: dict[str, Any] | None
    """``VecNormalize`` keyword arguments (``gamma`` the algorithm's), ``None``: none."""
    frame_stack: int
    env_kwargs: dict[str, Any]
    """``gym.make`` arguments: the file's ``env_kwargs``, the variant's, then the run's."""


def _manager(algo: str, env_id: str, path: Path, custom: dict[str, Any] | None = None,
             n_timesteps: int = 0, seed: int = 0) -> ExperimentManager:
    return ExperimentManager(argparse.Namespace(), algo, env_id, log_folder="", config=str(path),
                             hyperparams=custom, n_timesteps=n_timesteps, seed=seed, verbose=0)


def _quiet(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with its prints (rl_zoo3 prints what it reads) kept off stdout, whose
    last line is this program's JSON summary."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


def _hyperparams_path(algo: str, path: Path | str | None) -> Path:
    path = HYPERPARAMS_DIR / f"{algo}.yml" if path is None else Path(path)
    if not path.is_file():
        raise ValueError(f"no hyperparameter file {path} (the shipped files cover "
                         f"{', '.join(store.SHIPPED_ALGOS)}; give --hyperparams FILE for {algo})")
    return path


def prepare_hyperparams(algo: str, env_id: str, path: Path | str | None = None,
                        variant: str = "", env_kwargs: dict[str, Any] | None = None,
                        n_timesteps: int | None = None, seed: int = 0) -> Hyperparams:
    """The hyperparameters of ``algo`` on ``env_id`` from an rl-zoo file (``path``,
    default the shipped ``<algo>.yml``), read and preprocessed by rl_zoo3's
    ``ExperimentManager`` (its ``read_hyperparameters`` and ``_preprocess_hyperparams``),
    with the variant's hyperparameters over the entry and the env kwargs merged: the
    file's, the variant's, then ``env_kwargs`` (rl_zoo3 replaces the file's as a whole
    by the command line's; a variant must keep the file's, e.g. the crane's
    ``control_steps``)."""
    path = _hyperparams_path(algo, path)
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; rl_zoo3 knows {sorted(ALGOS)}")
    manager = _manager(algo, env_id, path, dict(store.VARIANT_HYPERPARAMS[variant]),
                       int(n_timesteps or 0), seed)
    try:
        raw, saved = _quiet(manager.read_hyperparameters)
    except ValueError as exc:
        raise KeyError(f"{path} has no entry for {env_id}: {exc}") from None
    merged = {**dict(raw.get("env_kwargs") or {}), **store.VARIANT_ENV_KWARGS[variant],
              **dict(env_kwargs or {})}
    raw = {**raw, "env_kwargs": merged}
    saved = {**saved, "env_kwargs": merged}
    for key in SCHEDULE_KEYS:
        if isinstance(raw.get(key), str):
            schedule(key, raw[key])
    kwargs, env_wrapper, callbacks, vec_env_wrapper = _quiet(
        manager._preprocess_hyperparams, copy.deepcopy(raw))
    if env_wrapper is not None or vec_env_wrapper is not None or callbacks:
        raise ValueError(f"{path}: env_wrapper, vec_env_wrapper and callback are not "
                         "supported by nmpc-gym train (a loaded agent could not rebuild "
                         "them); train such a run with python -m rl_zoo3.train")
    return Hyperparams(kwargs=kwargs, saved=saved, n_timesteps=int(manager.n_timesteps),
                       n_envs=int(manager.n_envs),
                       normalize=dict(manager.normalize_kwargs) if manager.normalize else None,
                       frame_stack=frame_stack({"frame_stack": manager.frame_stack}),
                       env_kwargs=dict(manager.env_kwargs or {}))


def load_hyperparams(algo: str, env_id: str, path: Path | None = None,
                     raw: bool = False) -> dict[str, Any]:
    """The hyperparameters of ``algo`` on ``env_id`` from an rl-zoo style YAML file: as in
    the file (``raw``), else as rl_zoo3 prepares them (:func:`prepare_hyperparams`: the
    constructor arguments plus ``n_timesteps``, ``n_envs``, ``normalize`` (its
    ``VecNormalize`` keyword arguments), ``frame_stack`` and ``env_kwargs`` where set)."""
    hp = prepare_hyperparams(algo, env_id, path)
    if raw:
        return {k: v for k, v in hp.saved.items() if k != "env_kwargs" or v}
    out = {**hp.kwargs, "n_timesteps": hp.n_timesteps, "n_envs": hp.n_envs,
           "normalize": False if hp.normalize is None else hp.normalize,
           "frame_stack": hp.frame_stack}
    if hp.env_kwargs:
        out["env_kwargs"] = hp.env_kwargs
    return out


# ---------------------------------------------------------------------------- schedule
@dataclass(frozen=True)
class RunPlan:
    """What a run will actually do (see the module docstring)."""

    budget: int
    """Env steps asked for."""
    unit: int
    """Env steps of one collection between two updates (PPO: n_steps * n_envs; SAC/TD3:
    train_freq * n_envs)."""
    total: int
    """Env steps that will run: the budget rounded up to whole units."""
    eval_every: int
    checkpoint_every: int

    @property
    def max_evaluations(self) -> int:
        """Evaluations at most (the periodic ones plus the one at the end)."""
        return self.total // self.eval_every + 1

    @property
    def max_checkpoints(self) -> int:
        return self.total // self.checkpoint_every


def _collection_unit(algo: str, hp: dict[str, Any], n_envs: int) -> int:
    params = inspect.signature(ALGOS[algo]).parameters
    if "n_steps" in params:  # on-policy: rollouts of n_steps per env
        default = params["n_steps"].default
        return int(hp.get("n_steps", default if isinstance(default, int) else 1)) * n_envs
    freq = hp.get("train_freq", 1)
    if isinstance(freq, (tuple, list)):
        n, unit = int(freq[0]), str(freq[1])
        return n * n_envs if unit == "step" else n_envs  # episodes: at least a vector step
    return int(freq) * n_envs


def _every(total: int, unit: int, requested: int, n_default: int, n_max: int) -> int:
    every = requested if requested > 0 else math.ceil(total / n_default)
    every = max(every, math.ceil(total / n_max), 1)
    return math.ceil(every / unit) * unit


def plan_run(algo: str, hp: dict[str, Any], budget: int, eval_freq: int = 0,
             n_evaluations: int = 20, checkpoint_freq: int = 0,
             n_checkpoints: int = 10) -> RunPlan:
    """The steps a run of ``budget`` will actually take and its evaluation and checkpoint
    periods (multiples of a collection, at most :data:`MAX_EVALUATIONS` /
    :data:`MAX_CHECKPOINTS` of them)."""
    n_envs = int(hp.get("n_envs", 1))
    unit = _collection_unit(algo, hp, n_envs)
    total = math.ceil(budget / unit) * unit
    return RunPlan(budget, unit, total,
                   _every(total, unit, eval_freq, n_evaluations, MAX_EVALUATIONS),
                   _every(total, unit, checkpoint_freq, n_checkpoints, MAX_CHECKPOINTS))


# ---------------------------------------------------------------------------- env factory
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
             append: bool = False, **env_kwargs: Any) -> Callable[[], gym.Env]:
    """A thunk building one (monitored) env; the vec env seeds its first reset."""

    def thunk() -> gym.Env:
        env = DropInfo(gym.make(env_id, **env_kwargs))
        env = Monitor(env, None if monitor_file is None else str(monitor_file),
                      override_existing=not append)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vec_env(env_id: str, n_envs: int, seed: int, monitor_dir: Path | None,
                 append: bool = False, **env_kwargs: Any) -> VecEnv:
    """``n_envs`` envs in a ``DummyVecEnv`` (env ``i`` seeded with ``seed + i``; monitor
    files ``<monitor_dir>/<i>.monitor.csv`` as rl_zoo3 names them)."""
    thunks = [
        make_env(env_id, seed + i, None if monitor_dir is None else monitor_dir / str(i),
                 append, **env_kwargs)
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


def checkpoint_files(folder: Path, steps: int) -> dict[str, Path]:
    """The files of the checkpoint at ``steps`` (SB3 ``CheckpointCallback`` names)."""
    stem = f"{CHECKPOINT_PREFIX}_{{}}{steps}_steps"
    return {"model": folder / (stem.format("") + ".zip"),
            "vecnormalize": folder / (stem.format("vecnormalize_") + ".pkl"),
            "replay_buffer": folder / (stem.format("replay_buffer_") + ".pkl"),
            "meta": folder / (stem.format("") + ".json")}


def last_checkpoint(folder: Path) -> Path | None:
    """The newest complete checkpoint model in ``folder`` (its model zip is written last)."""
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir()
             if (m := _CHECKPOINT_RE.fullmatch(p.name))]
    return max(found)[1] if found else None


def _remove_checkpoints(folder: Path, keep: int | None = None) -> None:
    for p in list(folder.iterdir()) if folder.is_dir() else []:
        m = re.fullmatch(rf"\.?{CHECKPOINT_PREFIX}_(?:vecnormalize_|replay_buffer_)?(\d+)"
                         r"_steps(?:\.\d+\.\d+\.tmp)?\.(zip|pkl|json)", p.name)
        if m and (keep is None or int(m.group(1)) != keep):
            p.unlink(missing_ok=True)


class AtomicCheckpoint(BaseCallback):
    """Checkpoint (model, VecNormalize statistics, replay buffer, elapsed wall time) between
    collections once ``num_timesteps`` reaches each multiple of ``every``; each file is
    written under a temporary name and renamed, the model last, and older checkpoints are
    removed once the new one is complete."""

    def __init__(self, folder: Path, every: int, replay_buffer: bool,
                 elapsed: Callable[[], float]) -> None:
        super().__init__(0)
        self.folder = Path(folder)
        self.every = every
        self.replay_buffer = replay_buffer
        self.elapsed = elapsed
        self.saved: list[int] = []
        self._next = every

    def _init_callback(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next:
            self.save()
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def save(self) -> Path:
        steps = int(self.model.num_timesteps)
        files = checkpoint_files(self.folder, steps)
        if self.replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            with atomic_path(files["replay_buffer"]) as tmp:
                self.model.save_replay_buffer(str(tmp))
        vecnorm = self.model.get_vec_normalize_env()
        if vecnorm is not None:
            with atomic_path(files["vecnormalize"]) as tmp:
                vecnorm.save(str(tmp))
        atomic_write_text(files["meta"], json.dumps({"num_timesteps": steps,
                                                     "wall_time_s": self.elapsed()}))
        with atomic_path(files["model"]) as tmp:
            self.model.save(str(tmp))
        _remove_checkpoints(self.folder, keep=steps)
        self.saved.append(steps)
        return files["model"]


def _checkpoint_extras(checkpoint: Path) -> tuple[Path | None, Path | None, dict[str, Any]]:
    """The VecNormalize statistics, replay buffer and metadata saved with ``checkpoint``
    (``<prefix>_<steps>_steps.zip``), ``None`` / ``{}`` where absent."""
    m = re.fullmatch(r"(.*)_(\d+)_steps", checkpoint.stem)
    if m is None:
        return None, None, {}
    prefix, steps = m.groups()
    vecnorm = checkpoint.with_name(f"{prefix}_vecnormalize_{steps}_steps.pkl")
    buffer = checkpoint.with_name(f"{prefix}_replay_buffer_{steps}_steps.pkl")
    meta_file = checkpoint.with_name(f"{prefix}_{steps}_steps.json")
    meta = json.loads(meta_file.read_text(encoding="utf-8")) if meta_file.is_file() else {}
    return (vecnorm if vecnorm.is_file() else None), (buffer if buffer.is_file() else None), meta


#: The repository root: paths under it are recorded relative to it (a run's records name
#: no directory of the machine it was trained on).
REPO_ROOT = Path(__file__).resolve().parents[2]


def portable(value: object) -> str:
    """``value`` (a path or a command-line word) as recorded in a run's files: a path
    inside the repository relative to its root, anything else unchanged."""
    text = str(value)
    try:
        path = Path(text)
        if path.is_absolute():
            return path.resolve().relative_to(REPO_ROOT).as_posix()
    except (ValueError, OSError):
        pass
    return text


def _zoo_args(args: Args, env_id: str, budget: int, env_kwargs: dict[str, Any],
              plan: RunPlan, hp_file: Path) -> dict[str, Any]:
    """The run's ``args.yml``: rl_zoo3.train's argument names (``env_kwargs`` is what
    ``rl_zoo3.enjoy`` reads)."""
    return {
        "algo": args.algo, "env": env_id, "env_kwargs": env_kwargs, "seed": args.seed,
        "n_timesteps": budget, "conf_file": portable(hp_file), "gym_packages": ["nmpc_gym",
                                                                              *args.imports],
        "eval_freq": plan.eval_every, "eval_episodes": args.eval_episodes,
        "save_freq": plan.checkpoint_every, "log_folder": portable(args.folder),
        "num_threads": args.threads, "device": args.device, "variant": args.variant or "plain",
        "tensorboard_log": args.tensorboard_log, "vec_env": "dummy",
    }


# ---------------------------------------------------------------------------- training loop
class RunLock(_FileLock):
    """An exclusive lock on one run while it trains (:class:`nmpc_gym.jobs.RunLock` on the
    run's folder: the file ``.<EnvName>_<id>.lock`` beside it), so that two sweeps (or a
    sweep and a ``--resume`` by hand) never train the same run folder at once. A second
    trainer raises :class:`RunExistsError` naming the process that holds it; a lock left
    by a process that is gone is taken over."""

    def __init__(self, final: Path) -> None:
        super().__init__(final, hidden=True)
        self.final = Path(final)

    def acquire(self) -> RunLock:
        try:
            super().acquire()
        except LockedError as exc:
            who = exc.holder
            raise RunExistsError(
                f"{self.final} is being trained by process {who.get('pid', '?')} on "
                f"{who.get('host', 'this machine')} since {who.get('since', '?')} (lock file "
                f"{exc.lock_file}); wait for it to finish") from None
        return self


def prepare_run_folder(args: Args, env_id: str) -> tuple[Path, Path, Path | None]:
    """``(final folder, partial folder, checkpoint to resume or None)`` of the run, after
    the overwrite / resume checks (raises :class:`RunExistsError`)."""
    final = store.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)
    partial = store.staging_folder(final)
    if final.exists() and not args.overwrite:
        state = "a complete run" if store.is_complete(final, env_id) else "a run folder"
        raise RunExistsError(f"{final} already holds {state}; pass --overwrite to replace it "
                             "(it is kept until the new run is complete)")
    if args.resume == "last":
        checkpoint = last_checkpoint(partial)
    elif args.resume is not None:
        checkpoint = Path(args.resume)
    else:
        checkpoint = None
        previous = last_checkpoint(partial)
        if previous is not None and not args.overwrite:
            raise RunExistsError(
                f"{partial} holds an interrupted run (checkpoint {previous.name}); pass "
                "--resume to continue it or --overwrite to start again")
    if checkpoint is None and partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    return final, partial, checkpoint


def publish(partial: Path, final: Path) -> None:
    """Rename the finished ``partial`` folder to ``final``, replacing an older run there
    only now."""
    old = final.with_name(f".{final.name}.old")
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    os.replace(partial, final)
    if old.exists():
        shutil.rmtree(old)


def train(args: Args, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Train, evaluate periodically, checkpoint, save and publish the run; returns its
    ``config.json`` record (with ``folder``: where the run is). The run is locked while
    it trains (:class:`RunLock`: a second process on the same run raises
    :class:`RunExistsError`)."""
    env_id = resolve_env_id(args.env, args.imports)
    with RunLock(store.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)):
        return _train(args, argv, env_id)


def _train(args: Args, argv: Sequence[str] | None, env_id: str) -> dict[str, Any]:
    start = time.perf_counter()
    torch.set_num_threads(args.threads)
    hp_file = _hyperparams_path(args.algo, args.hyperparams)
    prepared = prepare_hyperparams(args.algo, env_id, hp_file, args.variant, args.env_kwargs,
                                   args.n_timesteps, args.seed)
    hp, n_stack, n_envs = prepared.kwargs, prepared.frame_stack, prepared.n_envs
    budget, env_kwargs = prepared.n_timesteps, prepared.env_kwargs
    plan = plan_run(args.algo, {**hp, "n_envs": n_envs}, budget, args.eval_freq,
                    args.n_evaluations, args.checkpoint_freq, args.n_checkpoints)
    final = store.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)
    partial = store.staging_folder(final)
    if not final.exists() and store.is_complete(partial, env_id) and not args.overwrite:
        # finished, but stopped while being renamed into place: publish it now
        publish(partial, final)
        config = store.read_record(final)
        config["folder"] = str(final)
        return config
    final, partial, checkpoint = prepare_run_folder(args, env_id)
    files = store.run_files(partial, env_id)
    files["params"].mkdir(parents=True, exist_ok=True)
    resuming = checkpoint is not None
    vecnorm_file, buffer_file, meta = (_checkpoint_extras(checkpoint) if resuming
                                       else (None, None, {}))
    if resuming and files["args_yml"].is_file():
        before = (store.read_yaml(files["args_yml"]) or {}).get("env_kwargs") or {}
        if dict(before) != env_kwargs:
            raise RunExistsError(f"the interrupted run in {partial} was started with env "
                                 f"kwargs {before}, not {env_kwargs}; pass --overwrite "
                                 "to start again")
    prior_wall = float(meta.get("wall_time_s", 0.0))

    def elapsed() -> float:
        return prior_wall + time.perf_counter() - start

    # ---- rl_zoo3's records of the run: hyperparameters, arguments, command
    saved_hp = {k: prepared.saved[k] for k in sorted(prepared.saved)}
    if isinstance(saved_hp.get("normalize"), dict):
        saved_hp["normalize"] = repr(saved_hp["normalize"])
    argv = list(sys.argv[1:] if argv is None else argv)
    command = shlex.join(["nmpc-gym", "train", *map(portable, argv)])
    atomic_write_text(files["config_yml"], yaml.safe_dump(saved_hp, sort_keys=True))
    atomic_write_text(files["args_yml"], yaml.safe_dump(
        _zoo_args(args, env_id, budget, env_kwargs, plan, hp_file), sort_keys=True))
    atomic_write_text(files["command"], command + "\n")

    # ---- envs: training (monitored, normalised) and evaluation (seeded apart)
    train_seed = args.seed + (int(meta.get("num_timesteps", 0)) if resuming else 0)
    venv = make_vec_env(env_id, n_envs, train_seed, partial, append=resuming, **env_kwargs)
    eval_seed = args.seed + EVAL_SEED_OFFSET
    eval_env = make_vec_env(env_id, 1, eval_seed, None, **env_kwargs)
    modes = _env_modes(venv)
    normalize = prepared.normalize  # rl_zoo3's normalize_kwargs (gamma the algorithm's)
    if normalize is not None:
        if vecnorm_file is not None:
            venv = VecNormalize.load(str(vecnorm_file), venv)
            venv.training = True
        else:
            venv = VecNormalize(venv, **normalize)
        eval_env = VecNormalize(eval_env, **{**normalize, "training": False,
                                             "norm_reward": False})
    vecnorm = venv if isinstance(venv, VecNormalize) else None
    if n_stack > 1:  # over the normalisation, as rl_zoo3 stacks
        venv = VecFrameStack(venv, n_stack)
        eval_env = VecFrameStack(eval_env, n_stack)

    # ---- agent (new or resumed) and logger
    tb_log = args.tensorboard_log or None
    if tb_log and importlib.util.find_spec("tensorboard") is None:
        raise RuntimeError("-tb needs tensorboard: pip install tensorboard")
    if resuming:
        agent = ALGOS[args.algo].load(str(checkpoint), env=venv, device=args.device,
                                      tensorboard_log=tb_log)
        if buffer_file is not None and hasattr(agent, "load_replay_buffer"):
            agent.load_replay_buffer(str(buffer_file))
    else:
        agent = make_agent(args.algo, venv, hp, args.seed, args.device, tb_log)
    formats = ["csv"] + (["tensorboard"] if tb_log else [])
    if resuming and files["progress"].is_file():  # keep the interrupted segment's log
        os.replace(files["progress"],
                   partial / f"progress-until-{int(agent.num_timesteps)}.csv")
    logger = configure(str(partial), formats)
    agent.set_logger(logger)

    # ---- callbacks: periodic evaluation (learning curve) and checkpoints
    evaluation = PeriodicEval(eval_env, plan.eval_every, eval_seed,
                              n_eval_episodes=args.eval_episodes, log_path=str(partial),
                              best_model_save_path=None, deterministic=True, verbose=0)
    checkpoints = AtomicCheckpoint(partial, plan.checkpoint_every,
                                   replay_buffer=isinstance(agent, OffPolicyAlgorithm),
                                   elapsed=elapsed)
    if resuming and files["evaluations"].is_file():
        # keep the learning curve of the interrupted run: EvalCallback starts a new one
        with np.load(files["evaluations"]) as old:
            keep = [i for i, t in enumerate(old["timesteps"]) if t <= agent.num_timesteps]
            evaluation.evaluations_timesteps = [int(old["timesteps"][i]) for i in keep]
            evaluation.evaluations_results = [list(old["results"][i]) for i in keep]
            evaluation.evaluations_length = [list(old["ep_lengths"][i]) for i in keep]

    remaining = budget - agent.num_timesteps
    if remaining > 0:
        agent.learn(total_timesteps=remaining, callback=CallbackList([evaluation, checkpoints]),
                    reset_num_timesteps=not resuming, progress_bar=args.progress_bar,
                    tb_log_name=args.algo)
    logger.close()

    # ---- final model, normalisation statistics, records; then publish the run
    agent.save(str(files["model"]))
    if vecnorm is not None:
        vecnorm.save(str(files["vecnormalize"]))
    if not args.keep_checkpoints:
        _remove_checkpoints(partial)
    wall = elapsed()
    config = {
        "complete": True,
        "agent": store.agent_name(args.algo, args.variant),
        "algorithm": args.algo,
        "variant": args.variant,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "env_modes": modes,
        "imports": list(args.imports),
        "seed": args.seed,
        "exp_id": args.seed + 1,
        "n_timesteps": budget,
        "num_timesteps_done": int(agent.num_timesteps),
        "n_envs": n_envs,
        "hyperparameters": saved_hp,
        "hyperparams_file": portable(hp_file),
        "normalize": normalize,
        "model": files["model"].name,
        "vecnormalize": (str(files["vecnormalize"].relative_to(partial))
                         if vecnorm is not None else None),
        "frame_stack": n_stack,
        "resumed_from": portable(checkpoint) if resuming else None,
        "eval": {"every": plan.eval_every, "episodes": args.eval_episodes, "seed": eval_seed,
                 "n": len(evaluation.evaluations_timesteps)},
        "checkpoints": {"every": plan.checkpoint_every, "saved": checkpoints.saved},
        "collection_steps": plan.unit,
        "logger": formats,
        "command": command,
        "versions": versions(),
        "platform": platform.platform(),
        "threads": args.threads,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_time_s": wall,
    }
    atomic_write_text(files["config_json"], json.dumps(config, indent=2, default=str) + "\n")
    venv.close()
    eval_env.close()
    publish(partial, final)
    config["folder"] = str(final)
    return config


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Entry point: parse, train, print a summary as JSON."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    try:
        config = train(args, argv)
    except RunExistsError as exc:
        raise SystemExit(f"error: {exc}") from None
    print(json.dumps({k: config[k] for k in ("agent", "env_id", "seed", "num_timesteps_done",
                                             "wall_time_s", "folder")}), flush=True)
    return config


if __name__ == "__main__":
    main()

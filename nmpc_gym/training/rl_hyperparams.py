"""The hyperparameters of ``nmpc-gym train`` (:mod:`nmpc_gym.training.rl`): an rl-zoo
file's entry read and preprocessed by rl_zoo3's own ``ExperimentManager`` (schedules,
``policy_kwargs``, normalisation, frame stack, action noise), with the variant's
hyperparameters and env kwargs merged, and the plan of a run (the steps it will take, its
evaluation and checkpoint periods)."""

from __future__ import annotations

import argparse
import contextlib
import copy
import inspect
import io
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nmpc_gym.agents import store
from nmpc_gym.agents.zoo_layout import frame_stack

# rl_zoo3's own hyperparameter handling, imported without its process-wide TimeLimit patch
ExperimentManager = store.import_rl_zoo3("rl_zoo3.exp_manager").ExperimentManager
_zoo_utils = store.import_rl_zoo3("rl_zoo3.utils")
ALGOS, linear_schedule = _zoo_utils.ALGOS, _zoo_utils.linear_schedule

__all__ = [
    "ALGOS",
    "HYPERPARAMS_DIR",
    "default_hyperparams_file",
    "Hyperparams",
    "MAX_CHECKPOINTS",
    "MAX_EVALUATIONS",
    "RunPlan",
    "SCHEDULE_KEYS",
    "load_hyperparams",
    "plan_run",
    "prepare_hyperparams",
    "schedule",
]

#: The algorithms this program trains: rl_zoo3's (``rl_zoo3.utils.ALGOS``), by name.
#: The shipped hyperparameter files cover ppo, sac and td3; any other needs
#: ``--hyperparams FILE`` with an entry for the env.
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Upper bounds on what one run writes, whatever the frequencies asked for.
MAX_EVALUATIONS = 100
MAX_CHECKPOINTS = 20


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
    env_wrapper: Callable[[Any], Any] | None = None
    """rl_zoo3's ``env_wrapper`` (``env -> wrapped env``, applied over the monitored env
    as rl_zoo3 applies it), ``None``: none (the ``nmpc-residual`` variants set one)."""


def _manager(algo: str, env_id: str, path: Path, custom: dict[str, Any] | None = None,
             n_timesteps: int = 0, seed: int = 0) -> ExperimentManager:
    return ExperimentManager(argparse.Namespace(), algo, env_id, log_folder="", config=str(path),
                             hyperparams=custom, n_timesteps=n_timesteps, seed=seed, verbose=0)


def _quiet(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with its prints (rl_zoo3 prints what it reads) kept off stdout, whose
    last line is this program's JSON summary."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args)


def default_hyperparams_file(algo: str, env_id: str | None = None) -> Path:
    """The hyperparameter file of ``algo`` on ``env_id`` when none is given: the file the
    env's plant declares (:class:`nmpc_gym.plants.Training` ``hyperparams``), else the
    shipped ``nmpc_gym/training/hyperparams/<algo>.yml``."""
    if env_id is not None:
        from nmpc_gym.envs.registry import tracking_env_class
        from nmpc_gym.plants import plant_info

        cls = tracking_env_class(env_id)
        training = None if cls is None else plant_info(cls.plant).training
        if training is not None and algo in training.hyperparams:
            return Path(training.hyperparams[algo])
    return HYPERPARAMS_DIR / f"{algo}.yml"


def _hyperparams_path(algo: str, path: Path | str | None, env_id: str | None = None) -> Path:
    path = default_hyperparams_file(algo, env_id) if path is None else Path(path)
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
    path = _hyperparams_path(algo, path, env_id)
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
    if vec_env_wrapper is not None or callbacks:
        raise ValueError(f"{path}: vec_env_wrapper and callback are not supported by "
                         "nmpc-gym train (a loaded agent could not rebuild them); train such "
                         "a run with python -m rl_zoo3.train")
    if env_wrapper is not None and "env_wrapper" not in store.VARIANT_HYPERPARAMS[variant]:
        raise ValueError(f"{path}: env_wrapper is only supported as a variant's (a loaded "
                         "agent rebuilds it from its policy kind: --variant nmpc-residual); "
                         "train other wrappers with python -m rl_zoo3.train")
    return Hyperparams(kwargs=kwargs, saved=saved, n_timesteps=int(manager.n_timesteps),
                       n_envs=int(manager.n_envs),
                       normalize=dict(manager.normalize_kwargs) if manager.normalize else None,
                       frame_stack=frame_stack({"frame_stack": manager.frame_stack}),
                       env_kwargs=dict(manager.env_kwargs or {}), env_wrapper=env_wrapper)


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

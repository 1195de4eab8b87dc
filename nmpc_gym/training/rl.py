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

The structure follows CleanRL's scripts: :class:`Args` (the command line),
:func:`nmpc_gym.training.rl_sb3.make_env` (the env factory),
:func:`nmpc_gym.training.rl_sb3.make_agent` (the SB3 agent from the hyperparameters) and
:func:`train` (the loop); the hyperparameters and the run's plan are read by
:mod:`nmpc_gym.training.rl_hyperparams`, the run folders, their lock, the checkpoints and
the resume by :mod:`nmpc_gym.training.rl_runs`.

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
import importlib.util
import json
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

try:
    import torch
    import yaml
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"nmpc_gym.training.rl needs the rl extra: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

from nmpc_gym.agents import store, zoo_layout
from nmpc_gym.agents.agent_loading import LoadedAgent, load_agent
from nmpc_gym.agents.zoo_layout import frame_stack
from nmpc_gym.envs.registry import add_env_arguments, resolve_env_id, short_name
from nmpc_gym.jobs import atomic_write_text, versions
from nmpc_gym.training.rl_hyperparams import (
    ALGOS,
    MAX_CHECKPOINTS,
    MAX_EVALUATIONS,
    RunPlan,
    _hyperparams_path,
    default_hyperparams_file,
    plan_run,
    prepare_hyperparams,
)
from nmpc_gym.training.rl_runs import (
    AtomicCheckpoint,
    RunExistsError,
    RunLock,
    _checkpoint_extras,
    _remove_checkpoints,
    portable,
    prepare_run_folder,
    publish,
)
from nmpc_gym.training.rl_sb3 import PeriodicEval, _env_modes, make_agent, make_vec_env

__all__ = [
    "Args",
    "DEFAULT_FOLDER",
    "EVAL_SEED_OFFSET",
    "LoadedAgent",
    "RunExistsError",
    "RunLock",
    "build_parser",
    "env_short_name",
    "frame_stack",
    "load_agent",
    "main",
    "parse_args",
    "resolve_env_id",
    "train",
]

#: The default store of ``nmpc-gym train`` (relative to the working directory; not
#: versioned). ``--ship`` writes into :data:`nmpc_gym.agents.zoo_layout.AGENTS_ZOO` instead.
DEFAULT_FOLDER = Path("runs") / "zoo"
#: Seed offset of the evaluation env (never the training env's episodes).
EVAL_SEED_OFFSET = 10_000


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
    known = (*zoo_layout.VARIANTS, *zoo_layout.NMPC_VARIANTS)
    if value not in known:
        raise argparse.ArgumentTypeError(
            f"unknown variant {text!r}; known: plain, {', '.join(v for v in known if v)}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of ``nmpc-gym train``."""
    p = argparse.ArgumentParser(prog="nmpc-gym train", description=__doc__.splitlines()[0])
    p.add_argument("--algo", required=True, choices=sorted(ALGOS))
    add_env_arguments(p, many=False, required=True, everywhere=False)
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0,
                   help="training seed (rl_zoo3 exp id seed + 1)")
    p.add_argument("--variant", type=_variant, default="",
                   help="plain (default), residual (action='residual', stored under "
                        "<folder>/residual), stack, or nmpc-residual / nmpc-residual-ocp (a "
                        "residual over NMPC + adaptive EKF, stored under <folder>/<variant>)")
    p.add_argument("-n", "--n-timesteps", type=_int_at_least(1, "--n-timesteps"),
                   default=None, help="budget in env steps (default: the hyperparameter file's)")
    p.add_argument("--hyperparams", "--conf-file", dest="hyperparams", type=Path, default=None,
                   help="rl-zoo style YAML file (default nmpc_gym/training/hyperparams/<algo>.yml)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("-f", "--folder", type=Path, default=None,
                       help=f"the store to write the run to (default {DEFAULT_FOLDER})")
    where.add_argument("--ship", action="store_true",
                       help=f"write to the shipped store {zoo_layout.AGENTS_ZOO.name}/")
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
    ns["folder"] = zoo_layout.AGENTS_ZOO if ship else (ns["folder"] or DEFAULT_FOLDER)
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
    hp_file = args.hyperparams or default_hyperparams_file(args.algo, args.env)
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
def train(args: Args, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Train, evaluate periodically, checkpoint, save and publish the run; returns its
    ``config.json`` record (with ``folder``: where the run is). The run is locked while
    it trains (:class:`RunLock`: a second process on the same run raises
    :class:`RunExistsError`)."""
    env_id = resolve_env_id(args.env, args.imports)
    with RunLock(zoo_layout.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)):
        return _train(args, argv, env_id)


def _train(args: Args, argv: Sequence[str] | None, env_id: str) -> dict[str, Any]:
    start = time.perf_counter()
    torch.set_num_threads(args.threads)
    hp_file = _hyperparams_path(args.algo, args.hyperparams, env_id)
    prepared = prepare_hyperparams(args.algo, env_id, hp_file, args.variant, args.env_kwargs,
                                   args.n_timesteps, args.seed)
    hp, n_stack, n_envs = prepared.kwargs, prepared.frame_stack, prepared.n_envs
    budget, env_kwargs = prepared.n_timesteps, prepared.env_kwargs
    plan = plan_run(args.algo, {**hp, "n_envs": n_envs}, budget, args.eval_freq,
                    args.n_evaluations, args.checkpoint_freq, args.n_checkpoints)
    final = zoo_layout.run_folder(args.folder, args.algo, env_id, args.seed, args.variant)
    partial = zoo_layout.staging_folder(final)
    if not final.exists() and zoo_layout.is_complete(partial, env_id) and not args.overwrite:
        # finished, but stopped while being renamed into place: publish it now
        publish(partial, final)
        config = zoo_layout.read_record(final)
        config["folder"] = str(final)
        return config
    final, partial, checkpoint = prepare_run_folder(args, env_id)
    files = zoo_layout.run_files(partial, env_id)
    files["params"].mkdir(parents=True, exist_ok=True)
    resuming = checkpoint is not None
    vecnorm_file, buffer_file, meta = (_checkpoint_extras(checkpoint) if resuming
                                       else (None, None, {}))
    if resuming and files["args_yml"].is_file():
        before = (zoo_layout.read_yaml(files["args_yml"]) or {}).get("env_kwargs") or {}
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
    venv = make_vec_env(env_id, n_envs, train_seed, partial, append=resuming,
                        wrapper=prepared.env_wrapper, **env_kwargs)
    eval_seed = args.seed + EVAL_SEED_OFFSET
    eval_env = make_vec_env(env_id, 1, eval_seed, None, wrapper=prepared.env_wrapper,
                            **env_kwargs)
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

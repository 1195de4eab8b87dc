"""Train a stable-baselines3 agent (PPO, SAC or TD3) on an nmpc_gym environment.

    python -m train.rl --algo ppo --env nmpc_gym/Arm-v0 [--seed 0] [--n-timesteps N]
        [--out agents_zoo/ppo/Arm-v0] [--log-dir runs/ppo/Arm-v0] [--resume CHECKPOINT.zip]
        [--import MODULE ...]

``--env`` is any registered id of an nmpc_gym tracking env (a user plant registers its
id when ``--import MODULE`` imports it; give it a ``--hyperparams`` file with an entry
for that id) or a short name of a shipped env (``arm``, ``Crane-v0``, ``mobile_robot``).
Needs the rl extra: ``pip install 'nmpc_gym[rl]'`` (torch, stable-baselines3, pyyaml;
TensorBoard logs when tensorboard is installed; the progress bar needs tqdm and rich).

The structure follows CleanRL's single-file scripts: :class:`Args` (the command line),
:func:`make_env` (the env factory), :func:`make_agent` (the SB3 agent from the
hyperparameters) and :func:`train` (the loop: learn with evaluation and checkpoint
callbacks, then save).

Hyperparameters come from ``train/hyperparams/<algo>.yml`` in the rl-baselines3-zoo layout
(keys are env ids; ``n_timesteps``, ``policy``, ``n_envs``, ``normalize``,
``policy_kwargs``, ``noise_type``/``noise_std`` and the algorithm's constructor
arguments), so ``rl_zoo3`` users can pass the same files with ``--conf-file``.

Observations and rewards are normalised with SB3's ``VecNormalize`` (running mean and
std). The observations mix quantities of very different scales (crane rope lengths in
metres next to winch torques in mN*m, absolute robot positions next to velocities), which
an unnormalised MLP learns poorly; the termination penalties (up to 15000 in one step)
make unscaled returns hard for the critics. The statistics are saved next to the model
(``vecnormalize.pkl``) and :func:`load_agent` applies the same observation normalisation
at evaluation, so a loaded agent sees exactly what it saw in training.

Written to ``--out`` (the shipped agents under ``agents_zoo/<algo>/<env>/`` are made by
this program):

- ``model.zip``: the final model; ``vecnormalize.pkl``: its normalisation statistics;
- ``config.json``: algorithm, env id, hyperparameters, seed, budget, the command, package
  versions, wall time, and the checkpoint a resumed run started from;
- ``evaluations.npz``: SB3's ``EvalCallback`` learning curve (deterministic returns on
  ``--eval-episodes`` seeded episodes every ``--eval-freq`` steps);
- ``monitor/*.monitor.csv``: the training episodes (return, length, time).

Written to ``--log-dir``: checkpoints every ``--checkpoint-freq`` steps (model,
``VecNormalize`` statistics and, for SAC/TD3, the replay buffer), TensorBoard event files
when ``tensorboard`` is installed, and ``progress.csv`` (SB3's CSV logger) always.
``--resume`` continues a checkpoint to the budget (``reset_num_timesteps=False``), with its
normalisation statistics and replay buffer when they are next to it.
"""

from __future__ import annotations

import argparse
import ast
import copy
import importlib.util
import json
import platform
import re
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
    import stable_baselines3
    import torch
    import yaml
    from stable_baselines3 import PPO, SAC, TD3
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import (
        CallbackList,
        CheckpointCallback,
        EvalCallback,
    )
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize
except ImportError as _exc:  # pragma: no cover - depends on the installed extras
    raise ImportError(
        f"train.rl needs the rl extra: pip install 'nmpc_gym[rl]' ({_exc})"
    ) from _exc

import nmpc_gym
from nmpc_gym.envs.registry import add_env_arguments, import_modules, resolve_env_id, short_name

__all__ = [
    "ALGOS",
    "Args",
    "LoadedAgent",
    "env_short_name",
    "load_agent",
    "load_hyperparams",
    "make_agent",
    "make_env",
    "resolve_env_id",
    "train",
]

#: The algorithms this program trains, by their lower-case names.
ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Keys of the hyperparameter files that are not constructor arguments of the algorithm.
_ZOO_KEYS = ("n_timesteps", "policy", "n_envs", "normalize", "noise_type", "noise_std",
             "env_wrapper", "frame_stack")
#: Seed offset of the evaluation env (never the training env's episodes).
EVAL_SEED_OFFSET = 10_000


@dataclass
class Args:
    """Command-line arguments of the training program."""

    algo: str
    """Algorithm: ppo, sac or td3."""
    env: str
    """Env id (``nmpc_gym/Arm-v0``) or its short name (``Arm-v0``, ``arm``)."""
    seed: int = 0
    """Seed of the agent, the training envs (seed + i) and the evaluation env."""
    n_timesteps: int | None = None
    """Budget in env steps (default: the hyperparameter file's ``n_timesteps``)."""
    hyperparams: Path | None = None
    """Hyperparameter file (default: ``train/hyperparams/<algo>.yml``)."""
    out: Path | None = None
    """Output directory (default: ``agents_zoo/<algo>/<env>``)."""
    log_dir: Path | None = None
    """Checkpoints and logs (default: ``runs/<algo>/<env>``)."""
    eval_freq: int = 0
    """Evaluate every this many env steps (0: ten evaluations over the budget)."""
    eval_episodes: int = 3
    """Episodes per evaluation."""
    checkpoint_freq: int = 0
    """Checkpoint every this many env steps (0: five checkpoints over the budget)."""
    resume: Path | None = None
    """Checkpoint (a model zip) to continue."""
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


def parse_args(argv: Sequence[str] | None = None) -> Args:
    """Parse the command line into :class:`Args`."""
    p = argparse.ArgumentParser(prog="python -m train.rl", description=__doc__.splitlines()[0])
    p.add_argument("--algo", required=True, choices=sorted(ALGOS))
    add_env_arguments(p, many=False, required=True, everywhere=False)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-timesteps", type=int, default=None, help="budget in env steps")
    p.add_argument("--hyperparams", type=Path, default=None, help="rl-zoo style YAML file")
    p.add_argument("--out", type=Path, default=None, help="output dir for the final agent")
    p.add_argument("--log-dir", type=Path, default=None, help="checkpoints and logs")
    p.add_argument("--eval-freq", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--checkpoint-freq", type=int, default=0)
    p.add_argument("--resume", type=Path, default=None, help="checkpoint zip to continue")
    p.add_argument("--no-progress-bar", dest="progress_bar", action="store_false")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--env-kwargs", type=json.loads, default={},
                   help='gym.make keyword arguments as JSON, e.g. \'{"disturbance_scale": 2}\'')
    ns = p.parse_args(argv)
    args = Args(**vars(ns))
    try:
        args.env = resolve_env_id(args.env, args.imports)
    except ValueError as exc:
        p.error(str(exc))
    if args.n_timesteps is not None and args.n_timesteps < 1:
        p.error("--n-timesteps must be >= 1")
    if args.eval_episodes < 1:
        p.error("--eval-episodes must be >= 1")
    if args.resume is not None and not args.resume.is_file():
        p.error(f"--resume: no such checkpoint {args.resume}")
    return args


# ---------------------------------------------------------------------------- env ids
def env_short_name(env_id: str) -> str:
    """``nmpc_gym/Arm-v0`` -> ``Arm-v0`` (the folder name under ``agents_zoo/<algo>/``)."""
    return short_name(env_id)


# ---------------------------------------------------------------------- hyperparameters
def _eval_kwargs_string(text: str) -> Any:
    """Evaluate an rl-zoo hyperparameter string such as ``"dict(net_arch=[64, 64])"``.

    Only literals, lists, tuples, dicts and ``dict(...)`` calls are accepted (no arbitrary
    code, unlike rl_zoo3's ``eval``)."""

    def convert(node: ast.AST) -> Any:
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id == "dict" and not node.args:
            return {kw.arg: convert(kw.value) for kw in node.keywords}
        if isinstance(node, ast.Dict):
            return {convert(k): convert(v) for k, v in zip(node.keys, node.values)}
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [convert(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -convert(node.operand)
        raise ValueError(f"unsupported expression in hyperparameter {text!r}")

    return convert(ast.parse(text, mode="eval").body)


def load_hyperparams(algo: str, env_id: str, path: Path | None = None) -> dict[str, Any]:
    """The hyperparameters of ``algo`` on ``env_id`` from an rl-zoo style YAML file, with
    ``normalize`` and ``policy_kwargs`` strings parsed."""
    path = HYPERPARAMS_DIR / f"{algo}.yml" if path is None else Path(path)
    with open(path, encoding="utf-8") as f:
        table = yaml.safe_load(f)
    if env_id not in table:
        raise KeyError(f"{path} has no entry for {env_id} (entries: {sorted(table)})")
    hp = dict(table[env_id])
    for key in ("normalize", "policy_kwargs"):
        if isinstance(hp.get(key), str):
            hp[key] = _eval_kwargs_string(hp[key])
    if hp.get("normalize") is True:
        hp["normalize"] = {"norm_obs": True, "norm_reward": True}
    return hp


# ---------------------------------------------------------------------------- env factory
def make_env(env_id: str, seed: int, monitor_file: Path | None = None,
             append: bool = False, **env_kwargs: Any) -> Callable[[], gym.Env]:
    """A thunk building one (monitored) env, seeded on its first reset."""

    def thunk() -> gym.Env:
        env = gym.make(env_id, **env_kwargs)
        env = Monitor(env, None if monitor_file is None else str(monitor_file),
                      override_existing=not append)
        env.action_space.seed(seed)
        env.reset(seed=seed)
        return env

    return thunk


def make_vec_env(env_id: str, n_envs: int, seed: int, monitor_dir: Path | None,
                 append: bool = False, **env_kwargs: Any) -> VecEnv:
    """``n_envs`` envs in a ``DummyVecEnv`` (env ``i`` seeded with ``seed + i``)."""
    thunks = [
        make_env(env_id, seed + i, None if monitor_dir is None else monitor_dir / str(i),
                 append, **env_kwargs)
        for i in range(n_envs)
    ]
    venv = DummyVecEnv(thunks)
    venv.seed(seed)
    return venv


# ---------------------------------------------------------------------------- agent
def make_agent(algo: str, venv: VecEnv, hyperparams: dict[str, Any], seed: int,
               device: str = "cpu", tensorboard_log: str | None = None) -> BaseAlgorithm:
    """The SB3 agent of ``algo`` with the constructor arguments of ``hyperparams``."""
    # a deep copy: SB3 adds keys to the policy_kwargs dict it is given
    kwargs = copy.deepcopy({k: v for k, v in hyperparams.items() if k not in _ZOO_KEYS})
    noise_type = hyperparams.get("noise_type")
    if noise_type is not None:
        if noise_type != "normal":
            raise ValueError(f"noise_type {noise_type!r} is not supported (only 'normal')")
        n = venv.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(
            np.zeros(n), float(hyperparams.get("noise_std", 0.1)) * np.ones(n))
    return ALGOS[algo](hyperparams.get("policy", "MlpPolicy"), venv, seed=seed, device=device,
                       tensorboard_log=tensorboard_log, verbose=0, **kwargs)


def _checkpoint_extras(checkpoint: Path) -> tuple[Path | None, Path | None]:
    """The VecNormalize statistics and replay buffer that ``CheckpointCallback`` saved with
    ``checkpoint`` (``<prefix>_<steps>_steps.zip``), or ``None`` where absent."""
    m = re.fullmatch(r"(.*)_(\d+)_steps", checkpoint.stem)
    if m is None:
        return None, None
    prefix, steps = m.groups()
    vecnorm = checkpoint.with_name(f"{prefix}_vecnormalize_{steps}_steps.pkl")
    buffer = checkpoint.with_name(f"{prefix}_replay_buffer_{steps}_steps.pkl")
    return (vecnorm if vecnorm.is_file() else None), (buffer if buffer.is_file() else None)


def _versions() -> dict[str, str]:
    return {
        "nmpc_gym": nmpc_gym.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


# ---------------------------------------------------------------------------- training loop
def train(args: Args, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Train, evaluate periodically, checkpoint and save; returns the config JSON."""
    start = time.perf_counter()
    torch.set_num_threads(args.threads)
    env_id = resolve_env_id(args.env, args.imports)
    name = env_short_name(env_id)
    hp = load_hyperparams(args.algo, env_id, args.hyperparams)
    budget = int(args.n_timesteps or hp["n_timesteps"])
    n_envs = int(hp.get("n_envs", 1))
    out = Path(args.out or Path("agents_zoo") / args.algo / name)
    log_dir = Path(args.log_dir or Path("runs") / args.algo / name)
    out.mkdir(parents=True, exist_ok=True)
    log_dir.mkdir(parents=True, exist_ok=True)
    (out / "monitor").mkdir(exist_ok=True)
    resuming = args.resume is not None

    # ---- envs: training (monitored, normalised) and evaluation (seeded apart)
    venv = make_vec_env(env_id, n_envs, args.seed, out / "monitor", append=resuming,
                        **args.env_kwargs)
    eval_env = make_vec_env(env_id, 1, args.seed + EVAL_SEED_OFFSET, None, **args.env_kwargs)
    normalize = hp.get("normalize") or {}
    vecnorm_file, buffer_file = _checkpoint_extras(args.resume) if resuming else (None, None)
    if normalize:
        gamma = float(hp.get("gamma", 0.99))
        if vecnorm_file is not None:
            venv = VecNormalize.load(str(vecnorm_file), venv)
            venv.training = True
        else:
            venv = VecNormalize(venv, gamma=gamma, **normalize)
        eval_env = VecNormalize(eval_env, gamma=gamma, training=False, norm_reward=False,
                                norm_obs=bool(normalize.get("norm_obs", True)))

    # ---- agent (new or resumed) and logger
    has_tb = importlib.util.find_spec("tensorboard") is not None
    tb_log = str(log_dir / "tensorboard") if has_tb else None
    if resuming:
        agent = ALGOS[args.algo].load(str(args.resume), env=venv, device=args.device,
                                      tensorboard_log=tb_log)
        if buffer_file is not None and hasattr(agent, "load_replay_buffer"):
            agent.load_replay_buffer(str(buffer_file))
    else:
        agent = make_agent(args.algo, venv, hp, args.seed, args.device, tb_log)
    formats = ["csv"] + (["tensorboard"] if has_tb else [])
    agent.set_logger(configure(str(log_dir), formats))

    # ---- callbacks: periodic evaluation (learning curve) and checkpoints
    eval_freq = args.eval_freq or max(budget // 10, 1)
    ckpt_freq = args.checkpoint_freq or max(budget // 5, 1)
    callbacks = CallbackList([
        EvalCallback(eval_env, n_eval_episodes=args.eval_episodes,
                     eval_freq=max(eval_freq // n_envs, 1), log_path=str(out),
                     best_model_save_path=None, deterministic=True, verbose=0),
        CheckpointCallback(max(ckpt_freq // n_envs, 1), str(log_dir / "checkpoints"),
                           name_prefix="rl_model", save_vecnormalize=bool(normalize),
                           save_replay_buffer=args.algo in ("sac", "td3")),
    ])
    if resuming and (out / "evaluations.npz").is_file():
        # keep the learning curve of the interrupted run: EvalCallback starts a new one
        old = np.load(out / "evaluations.npz")
        cb = callbacks.callbacks[0]
        cb.evaluations_timesteps = [int(t) for t in old["timesteps"]
                                    if t <= agent.num_timesteps]
        keep = len(cb.evaluations_timesteps)
        cb.evaluations_results = [list(r) for r in old["results"][:keep]]
        cb.evaluations_length = [list(r) for r in old["ep_lengths"][:keep]]

    remaining = budget - agent.num_timesteps
    if remaining > 0:
        agent.learn(total_timesteps=remaining, callback=callbacks,
                    reset_num_timesteps=not resuming, progress_bar=args.progress_bar,
                    tb_log_name=args.algo)

    # ---- final model, normalisation statistics, config
    agent.save(str(out / "model.zip"))
    if isinstance(venv, VecNormalize):
        venv.save(str(out / "vecnormalize.pkl"))
    wall = time.perf_counter() - start
    argv = list(sys.argv[1:] if argv is None else argv)
    config = {
        "algorithm": args.algo,
        "env_id": env_id,
        "env_kwargs": args.env_kwargs,
        "imports": list(args.imports),
        "seed": args.seed,
        "n_timesteps": budget,
        "num_timesteps_done": int(agent.num_timesteps),
        "n_envs": n_envs,
        "hyperparameters": {k: (v if not isinstance(v, Path) else str(v)) for k, v in hp.items()},
        "normalize": normalize,
        "vecnormalize": "vecnormalize.pkl" if isinstance(venv, VecNormalize) else None,
        "resumed_from": str(args.resume) if resuming else None,
        "eval": {"freq": eval_freq, "episodes": args.eval_episodes,
                 "seed": args.seed + EVAL_SEED_OFFSET},
        "logger": formats,
        "command": shlex.join(["python", "-m", "train.rl", *argv]),
        "versions": _versions(),
        "platform": platform.platform(),
        "threads": args.threads,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_time_s": wall,
    }
    (out / "config.json").write_text(json.dumps(config, indent=2, default=str) + "\n",
                                     encoding="utf-8")
    venv.close()
    eval_env.close()
    return config


# ---------------------------------------------------------------------------- loading
class LoadedAgent:
    """A trained SB3 agent with its observation normalisation, with SB3's ``predict``.

    :param model: the SB3 model.
    :param vecnormalize: the training ``VecNormalize`` (its observation statistics;
        ``None``: no normalisation).
    :param config: the agent's ``config.json`` (empty when there is none).
    """

    def __init__(self, model: BaseAlgorithm, vecnormalize: VecNormalize | None,
                 config: dict[str, Any]) -> None:
        self.model = model
        self.vecnormalize = vecnormalize
        self.config = config

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The action for ``observation`` (one or a batch), normalised as in training."""
        obs = np.asarray(observation, dtype=np.float32)
        if self.vecnormalize is not None:
            obs = self.vecnormalize.normalize_obs(obs).astype(np.float32)
        return self.model.predict(obs, state=state, episode_start=episode_start,
                                  deterministic=deterministic)


def load_agent(path: str | Path, algo: str | None = None, env: gym.Env | str | None = None,
               device: str = "cpu") -> LoadedAgent:
    """Load ``model.zip`` (or a directory holding it) with the ``vecnormalize.pkl`` and
    ``config.json`` next to it.

    :param algo: ppo, sac or td3 (default: from ``config.json``).
    :param env: an env or env id the agent must fit (observation and action spaces, and
        the env id of ``config.json``); a mismatch raises ``ValueError``.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise FileNotFoundError(f"no model file {path}")
    folder = path.parent
    config: dict[str, Any] = {}
    if (folder / "config.json").is_file():
        config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    algo = (algo or config.get("algorithm") or "").lower()
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r} for {path}; known: {sorted(ALGOS)}")
    model = ALGOS[algo].load(str(path), device=device)
    if env is not None:
        made = isinstance(env, str)
        if made:  # a user plant's module registers its id
            import_modules(config.get("imports") or ())
        e = gym.make(env) if made else env
        try:
            env_id = e.spec.id if e.spec is not None else None
            trained_on = config.get("env_id")
            if trained_on is not None and env_id is not None and trained_on != env_id:
                raise ValueError(f"{path} was trained on {trained_on}, not {env_id}")
            if model.observation_space.shape != e.observation_space.shape:
                raise ValueError(
                    f"{path} expects observations of shape {model.observation_space.shape}, "
                    f"{env_id} gives {e.observation_space.shape}")
            if model.action_space.shape != e.action_space.shape:
                raise ValueError(
                    f"{path} gives actions of shape {model.action_space.shape}, "
                    f"{env_id} takes {e.action_space.shape}")
        finally:
            if made:
                e.close()
    vecnorm = None
    vn_file = folder / (config.get("vecnormalize") or "vecnormalize.pkl")
    if vn_file.is_file():
        import pickle

        with open(vn_file, "rb") as f:
            vecnorm = pickle.load(f)
        vecnorm.training = False
    return LoadedAgent(model, vecnorm, config)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Entry point: parse, train, print the config as JSON."""
    argv = list(sys.argv[1:] if argv is None else argv)
    config = train(parse_args(argv), argv)
    print(json.dumps({k: config[k] for k in ("algorithm", "env_id", "seed", "n_timesteps",
                                             "wall_time_s")}), flush=True)
    return config


if __name__ == "__main__":
    main()

"""The distilled NMPC (``nmpc-distilled``): an MLP policy imitating NMPC + adaptive EKF,
trained by DAgger (Ross, Gordon and Bagnell 2011) on the RL agents' observation.

The expert is the paper's controller with the adaptive EKF (parameters and noise,
``NMPCPolicy.for_env(env, estimator=adaptive_settings(spec, parameters=True,
noise=True))``, the board's ``nmpc-adaptive``). It sees the env's default observation
(``observation="relative"``: measurement, reference preview, reference-relative
features), the same one the student sees. DAgger:

- round 0: the expert drives; every visited observation is labelled with its action;
- round k >= 1: the student drives (at each step the expert's action is applied instead
  with probability ``beta``); the expert runs alongside on the same observations, its EKF
  told the action really applied (:meth:`NMPCPolicy.set_applied_action
  <nmpc_gym.agents.nmpc.NMPCPolicy.set_applied_action>`), and labels every visited
  observation with the action it would take;
- after each round the student is refit on all the data gathered so far (mean squared
  error of its action in [-1, 1] to the expert's, Adam, early stopping on held-out
  episodes: the last ``ceil(val_fraction * E)`` episodes of every round).

The student is a stable-baselines3 PPO ``MlpPolicy`` (the shipped PPO agents' network,
``net_arch`` pi [64, 64]) whose actor (``mlp_extractor.policy_net`` + ``action_net``) is
trained directly: its deterministic ``predict`` is the mean, clipped to [-1, 1]. The
observation statistics of the data (mean and variance of every observation entry) are
the run's ``VecNormalize`` (``norm_obs`` only). The result is a run folder of the zoo
layout (:mod:`nmpc_gym.agents.store`)::

    <folder>/ppo/<EnvName>_<seed + 1>/
        <EnvName>.zip, <EnvName>/{config.yml, args.yml, vecnormalize.pkl, command.txt},
        config.json  (complete, env steps of data, DAgger rounds, data seeds, wall time)

that the store loads like any PPO agent (``nmpc-gym evaluate --policy ppo:RUN_FOLDER``,
or every training seed with ``--policy ppo --zoo <folder>``).

Episode seeds of the data are :func:`data_seed` (from :data:`DATA_SEED_BASE` = 2000 on),
disjoint from the board's episode seeds 0-15 and from the RL evaluation seeds (10000 on).
A run is resumable at round granularity (``resume=True``): each finished round's data and
student are kept in the run's staging folder until the run is complete.

Needs the rl extra (``pip install 'nmpc_gym[rl]'``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import platform
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents import zoo_layout

__all__ = [
    "BOARD_SEEDS",
    "DATA_SEED_BASE",
    "DAggerConfig",
    "DAggerResult",
    "RoundData",
    "actor_mean",
    "collect_round",
    "data_seed",
    "fit_student",
    "main",
    "make_student",
    "parse_args",
    "run_dagger",
    "train_distilled",
]

#: The board's episode seeds (``nmpc-gym leaderboard``): never used for data.
BOARD_SEEDS = range(0, 16)
#: The first episode seed of the data (the project's RL evaluation seeds start at 10000).
DATA_SEED_BASE = 2000
#: Episode seeds per training seed: training seed s uses seeds
#: ``DATA_SEED_BASE + s * SEEDS_PER_TRAINING_SEED + i``, i < 8000 (below 10000 for s = 0).
SEEDS_PER_TRAINING_SEED = 100_000
_MAX_EPISODES = 8000
#: The student's network: the shipped PPO agents' (``train/hyperparams/ppo.yml``).
POLICY_KWARGS: dict[str, Any] = {"log_std_init": -1.5,
                                 "net_arch": {"pi": [64, 64], "vf": [64, 64]}}
#: The fewest optimiser steps of one training epoch (small data sets are passed over
#: several times per epoch, so that early stopping's patience is not a handful of steps).
MIN_UPDATES = 16
#: The expert, as the board names it.
EXPERT = "nmpc-adaptive"
#: The agent name recorded in the run's ``config.json``.
AGENT = "nmpc-distilled"


def data_seed(train_seed: int, episode: int) -> int:
    """The env seed of data episode ``episode`` (counted over all rounds) of the run with
    training seed ``train_seed``: ``2000 + 100000 * train_seed + episode``; never one of
    the board's seeds 0-15 nor of the RL evaluation's (10000 + i) for training seed 0."""
    train_seed = _int_at_least("train_seed", train_seed, 0)
    episode = _int_at_least("episode", episode, 0)
    if episode >= _MAX_EPISODES:
        raise ValueError(f"a run has at most {_MAX_EPISODES} data episodes (seeds "
                         f"{DATA_SEED_BASE} + 100000 * seed + i, i < {_MAX_EPISODES}), got "
                         f"episode {episode}")
    return DATA_SEED_BASE + SEEDS_PER_TRAINING_SEED * train_seed + episode


# ---------------------------------------------------------------------------- checks
def _int_at_least(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer >= {low}, got {value!r}")
    if int(value) < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value}")
    return int(value)


def _float_in(name: str, value: object, low: float, high: float, *,
              open_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number in {'(' if open_low else '['}{low}, {high}], "
                        f"got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v > high or v < low or (open_low and v == low):
        raise ValueError(f"{name} must be a number in {'(' if open_low else '['}{low}, "
                         f"{high}], got {value!r}")
    return v


@dataclass(frozen=True)
class DAggerConfig:
    """The settings of one DAgger run.

    :param env_id: a registered nmpc_gym tracking env (``nmpc_gym/Arm-v0``, ...); the
        student sees its default observation.
    :param seed: the training seed (network initialisation, minibatch order, beta mixing,
        data seeds :func:`data_seed`); the run folder's exp id is ``seed + 1``.
    :param rounds: DAgger rounds (>= 1; round 0 is the expert's, so ``rounds=1`` is plain
        behaviour cloning).
    :param episodes_per_round: data episodes per round (>= 2: at least one is held out).
    :param beta: probability that the expert's action is applied in a step of a round
        k >= 1 (0: the student always drives, DAgger's usual choice after round 0).
    :param max_env_steps: the most env steps of data in all (the collection stops a
        round's episodes once it is reached).
    :param episode_steps: cut every data episode to this many samples (``None``: the
        env's time limit).
    :param val_fraction: fraction of each round's episodes held out for early stopping.
    :param n_envs: episodes run side by side (the student predicts them as one batch).
    :param epochs: the most training epochs per refit.
    :param patience: epochs without a better held-out error before a refit stops.
    :param batch_size: minibatch size (samples).
    :param learning_rate: Adam's step size.
    """

    env_id: str
    seed: int = 0
    rounds: int = 5
    episodes_per_round: int = 16
    beta: float = 0.0
    max_env_steps: int = 200_000
    episode_steps: int | None = None
    val_fraction: float = 0.2
    n_envs: int = 8
    epochs: int = 200
    patience: int = 15
    batch_size: int = 256
    learning_rate: float = 1e-3

    def __post_init__(self) -> None:
        if not isinstance(self.env_id, str) or self.env_id not in gym.registry:
            known = sorted(k for k in gym.registry if k.startswith("nmpc_gym/"))
            raise ValueError(f"env_id must be a registered env id, one of {known} (or a user "
                             f"plant's), got {self.env_id!r}")
        _int_at_least("seed", self.seed, 0)
        _int_at_least("rounds", self.rounds, 1)
        _int_at_least("episodes_per_round", self.episodes_per_round, 2)
        _float_in("beta", self.beta, 0.0, 1.0)
        _int_at_least("max_env_steps", self.max_env_steps, 1)
        if self.episode_steps is not None:
            _int_at_least("episode_steps", self.episode_steps, 1)
        _float_in("val_fraction", self.val_fraction, 0.0, 0.5, open_low=True)
        _int_at_least("n_envs", self.n_envs, 1)
        _int_at_least("epochs", self.epochs, 1)
        _int_at_least("patience", self.patience, 1)
        _int_at_least("batch_size", self.batch_size, 1)
        _float_in("learning_rate", self.learning_rate, 0.0, 1.0, open_low=True)
        if self.rounds * self.episodes_per_round > _MAX_EPISODES:
            raise ValueError(f"rounds * episodes_per_round must be at most {_MAX_EPISODES} "
                             f"(the data seeds of one training seed), got "
                             f"{self.rounds * self.episodes_per_round}")

    @property
    def n_val(self) -> int:
        """Held-out episodes per round (at least 1, at most E - 1)."""
        E = self.episodes_per_round
        return min(max(1, math.ceil(self.val_fraction * E)), E - 1)


# ---------------------------------------------------------------------------- the student
def make_student(env: gym.Env, seed: int) -> Any:
    """A fresh SB3 PPO with an ``MlpPolicy`` of :data:`POLICY_KWARGS` for ``env`` (on the
    CPU, seeded)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: env])
    return PPO("MlpPolicy", venv, policy_kwargs=dict(POLICY_KWARGS), seed=int(seed),
               device="cpu", verbose=0)


def actor_mean(policy: Any, obs: Any) -> Any:
    """The mean action of the SB3 actor-critic ``policy`` for normalised observations
    ``obs`` (a torch tensor, batch first): ``action_net(policy_net(features))``, what its
    deterministic ``predict`` returns before clipping."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def _normaliser(env: gym.Env, obs: np.ndarray) -> Any:
    """A ``VecNormalize`` (``norm_obs`` only) holding the mean and variance of ``obs``."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    vn = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=True, norm_reward=False,
                      training=False)
    data = np.asarray(obs, dtype=np.float64)
    vn.obs_rms.mean = data.mean(axis=0)
    vn.obs_rms.var = data.var(axis=0)
    vn.obs_rms.count = float(len(data))
    return vn


@dataclass
class FitResult:
    """One refit of the student: held-out and training MSE (action units squared, per
    action entry) at the best epoch, epochs run, and the held-out MSE of the constant
    predictor (the training labels' mean) for scale."""

    val_mse: float
    train_mse: float
    epochs: int
    best_epoch: int
    val_mse_constant: float


def fit_student(model: Any, vecnorm: Any, obs: np.ndarray, act: np.ndarray,
                is_val: np.ndarray, cfg: DAggerConfig, rng: np.random.Generator) -> FitResult:
    """Refit the actor of ``model`` (warm-started from its current weights) on the
    observations ``obs`` (raw, normalised here with ``vecnorm``) and the expert's actions
    ``act`` in [-1, 1], minimising the mean squared error with Adam (an epoch: one pass
    over the training rows in random order, several where that makes fewer than
    :data:`MIN_UPDATES` minibatches); stops when the error on the held-out rows
    (``is_val``) has not improved for ``cfg.patience`` epochs and keeps the best epoch's
    weights."""
    import torch

    policy = model.policy
    x = torch.as_tensor(vecnorm.normalize_obs(obs.astype(np.float32)), dtype=torch.float32)
    y = torch.as_tensor(act, dtype=torch.float32)
    tr, va = np.flatnonzero(~is_val), np.flatnonzero(is_val)
    if len(tr) == 0 or len(va) == 0:
        raise ValueError("fitting needs training and held-out samples")
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    opt = torch.optim.Adam(params, lr=cfg.learning_rate)

    def mse(rows: np.ndarray) -> float:
        with torch.no_grad():
            return float(((actor_mean(policy, x[rows]).clamp(-1, 1) - y[rows]) ** 2).mean())

    best = (mse(va), 0, _actor_state(policy))
    epoch = 0
    policy.set_training_mode(True)
    # an epoch is one pass over the training rows, or as many as make MIN_UPDATES steps
    passes = math.ceil(MIN_UPDATES / math.ceil(len(tr) / cfg.batch_size))
    for epoch in range(1, cfg.epochs + 1):
        order = np.concatenate([tr[rng.permutation(len(tr))] for _ in range(passes)])
        for start in range(0, len(order), cfg.batch_size):
            rows = order[start:start + cfg.batch_size]
            loss = ((actor_mean(policy, x[rows]) - y[rows]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        err = mse(va)
        if err < best[0]:
            best = (err, epoch, _actor_state(policy))
        elif epoch - best[1] >= cfg.patience:
            break
    policy.set_training_mode(False)
    _load_actor_state(policy, best[2])
    const = y[tr].mean(dim=0)
    val_const = float(((const - y[va]) ** 2).mean())
    return FitResult(best[0], mse(tr), epoch, best[1], val_const)


def _actor_state(policy: Any) -> dict[str, Any]:
    return {k: v.detach().clone() for k, v in policy.state_dict().items()}


def _load_actor_state(policy: Any, state: dict[str, Any]) -> None:
    policy.load_state_dict(state)


# ---------------------------------------------------------------------------- collection
@dataclass
class RoundData:
    """The data of one DAgger round: observations (float32, ``(n, obs_dim)``), the
    expert's labels (actions in [-1, 1], ``(n, nu)``), the episode index of each row
    (counted over the whole run), the seeds of the episodes, the env steps taken, and
    each episode's tracking RMSE (in the plant's output units) under the driver."""

    obs: np.ndarray
    act: np.ndarray
    episode: np.ndarray
    seeds: list[int]
    env_steps: int
    rmse: list[float] = field(default_factory=list)

    def save(self, path: Path) -> None:
        """Write to ``path`` (npz)."""
        np.savez(path, obs=self.obs, act=self.act, episode=self.episode,
                 seeds=np.asarray(self.seeds, dtype=np.int64), env_steps=self.env_steps,
                 rmse=np.asarray(self.rmse, dtype=np.float64))

    @classmethod
    def load(cls, path: Path) -> RoundData:
        """Read what :meth:`save` wrote."""
        with np.load(path) as d:
            return cls(d["obs"], d["act"], d["episode"], [int(s) for s in d["seeds"]],
                       int(d["env_steps"]), [float(r) for r in d["rmse"]])


def _expert(env: gym.Env) -> Any:
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.agents.nmpc import NMPCPolicy

    est = adaptive_settings(env.unwrapped.plant_spec, parameters=True, noise=True)
    return NMPCPolicy.for_env(env, estimator=est)


def collect_round(envs: list[gym.Env], experts: list[Any], seeds: list[int],
                  first_episode: int, student: Any | None, beta: float,
                  rng: np.random.Generator, episode_steps: int | None = None,
                  step_budget: int | None = None) -> RoundData:
    """Run the episodes of ``seeds`` (``env.reset(seed=...)``), ``len(envs)`` side by side,
    and label every visited observation with the expert's action.

    :param envs: the envs (one per row; each with its own expert in ``experts``).
    :param student: a callable ``student(obs_batch) -> actions`` in [-1, 1] that drives
        (``None``: the expert drives); each step the expert's action is applied instead
        with probability ``beta``. The expert's EKF is told the action applied.
    :param first_episode: the run-wide index of the first episode (rows' ``episode``).
    :param episode_steps: cut episodes to this many steps (``None``: the env's limit).
    :param step_budget: stop starting episodes and cut running ones when the round has
        taken this many env steps (``None``: no limit).
    """
    n = len(envs)
    queue = list(enumerate(seeds))
    rows: list[tuple[int, int] | None] = [None] * n  # (episode index, seed) per row
    obs = [None] * n
    t = [0] * n
    err2: list[float] = [0.0] * n
    starts = [True] * n
    out_obs: list[np.ndarray] = []
    out_act: list[np.ndarray] = []
    out_ep: list[int] = []
    rmse: dict[int, float] = {}
    used: list[int] = []
    steps = 0

    def budget_left() -> bool:
        return step_budget is None or steps < step_budget

    def start(i: int) -> None:
        if queue and budget_left():
            j, s = queue.pop(0)
            rows[i] = (j, s)
            used.append(s)
            obs[i], _ = envs[i].reset(seed=s)
            t[i], err2[i], starts[i] = 0, 0.0, True
        else:
            rows[i] = None

    for i in range(n):
        start(i)
    while any(r is not None for r in rows):
        active = [i for i in range(n) if rows[i] is not None]
        batch = np.stack([obs[i] for i in active]).astype(np.float32)
        labels = np.stack([np.asarray(experts[i].predict(
            obs[i], episode_start=np.array([starts[i]]))[0], dtype=np.float32)
            for i in active])
        if student is None:
            applied = labels
        else:
            applied = np.clip(np.asarray(student(batch), dtype=np.float32), -1.0, 1.0)
            if beta > 0.0:
                mix = rng.random(len(active)) < beta
                applied = np.where(mix[:, None], labels, applied)
        for k, i in enumerate(active):
            if not budget_left():  # the budget ran out on an earlier row of this step
                if t[i]:
                    rmse[rows[i][0]] = math.sqrt(err2[i] / t[i])
                rows[i] = None
                continue
            if student is not None:
                experts[i].set_applied_action(applied[k], 0)
            out_obs.append(batch[k])
            out_act.append(labels[k])
            out_ep.append(first_episode + rows[i][0])
            obs[i], _, term, trunc, info = envs[i].step(applied[k])
            steps += 1
            t[i] += 1
            starts[i] = False
            err2[i] += float(np.sum(np.square(info["tracking_error"])))
            cut = episode_steps is not None and t[i] >= episode_steps
            if term or trunc or cut or not budget_left():
                rmse[rows[i][0]] = math.sqrt(err2[i] / t[i])
                start(i)
    nu = envs[0].action_space.shape[-1]
    dim = envs[0].observation_space.shape[-1]
    return RoundData(np.asarray(out_obs, dtype=np.float32).reshape(-1, dim),
                     np.asarray(out_act, dtype=np.float32).reshape(-1, nu),
                     np.asarray(out_ep, dtype=np.int64), sorted(used), steps,
                     [rmse[j] for j in sorted(rmse)])


# ---------------------------------------------------------------------------- DAgger
@dataclass
class DAggerResult:
    """What :func:`run_dagger` made: the student (SB3 PPO), its observation statistics
    (``VecNormalize``), the data of every round, and per round the refit's errors."""

    model: Any
    vecnormalize: Any
    rounds: list[RoundData]
    fits: list[FitResult]
    wall_time_s: float

    @property
    def env_steps(self) -> int:
        """Env steps of data, all rounds (expert- and student-driven)."""
        return sum(r.env_steps for r in self.rounds)

    @property
    def seeds(self) -> list[int]:
        """The env seeds of the data episodes, all rounds."""
        return [s for r in self.rounds for s in r.seeds]


def _student_fn(model: Any, vecnorm: Any) -> Any:
    import torch

    def act(batch: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(vecnorm.normalize_obs(batch), dtype=torch.float32)
        with torch.no_grad():
            return actor_mean(model.policy, x).clamp(-1.0, 1.0).numpy()

    return act


def _log(verbose: bool, message: str) -> None:
    if verbose:
        print(message, flush=True)


def run_dagger(cfg: DAggerConfig, work: Path | None = None, verbose: bool = False
               ) -> DAggerResult:
    """DAgger for ``cfg`` (see the module's docstring). With ``work`` (a folder), every
    finished round's data (``round_<k>.npz``) and the student after it
    (``student_<k>.pt``) are kept there, and a call with the same ``work`` continues
    after the last finished round."""
    import torch

    if not isinstance(cfg, DAggerConfig):
        raise TypeError(f"cfg must be a DAggerConfig, got {type(cfg).__name__}")
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    n_envs = min(cfg.n_envs, cfg.episodes_per_round)
    envs = [gym.make(cfg.env_id) for _ in range(n_envs)]
    experts = [_expert(e) for e in envs]
    model = make_student(gym.make(cfg.env_id), cfg.seed)
    rounds: list[RoundData] = []
    fits: list[FitResult] = []
    vecnorm = None
    done_before = 0.0
    if work is not None:
        work.mkdir(parents=True, exist_ok=True)
        state = _read_state(work)
        done_before = float(state.get("wall_time_s", 0.0))
        for k in range(int(state.get("rounds_done", 0))):
            rounds.append(RoundData.load(work / f"round_{k}.npz"))
            fits.append(FitResult(**state["fits"][k]))
        if rounds:
            model.policy.load_state_dict(torch.load(work / f"student_{len(rounds) - 1}.pt"))
            vecnorm = _normaliser(gym.make(cfg.env_id), np.concatenate([r.obs for r in rounds]))
            rng = np.random.default_rng([cfg.seed, len(rounds)])
            _log(verbose, f"resumed after round {len(rounds) - 1}")
    try:
        for k in range(len(rounds), cfg.rounds):
            used = sum(r.env_steps for r in rounds)
            if used >= cfg.max_env_steps:
                _log(verbose, f"step budget {cfg.max_env_steps} reached before round {k}")
                break
            E = cfg.episodes_per_round
            seeds = [data_seed(cfg.seed, k * E + j) for j in range(E)]
            student = None if k == 0 else _student_fn(model, vecnorm)
            data = collect_round(envs, experts, seeds, k * E, student, cfg.beta, rng,
                                 cfg.episode_steps, cfg.max_env_steps - used)
            rounds.append(data)
            obs = np.concatenate([r.obs for r in rounds])
            act = np.concatenate([r.act for r in rounds])
            ep = np.concatenate([r.episode for r in rounds])
            in_round = ep % E
            is_val = in_round >= E - cfg.n_val
            if not is_val.any() or is_val.all():  # a round cut short by the step budget
                is_val = ep == ep.max()
                if is_val.all():
                    raise ValueError(
                        f"the data of {cfg.env_id} holds a single episode ({len(ep)} steps): "
                        "raise max_env_steps so that at least 2 episodes are collected")
            vecnorm = _normaliser(gym.make(cfg.env_id), obs)
            fit = fit_student(model, vecnorm, obs, act, is_val, cfg, rng)
            fits.append(fit)
            _log(verbose, f"round {k}: {data.env_steps} steps ({len(obs)} samples in all), "
                          f"driver RMSE median {np.median(data.rmse):.4g}, held-out MSE "
                          f"{fit.val_mse:.3g} (constant {fit.val_mse_constant:.3g}), "
                          f"{fit.epochs} epochs, {time.perf_counter() - t0:.0f} s")
            if work is not None:
                data.save(work / f"round_{k}.npz")
                torch.save(model.policy.state_dict(), work / f"student_{k}.pt")
                _write_state(work, {"rounds_done": k + 1, "fits": [asdict(f) for f in fits],
                                    "wall_time_s": done_before + time.perf_counter() - t0})
    finally:
        for e in envs:
            e.close()
    if not rounds:
        raise ValueError("no data was collected")
    return DAggerResult(model, vecnorm, rounds, fits,
                        done_before + time.perf_counter() - t0)


def _read_state(work: Path) -> dict[str, Any]:
    path = work / "dagger.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _write_state(work: Path, state: dict[str, Any]) -> None:
    tmp = work / "dagger.json.tmp"
    tmp.write_text(json.dumps(state, indent=1), encoding="utf-8")
    os.replace(tmp, work / "dagger.json")


# ---------------------------------------------------------------------------- the run folder
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("nmpc_gym", "stable_baselines3", "torch", "gymnasium", "numpy"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    out["python"] = platform.python_version()
    return out


def _seed_ranges(seeds: list[int]) -> list[list[int]]:
    """``[[first, last], ...]`` runs of consecutive seeds."""
    out: list[list[int]] = []
    for s in sorted(seeds):
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return out


def write_run(result: DAggerResult, cfg: DAggerConfig, folder: Path, command: str) -> None:
    """Write the student of ``result`` into ``folder`` in the zoo layout (model zip,
    ``config.yml``, ``args.yml``, ``vecnormalize.pkl``, ``command.txt``, ``config.json``
    last, with ``complete: true``)."""
    import yaml

    files = zoo_layout.run_files(folder, cfg.env_id)
    files["params"].mkdir(parents=True, exist_ok=True)
    result.model.save(str(files["model"]))
    with open(files["vecnormalize"], "wb") as f:
        pickle.dump(result.vecnormalize, f)
    steps = result.env_steps
    hyper = {"policy": "MlpPolicy", "n_timesteps": steps, "n_envs": 1, "env_kwargs": {},
             "normalize": "{'norm_obs': True, 'norm_reward': False}",
             "policy_kwargs": "dict(log_std_init=-1.5, net_arch=dict(pi=[64, 64], "
                              "vf=[64, 64]))"}
    files["config_yml"].write_text(yaml.safe_dump(hyper, sort_keys=True), encoding="utf-8")
    args = {"algo": "ppo", "env": cfg.env_id, "env_kwargs": {}, "seed": cfg.seed,
            "n_timesteps": steps, "gym_packages": ["nmpc_gym"], "device": "cpu",
            "log_folder": folder.parent.parent.name, "variant": "distilled"}
    files["args_yml"].write_text(yaml.safe_dump(args, sort_keys=True), encoding="utf-8")
    files["command"].write_text(command + "\n", encoding="utf-8")
    base = gym.make(cfg.env_id)
    try:
        u = base.unwrapped
        modes = {"observation_mode": u.observation_mode, "action_mode": u.action_mode,
                 "control_steps": int(u.control_steps)}
    finally:
        base.close()
    name = zoo_layout.env_name(cfg.env_id)
    record = {
        "complete": True, "agent": AGENT, "algorithm": "ppo", "variant": "distilled",
        "env_id": cfg.env_id, "env_kwargs": {}, "env_modes": modes, "imports": [],
        "seed": cfg.seed, "exp_id": cfg.seed + 1,
        "n_timesteps": steps, "num_timesteps_done": steps, "env_steps": steps,
        "expert": EXPERT, "method": "DAgger (Ross et al. 2011)",
        "dagger": {"rounds": len(result.rounds), "rounds_asked": cfg.rounds,
                   "episodes_per_round": cfg.episodes_per_round, "beta": cfg.beta,
                   "episode_steps": cfg.episode_steps, "val_fraction": cfg.val_fraction,
                   "held_out_per_round": cfg.n_val, "max_env_steps": cfg.max_env_steps,
                   "epochs": cfg.epochs, "patience": cfg.patience,
                   "batch_size": cfg.batch_size, "learning_rate": cfg.learning_rate,
                   "per_round": [
                       {"round": k, "driver": "expert" if k == 0 else "student",
                        "env_steps": r.env_steps, "episodes": len(r.seeds),
                        "driver_rmse_median": float(np.median(r.rmse)) if r.rmse else None,
                        **asdict(f)}
                       for k, (r, f) in enumerate(zip(result.rounds, result.fits))]},
        "data_seeds": _seed_ranges(result.seeds), "data_episodes": len(result.seeds),
        "hyperparameters": {"policy": "MlpPolicy", "policy_kwargs": POLICY_KWARGS,
                            "normalize": {"norm_obs": True, "norm_reward": False}},
        "normalize": {"norm_obs": True, "norm_reward": False},
        "model": f"{name}.zip", "vecnormalize": f"{name}/vecnormalize.pkl",
        "command": command, "versions": _versions(), "platform": platform.platform(),
        "threads": 1, "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_time_s": result.wall_time_s,
    }
    files["config_json"].write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")


def train_distilled(cfg: DAggerConfig, folder: Path | str, *, resume: bool = False,
                    overwrite: bool = False, verbose: bool = False,
                    command: str | None = None) -> Path:
    """Run DAgger for ``cfg`` and write the student as the run
    ``<folder>/ppo/<EnvName>_<seed + 1>/`` (returned). The run is made in its staging
    folder ``.<EnvName>_<id>.partial`` (each round kept, ``resume=True`` continues it)
    and renamed when complete.

    :raises FileExistsError: when the run exists (``overwrite=True`` replaces it) or an
        interrupted one is there (``resume=True`` continues it, ``overwrite=True``
        starts again).
    """
    if not isinstance(cfg, DAggerConfig):
        raise TypeError(f"cfg must be a DAggerConfig, got {type(cfg).__name__}")
    if not isinstance(folder, (str, Path)):
        raise TypeError(f"folder must be a path, got {folder!r}")
    final = zoo_layout.run_folder(folder, "ppo", cfg.env_id, cfg.seed)
    partial = zoo_layout.staging_folder(final)
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final} already holds a run; pass overwrite=True "
                              "(--overwrite) to replace it")
    work = partial / "dagger"
    if partial.exists():
        if not resume and not overwrite:
            raise FileExistsError(f"{partial} holds an interrupted run; pass resume=True "
                                  "(--resume) to continue it or overwrite=True "
                                  "(--overwrite) to start again")
        if not resume:
            shutil.rmtree(partial)
    if resume and (work / "dagger.json").is_file():
        saved = json.loads((work / "config.json").read_text(encoding="utf-8"))
        if saved != _cfg_record(cfg):
            raise ValueError(f"{partial} was started with other settings ({saved}); pass "
                             "--overwrite to start again with these")
    work.mkdir(parents=True, exist_ok=True)
    (work / "config.json").write_text(json.dumps(_cfg_record(cfg)), encoding="utf-8")
    result = run_dagger(cfg, work, verbose)
    if command is None:
        command = " ".join(["python -m train.distill", *_cli_args(cfg, folder)])
    write_run(result, cfg, partial, command)
    shutil.rmtree(work)
    old = final.with_name(f".{final.name}.old")
    if final.exists():
        os.replace(final, old)
    os.replace(partial, final)
    if old.exists():
        shutil.rmtree(old)
    return final


def _cfg_record(cfg: DAggerConfig) -> dict[str, Any]:
    return json.loads(json.dumps(asdict(cfg)))


def _cli_args(cfg: DAggerConfig, folder: Path | str) -> list[str]:
    out = ["--env", cfg.env_id, "--seed", str(cfg.seed), "--rounds", str(cfg.rounds),
           "--episodes-per-round", str(cfg.episodes_per_round)]
    if cfg.beta:
        out += ["--beta", f"{cfg.beta:g}"]
    if cfg.max_env_steps != 200_000:
        out += ["--max-env-steps", str(cfg.max_env_steps)]
    if cfg.episode_steps is not None:
        out += ["--episode-steps", str(cfg.episode_steps)]
    from nmpc_gym.training.rl_runs import portable

    return [*out, "-f", portable(folder)]


# ---------------------------------------------------------------------------- the program
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of ``python -m train.distill``."""
    p = argparse.ArgumentParser(
        prog="nmpc-gym distill",
        description="Distil NMPC + adaptive EKF into an MLP policy (SB3 PPO MlpPolicy) by "
                    "DAgger; writes an rl_zoo3-layout PPO run <FOLDER>/ppo/<EnvName>_<seed+1>.")
    p.add_argument("--env", required=True,
                   help="env id or short name, e.g. nmpc_gym/Arm-v0 or arm")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: 0)")
    p.add_argument("--rounds", type=int, default=5,
                   help="DAgger rounds, round 0 driven by the expert (default: 5)")
    p.add_argument("--episodes-per-round", type=int, default=16,
                   help="data episodes per round, >= 2 (default: 16)")
    p.add_argument("--beta", type=float, default=0.0,
                   help="probability of applying the expert's action in a student-driven "
                        "step (default: 0)")
    p.add_argument("--max-env-steps", type=int, default=200_000,
                   help="the most env steps of data in all (default: 200000)")
    p.add_argument("--episode-steps", type=int, default=None,
                   help="cut data episodes to this many steps (default: the env's limit)")
    p.add_argument("--epochs", type=int, default=200, help="most epochs per refit")
    p.add_argument("--patience", type=int, default=15, help="early-stopping patience (epochs)")
    p.add_argument("-f", "--folder", default="agents_zoo/distilled",
                   help="the zoo to write the run into (default: agents_zoo/distilled)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """``python -m train.distill ...``: one DAgger run (:func:`train_distilled`); prints
    the run folder. Returns the exit status (2 for bad arguments or an existing run)."""
    args = parse_args(argv)
    import torch

    torch.set_num_threads(max(int(args.threads), 1))
    try:
        from nmpc_gym.envs.registry import resolve_env_id

        cfg = DAggerConfig(resolve_env_id(args.env), seed=args.seed, rounds=args.rounds,
                           episodes_per_round=args.episodes_per_round, beta=args.beta,
                           max_env_steps=args.max_env_steps, episode_steps=args.episode_steps,
                           epochs=args.epochs, patience=args.patience)
        command = " ".join(["python -m train.distill",
                            *(sys.argv[1:] if argv is None else argv)])
        final = train_distilled(cfg, args.folder, resume=args.resume,
                                overwrite=args.overwrite, verbose=not args.quiet,
                                command=command)
    except (ValueError, TypeError, FileExistsError) as exc:
        print(f"python -m train.distill: {exc}", file=sys.stderr)
        return 2
    print(final)
    return 0

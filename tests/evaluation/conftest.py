"""Fixtures of the evaluation tests: a tiny zoo of agents trained for a few hundred steps.

The tests never read the shipped agents (``agents_zoo/``): they train their own in a
temporary store, in the rl-baselines3-zoo layout that ``nmpc_gym.agents.store`` reads.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

CRANE = "nmpc_gym/Crane-v0"
#: The residual agents' control period: 10 samples of the crane's 2 ms.
CONTROL_STEPS = 10
#: A PPO budget of two rollouts of 2 x 64 steps.
TINY_PPO = {"n_timesteps": 256, "policy": "MlpPolicy", "n_envs": 2,
            "normalize": "{'norm_obs': True, 'norm_reward': True}", "n_steps": 64,
            "batch_size": 64, "n_epochs": 1,
            "policy_kwargs": "dict(log_std_init=-2.0, net_arch=dict(pi=[16], vf=[16]))"}


@dataclass(frozen=True)
class TinyZoo:
    """A store with ``ppo`` (training seed 0) and ``ppo-residual`` (training seeds 0 and 1,
    ``control_steps=10``) on the crane."""

    root: Path
    plain_run: Path  # the run folder of ppo, seed 0
    residual_runs: tuple[Path, ...]


def train_tiny(root: Path, env_id: str, seed: int, variant: str = "",
               env_kwargs: dict | None = None) -> Path:
    """Train a tiny PPO run into the store ``root``; returns its folder."""
    import yaml

    from nmpc_gym.training.rl import main as train_main

    hp = root.parent / f"tiny_ppo_{env_id.replace('/', '-')}.yml"
    if not hp.is_file():
        hp.write_text(yaml.safe_dump({env_id: TINY_PPO}))
    argv = ["--algo", "ppo", "--env", env_id, "--seed", str(seed), "-f", str(root),
            "--hyperparams", str(hp), "--eval-episodes", "1", "--n-evaluations", "2",
            "--no-progress-bar"]
    if variant:
        argv += ["--variant", variant]
    if env_kwargs:
        argv += ["--env-kwargs", json.dumps(env_kwargs)]
    with contextlib.redirect_stdout(io.StringIO()):
        config = train_main(argv)
    return Path(config["folder"])


@pytest.fixture(scope="session")
def tiny_zoo(tmp_path_factory) -> TinyZoo:
    pytest.importorskip("stable_baselines3", reason="the RL agents need the rl extra")
    pytest.importorskip("yaml", reason="the RL agents need the rl extra")
    root = tmp_path_factory.mktemp("zoo") / "agents_zoo"
    plain = train_tiny(root, CRANE, 0)
    residual = tuple(train_tiny(root, CRANE, s, "residual", {"control_steps": CONTROL_STEPS})
                     for s in (0, 1))
    return TinyZoo(root, plain, residual)

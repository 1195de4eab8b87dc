"""Smoke tests of the training program ``python -m train.rl`` (a few hundred steps)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

yaml = pytest.importorskip("yaml", reason="train.rl needs the rl extra")
pytest.importorskip("stable_baselines3", reason="train.rl needs the rl extra")

import nmpc_gym  # noqa: E402
from train.rl import ALGOS, load_agent, load_hyperparams, main, resolve_env_id  # noqa: E402

TINY = {
    "ppo": {"n_timesteps": 256, "policy": "MlpPolicy", "n_envs": 2,
            "normalize": "{'norm_obs': True, 'norm_reward': True}", "n_steps": 64,
            "batch_size": 64, "n_epochs": 1,
            "policy_kwargs": "dict(log_std_init=-2.0, net_arch=dict(pi=[16], vf=[16]))"},
    "sac": {"n_timesteps": 200, "policy": "MlpPolicy", "normalize": True,
            "learning_starts": 50, "batch_size": 32, "buffer_size": 1000,
            "policy_kwargs": "dict(net_arch=[16])"},
    "td3": {"n_timesteps": 200, "policy": "MlpPolicy", "learning_starts": 50,
            "batch_size": 32, "buffer_size": 1000, "noise_type": "normal", "noise_std": 0.1,
            "policy_kwargs": "dict(net_arch=[16])"},
}


def tiny_hyperparams(tmp_path: Path, algo: str) -> Path:
    """A hyperparameter file in the rl-zoo layout with a tiny budget for the arm."""
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({"nmpc_gym/Arm-v0": TINY[algo]}))
    return path


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_hyperparameter_files_cover_every_env(algo):
    for env_id in nmpc_gym.ENV_IDS:
        hp = load_hyperparams(algo, env_id)
        assert hp["n_timesteps"] > 0
        assert hp["policy"] == "MlpPolicy"
        assert isinstance(hp["policy_kwargs"], dict)
        assert hp["normalize"] == {"norm_obs": True, "norm_reward": True}


def test_resolve_env_id():
    assert resolve_env_id("Arm-v0") == "nmpc_gym/Arm-v0"
    assert resolve_env_id("arm") == "nmpc_gym/Arm-v0"
    assert resolve_env_id("crane") == "nmpc_gym/Crane-v0"
    assert resolve_env_id("mobile_robot") == "nmpc_gym/MobileRobot-v0"
    assert resolve_env_id("MobileRobot-v0") == "nmpc_gym/MobileRobot-v0"
    assert resolve_env_id("nmpc_gym/Crane-v0") == "nmpc_gym/Crane-v0"
    with pytest.raises(ValueError, match="unknown env 'Nope-v0'"):
        resolve_env_id("Nope-v0")
    # registered with Gymnasium, but not a tracking env
    with pytest.raises(ValueError, match="not an nmpc_gym tracking env"):
        resolve_env_id("Pendulum-v1")
    with pytest.raises(ValueError, match="cannot import the module 'no_such_module_xyz'"):
        resolve_env_id("arm", imports=["no_such_module_xyz"])


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_training_smoke_run_writes_a_loadable_agent(tmp_path, algo):
    out, logs = tmp_path / "agent", tmp_path / "logs"
    argv = ["--algo", algo, "--env", "arm", "--seed", "3", "--out", str(out),
            "--log-dir", str(logs), "--hyperparams", str(tiny_hyperparams(tmp_path, algo)),
            "--eval-freq", "100", "--eval-episodes", "1", "--checkpoint-freq", "100",
            "--no-progress-bar"]
    config = main(argv)
    for name in ("model.zip", "config.json", "evaluations.npz"):
        assert (out / name).is_file(), name
    assert list((out / "monitor").glob("*.monitor.csv"))
    assert list((logs / "checkpoints").glob("rl_model_*_steps.zip"))
    assert (logs / "progress.csv").is_file()
    on_disk = json.loads((out / "config.json").read_text())
    assert on_disk["algorithm"] == algo and on_disk["env_id"] == "nmpc_gym/Arm-v0"
    assert on_disk["seed"] == 3 and on_disk["n_timesteps"] == TINY[algo]["n_timesteps"]
    assert on_disk["command"].startswith("python -m train.rl --algo")
    assert on_disk["versions"]["nmpc_gym"] == nmpc_gym.__version__
    assert on_disk["wall_time_s"] == pytest.approx(config["wall_time_s"])
    assert (out / "vecnormalize.pkl").is_file() == (algo != "td3")
    evals = np.load(out / "evaluations.npz")
    assert len(evals["timesteps"]) >= 1
    agent = load_agent(out, env="nmpc_gym/Arm-v0")
    obs = np.zeros(68, dtype=np.float32)
    action, _ = agent.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match="trained on nmpc_gym/Arm-v0"):
        load_agent(out, env="nmpc_gym/Crane-v0")


def test_resume_from_a_checkpoint_finishes_the_budget(tmp_path):
    hp = tiny_hyperparams(tmp_path, "sac")
    common = ["--algo", "sac", "--env", "arm", "--hyperparams", str(hp), "--log-dir",
              str(tmp_path / "logs"), "--eval-episodes", "1", "--checkpoint-freq", "100",
              "--no-progress-bar"]
    main([*common, "--out", str(tmp_path / "a"), "--n-timesteps", "100"])
    ckpt = tmp_path / "logs" / "checkpoints" / "rl_model_100_steps.zip"
    assert ckpt.is_file()
    assert (ckpt.parent / "rl_model_vecnormalize_100_steps.pkl").is_file()
    assert (ckpt.parent / "rl_model_replay_buffer_100_steps.pkl").is_file()
    config = main([*common, "--out", str(tmp_path / "b"), "--resume", str(ckpt)])
    assert config["resumed_from"] == str(ckpt)
    assert config["num_timesteps_done"] == 200

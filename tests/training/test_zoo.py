"""The store of trained agents (``nmpc_gym.training.zoo``): the rl-baselines3-zoo layout written by
``nmpc-gym train``, read back by ``nmpc_gym.training.zoo`` and by ``rl_zoo3`` itself."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="nmpc_gym.training.rl needs the rl extra")

import gymnasium as gym  # noqa: E402

from nmpc_gym.training import zoo  # noqa: E402
from nmpc_gym.training.rl import main  # noqa: E402
from tests.training.test_rl import tiny_argv, tiny_hyperparams  # noqa: E402

ARM = "nmpc_gym/Arm-v0"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """A store with a tiny plain PPO run (seed 0), a tiny residual one (seed 1) and a tiny
    frame-stacked one (seed 2)."""
    tmp = tmp_path_factory.mktemp("zoo")
    hp = tiny_hyperparams(tmp, "ppo")
    main(tiny_argv(tmp / "store", "ppo", hp))
    main(tiny_argv(tmp / "store", "ppo", hp, "--variant", "residual", "--seed", "1"))
    main(tiny_argv(tmp / "store", "ppo", hp, "--variant", "stack", "--seed", "2"))
    return tmp / "store"


def _subprocess_env() -> dict[str, str]:
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def test_agent_names_and_layout():
    assert zoo.agent_names() == ("ppo", "sac", "td3", "ppo-residual", "sac-residual",
                                 "td3-residual", "ppo-stack", "sac-stack", "td3-stack")
    assert zoo.VARIANTS == {"": "", "residual": "residual", "stack": "stack"}
    assert zoo.parse_agent("ppo-stack") == ("ppo", "stack")
    assert zoo.VARIANT_HYPERPARAMS["stack"] == {"frame_stack": 4}
    assert zoo.VARIANT_ENV_KWARGS["stack"] == {}
    assert zoo.parse_agent("td3-residual") == ("td3", "residual")
    with pytest.raises(ValueError, match="unknown agent"):
        zoo.parse_agent("dqn")
    with pytest.raises(ValueError, match="variant"):
        zoo.parse_agent("ppo-other")
    assert zoo.env_name("nmpc_gym/MobileRobot-v0") == "nmpc_gym-MobileRobot-v0"
    assert zoo.run_folder("z", "ppo", "nmpc_gym/Crane-v0", 2, "residual") == \
        Path("z/residual/ppo/nmpc_gym-Crane-v0_3")
    assert zoo.AGENTS_ZOO == ROOT / "agents_zoo"


def test_zoo_runs_finds_the_runs(store):
    (run,) = zoo.zoo_runs("ppo", ARM, store)
    assert run.agent == "ppo" and run.algo == "ppo" and run.variant == ""
    assert run.seed == 0 and run.exp_id == 1 and run.env_id == ARM
    assert run.folder == store / "ppo" / "nmpc_gym-Arm-v0_1"
    assert run.model_file == run.folder / "nmpc_gym-Arm-v0.zip"
    assert run.env_kwargs == {} and run.n_timesteps == 256
    assert run.config["command"].startswith("nmpc-gym train")
    (res,) = zoo.zoo_runs("ppo-residual", ARM, store)
    assert res.folder == store / "residual" / "ppo" / "nmpc_gym-Arm-v0_2"
    assert res.seed == 1 and res.env_kwargs == {"action": "residual"}
    assert zoo.zoo_runs("sac", ARM, store) == []
    assert zoo.zoo_runs("ppo", "nmpc_gym/Crane-v0", store) == []
    assert zoo.zoo_runs("ppo", ARM, store / "nowhere") == []


def test_incomplete_runs_are_not_listed(store, tmp_path):
    import shutil

    (run,) = zoo.zoo_runs("ppo", ARM, store)
    copy = tmp_path / "ppo" / "nmpc_gym-Arm-v0_1"
    shutil.copytree(run.folder, copy)
    assert len(zoo.zoo_runs("ppo", ARM, tmp_path)) == 1
    (copy / "nmpc_gym-Arm-v0" / "vecnormalize.pkl").unlink()
    assert zoo.zoo_runs("ppo", ARM, tmp_path) == []
    shutil.rmtree(copy)
    shutil.copytree(run.folder, copy)
    (copy / "config.json").write_text("{trunc")
    assert zoo.zoo_runs("ppo", ARM, tmp_path) == []


def test_load_run_predicts_and_checks_the_env(store):
    (run,) = zoo.zoo_runs("ppo", ARM, store)
    env = gym.make(ARM, **run.env_kwargs)
    agent = zoo.load_run(run, env)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == env.action_space.shape and env.action_space.contains(action)
    batch, _ = agent.predict(np.stack([obs, obs]))
    assert batch.shape == (2, *env.action_space.shape)
    assert agent.vecnormalize is not None
    # trained on plain actions: a residual-action env (same spaces) is refused
    (res,) = zoo.zoo_runs("ppo-residual", ARM, store)
    with pytest.raises(ValueError, match="action_mode='residual'"):
        zoo.load_run(res, env)
    zoo.load_run(res, gym.make(ARM, **res.env_kwargs))
    with pytest.raises(ValueError, match="trained on nmpc_gym/Arm-v0"):
        zoo.load_run(run, gym.make("nmpc_gym/Crane-v0"))


def test_learning_curve(store):
    (run,) = zoo.zoo_runs("ppo", ARM, store)
    steps, returns = zoo.learning_curve(run)
    assert steps.dtype.kind == "i" and len(steps) == len(returns) >= 1
    assert steps[-1] == 256 and np.all(np.diff(steps) > 0) and np.all(np.isfinite(returns))


def test_rl_zoo3_enjoy_replays_a_run(store):
    pytest.importorskip("rl_zoo3")
    for folder, exp_id in ((store, 1), (store / "residual", 2), (store / "stack", 3)):
        proc = subprocess.run(
            [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", ARM,
             "--gym-packages", "nmpc_gym", "-f", str(folder), "--exp-id", str(exp_id),
             "-n", "50", "--no-render", "--num-threads", "1"],
            capture_output=True, text=True, env=_subprocess_env(), timeout=120)
        # the stacked run's policy takes 4 observations: enjoy stacks them from config.yml
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Loading running average" in proc.stdout


def test_a_frame_stacked_run_is_found_and_loaded(store):
    (run,) = zoo.zoo_runs("ppo-stack", ARM, store)
    assert run.variant == "stack" and run.env_kwargs == {}
    env = gym.make(ARM)
    agent = zoo.load_run(run, env)
    assert agent.frame_stack == 4
    assert agent.model.observation_space.shape == (4 * env.observation_space.shape[0],)
    action, _ = agent.predict(env.reset(seed=0)[0], episode_start=np.array([True]))
    assert env.action_space.contains(action)


def test_rl_zoo3_train_accepts_our_hyperparameter_file(tmp_path):
    """rl_zoo3 trains with nmpc_gym/training/hyperparams/ppo.yml as it is (the crane's env kwargs
    included), and our loader reads what it wrote."""
    pytest.importorskip("rl_zoo3")
    proc = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "nmpc_gym/Crane-v0",
         "--gym-packages", "nmpc_gym", "--conf-file", str(ROOT / "nmpc_gym/training/hyperparams/ppo.yml"),
         "-n", "64", "-f", str(tmp_path), "--seed", "0", "--num-threads", "1",
         "--eval-freq", "-1", "--verbose", "0", "-params", "n_epochs:1"],
        capture_output=True, text=True, env=_subprocess_env(), timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    folder = tmp_path / "ppo" / "nmpc_gym-Crane-v0_1"
    params = folder / "nmpc_gym-Crane-v0"
    assert zoo.read_yaml(params / "config.yml")["env_kwargs"] == {"control_steps": 10}
    from nmpc_gym.training.rl import load_agent

    agent = load_agent(folder, algo="ppo", env="nmpc_gym/Crane-v0")
    assert agent.vecnormalize is not None
    env = gym.make("nmpc_gym/Crane-v0", control_steps=10)
    action, _ = agent.predict(env.reset(seed=0)[0])
    assert env.action_space.contains(action)
    assert not (folder / "config.json").exists()  # not one of our complete runs
    assert zoo.zoo_runs("ppo", "nmpc_gym/Crane-v0", tmp_path) == []
    assert json.loads(json.dumps(zoo.read_yaml(params / "args.yml")))["seed"] == 0

"""The agent store (:mod:`nmpc_gym.agents.store`): the rl-baselines3-zoo layout written by
``nmpc-gym train`` and by ``rl_zoo3.train``, read back by the store and by ``rl_zoo3``
itself."""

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

from nmpc_gym.agents import agent_loading, zoo_layout  # noqa: E402
from nmpc_gym.agents import store as zoo  # noqa: E402
from nmpc_gym.training.rl import main  # noqa: E402
from tests.helpers import rl_zoo3_module  # noqa: E402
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
    assert zoo_layout.VARIANTS == {"": "", "residual": "residual", "stack": "stack"}
    assert zoo.parse_agent("ppo-stack") == ("ppo", "stack")
    assert zoo.VARIANT_HYPERPARAMS["stack"] == {"frame_stack": 4}
    assert zoo.VARIANT_ENV_KWARGS["stack"] == {}
    assert zoo.parse_agent("td3-residual") == ("td3", "residual")
    assert zoo.parse_agent("ppo_lstm") == ("ppo_lstm", "")  # any of rl_zoo3's algorithms
    with pytest.raises(ValueError, match="unknown agent"):
        zoo.parse_agent("nonsense")
    with pytest.raises(ValueError, match="variant"):
        zoo.parse_agent("ppo-other")
    assert zoo_layout.env_name("nmpc_gym/MobileRobot-v0") == "nmpc_gym-MobileRobot-v0"
    assert zoo_layout.run_folder("z", "ppo", "nmpc_gym/Crane-v0", 2, "residual") == \
        Path("z/residual/ppo/nmpc_gym-Crane-v0_3")
    assert zoo_layout.AGENTS_ZOO == ROOT / "agents_zoo"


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
    agent = agent_loading.load_run(run, env)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == env.action_space.shape and env.action_space.contains(action)
    batch, _ = agent.predict(np.stack([obs, obs]))
    assert batch.shape == (2, *env.action_space.shape)
    assert agent.vecnormalize is not None
    # trained on plain actions: a residual-action env (same spaces) is refused
    (res,) = zoo.zoo_runs("ppo-residual", ARM, store)
    with pytest.raises(ValueError, match="action='residual', the env has action_mode='plain'"):
        agent_loading.load_run(res, env)
    agent_loading.load_run(res, gym.make(ARM, **res.env_kwargs))
    with pytest.raises(ValueError, match="trained on nmpc_gym/Arm-v0"):
        agent_loading.load_run(run, gym.make("nmpc_gym/Crane-v0"))


def test_learning_curve(store):
    (run,) = zoo.zoo_runs("ppo", ARM, store)
    steps, returns = zoo.learning_curve(run)
    assert steps.dtype.kind == "i" and len(steps) == len(returns) >= 1
    assert steps[-1] == 256 and np.all(np.diff(steps) > 0) and np.all(np.isfinite(returns))


def test_rl_zoo3_enjoy_replays_a_run(store):
    rl_zoo3_module("rl_zoo3")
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
    agent = agent_loading.load_run(run, env)
    assert agent.frame_stack == 4
    assert agent.model.observation_space.shape == (4 * env.observation_space.shape[0],)
    action, _ = agent.predict(env.reset(seed=0)[0], episode_start=np.array([True]))
    assert env.action_space.contains(action)


CRANE = "nmpc_gym/Crane-v0"


def _rl_zoo3_train(root: Path, tmp_path: Path) -> None:
    """``python -m rl_zoo3.train`` of a tiny PPO on the crane with a tiny copy of our
    ``ppo.yml`` (its crane entry's ``control_steps: 10`` kept)."""
    import yaml

    table = yaml.safe_load((ROOT / "nmpc_gym/training/hyperparams/ppo.yml").read_text())
    entry = {**table[CRANE], "n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    assert entry["env_kwargs"] == {"control_steps": 10}
    conf = tmp_path / "ppo.yml"
    conf.write_text(yaml.safe_dump({CRANE: entry}))
    proc = subprocess.run(
        [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", CRANE,
         "--gym-packages", "nmpc_gym", "--conf-file", str(conf), "-n", "256", "-f", str(root),
         "--seed", "0", "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"],
        capture_output=True, text=True, env=_subprocess_env(), timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _by_hand_rms(folder: Path, seed: int) -> tuple[float, int]:
    """The RMS tracking error of one seeded episode of the run in ``folder`` run by hand:
    ``gym.make`` with its ``config.yml`` env kwargs, ``PPO.load``, ``VecNormalize.load``'s
    ``normalize_obs``, every sample of every step; and the env's control_steps."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    params = folder / "nmpc_gym-Crane-v0"
    kwargs = zoo_layout.read_yaml(params / "config.yml")["env_kwargs"]
    env = gym.make(CRANE, **kwargs)
    model = PPO.load(str(folder / "nmpc_gym-Crane-v0.zip"), device="cpu")
    vecnorm = VecNormalize.load(str(params / "vecnormalize.pkl"),
                                DummyVecEnv([lambda: gym.make(CRANE, **kwargs)]))
    obs, _ = env.reset(seed=seed)
    errors = []
    while True:
        action, _ = model.predict(vecnorm.normalize_obs(obs), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        samples = info.get("samples")
        rows = samples["tracking_error"] if samples is not None else info["tracking_error"][None]
        errors.append(np.asarray(rows, dtype=float).reshape(len(rows), -1))
        if terminated or truncated:
            break
    norms = np.linalg.norm(np.concatenate(errors), axis=1)
    return float(np.sqrt(np.mean(norms ** 2))), int(env.unwrapped.control_steps)


def test_a_run_of_rl_zoo3_train_evaluates_as_the_same_model_run_by_hand(tmp_path):
    """An agent trained by ``rl_zoo3.train`` with our hyperparameter file is found in its
    log folder and evaluates with the same tracking error, episode by episode, as its
    model run by hand with its config.yml env kwargs and its normalisation; its
    ``control_steps: 10`` is applied."""
    rl_zoo3_module("rl_zoo3")
    from nmpc_gym.evaluation.episodes import make_env, run_episode
    from nmpc_gym.evaluation.policies import AGENT_ENV_KWARGS

    root = tmp_path / "logs"
    _rl_zoo3_train(root, tmp_path)
    folder = root / "ppo" / "nmpc_gym-Crane-v0_1"
    assert not (folder / "config.json").exists()  # rl_zoo3's run, not one of ours
    (run,) = zoo.zoo_runs("ppo", CRANE, root=root)
    assert (run.folder, run.seed, run.exp_id) == (folder, 0, 1)
    assert run.model_file == folder / "nmpc_gym-Crane-v0.zip"
    assert run.env_kwargs == {"control_steps": 10}
    interface = {k: v for k, v in run.env_kwargs.items() if k in AGENT_ENV_KWARGS}
    for seed in (3, 4):
        env = make_env(CRANE, "default", None, interface)
        agent = agent_loading.load_run(run, env)
        assert agent.env_kwargs == {"control_steps": 10} and agent.vecnormalize is not None
        metrics = run_episode(env, agent, seed)
        rms, control_steps = _by_hand_rms(folder, seed)
        assert metrics["control_steps"] == control_steps == 10
        assert metrics["rms_error"] == pytest.approx(rms, rel=1e-9)
        # the same agent on the env without its control period is refused, not run
        with pytest.raises(ValueError, match="control_steps=10"):
            agent_loading.load_run(run, make_env(CRANE, "default"))
    # the same through the evaluation program: the log folder as a zoo and the run folder
    # as ALGO:PATH, both with the agent's control period applied, not the env's default
    from nmpc_gym.evaluation.run import main as evaluate

    by_hand = {seed: _by_hand_rms(folder, seed)[0] for seed in (3, 4)}
    for policy, extra in (("ppo", ["--zoo", str(root)]), (f"ppo:{folder}", [])):
        records = evaluate(["--env", CRANE, "--policy", policy, *extra, "--episodes", "2",
                            "--seed", "3", "--workers", "0", "--no-progress",
                            "--out", str(tmp_path / f"{policy.split(':')[0]}{len(extra)}.jsonl")])
        assert sorted(r["seed"] for r in records) == [3, 4]
        for r in records:
            assert r["control_steps"] == 10
            assert r["rms_error"] == pytest.approx(by_hand[r["seed"]], rel=1e-9)
    # rl_zoo3's fallbacks: without <EnvName>.zip the newest checkpoint is the model
    (folder / "nmpc_gym-Crane-v0.zip").rename(folder / "rl_model_64_steps.zip")
    (folder / "rl_model_128_steps.zip").write_bytes((folder / "rl_model_64_steps.zip")
                                                    .read_bytes())
    assert zoo_layout.model_path(folder) == folder / "rl_model_128_steps.zip"
    (run,) = zoo.zoo_runs("ppo", CRANE, root=root)
    assert run.model_file == folder / "rl_model_128_steps.zip"


def test_env_kwargs_are_read_as_rl_zoo3_enjoy_reads_them(tmp_path):
    """``args.yml``'s ``env_kwargs`` replace ``config.yml``'s as a whole when they are not
    None (rl_zoo3.enjoy), else ``config.yml``'s are used."""
    import yaml

    params = tmp_path / "nmpc_gym-Crane-v0"
    params.mkdir()
    (params / "config.yml").write_text(yaml.safe_dump({"env_kwargs": {"control_steps": 10}}))
    (params / "args.yml").write_text(yaml.safe_dump({"env_kwargs": None, "seed": 0}))
    assert zoo_layout.saved_env_kwargs(params) == {"control_steps": 10}
    (params / "args.yml").write_text(yaml.safe_dump({"env_kwargs": {"action": "residual"}}))
    assert zoo_layout.saved_env_kwargs(params) == {"action": "residual"}


def _tiny_recurrent(tmp_path: Path) -> Path:
    from sb3_contrib import RecurrentPPO

    model = RecurrentPPO("MlpLstmPolicy", gym.make(ARM), n_steps=32, batch_size=32,
                         n_epochs=1, seed=0, device="cpu",
                         policy_kwargs={"lstm_hidden_size": 8, "net_arch": [8]})
    model.learn(32)
    path = tmp_path / "agent" / "model.zip"
    path.parent.mkdir()
    model.save(str(path))
    return path


def test_a_recurrent_agent_carries_and_resets_its_lstm_state(tmp_path):
    """``ppo_lstm``: the loaded agent's actions are sb3_contrib's own ``predict`` with the
    LSTM state carried by hand, reset where ``episode_start`` is true (per batch row),
    across an episode boundary."""
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import RecurrentPPO

    path = _tiny_recurrent(tmp_path)
    env = gym.make(ARM)
    agent = agent_loading.load_agent(path, algo="ppo_lstm", env=env)
    assert agent.recurrent
    model = RecurrentPPO.load(str(path), device="cpu")
    rng = np.random.default_rng(0)
    low = env.observation_space.shape[0]
    obs = rng.normal(size=(12, 2, low)).astype(np.float32)
    starts = np.zeros((12, 2), dtype=bool)
    starts[0] = True
    starts[5, 0] = True  # row 0's episode ends after 5 steps, row 1's goes on
    starts[8, 1] = True
    state = None
    mine, theirs = [], []
    for t in range(12):
        mine.append(agent.predict(obs[t], episode_start=starts[t])[0])
        action, state = model.predict(obs[t], state=state, episode_start=starts[t],
                                      deterministic=True)
        theirs.append(action)
    np.testing.assert_array_equal(np.array(mine), np.array(theirs))
    # the state matters: without the resets the actions after a boundary differ
    agent.reset()
    no_reset = [agent.predict(obs[t], episode_start=starts[t] & (t == 0))[0]
                for t in range(12)]
    assert not np.array_equal(np.array(no_reset)[5:, 0], np.array(theirs)[5:, 0])


def test_config_json_paths_stay_inside_the_agent_folder(tmp_path):
    """A ``config.json`` naming statistics outside its agent folder is refused."""
    pytest.importorskip("sb3_contrib")
    path = _tiny_recurrent(tmp_path)
    (tmp_path / "x.pkl").write_bytes(b"not read")
    config = path.parent / "config.json"
    for outside in ("../x.pkl", str(tmp_path / "x.pkl")):
        config.write_text(json.dumps({"algorithm": "ppo_lstm", "vecnormalize": outside}))
        with pytest.raises(ValueError, match="outside the agent folder"):
            agent_loading.load_agent(path.parent)
    config.write_text(json.dumps({"algorithm": "ppo_lstm", "model": "../model.zip"}))
    with pytest.raises(ValueError, match="outside the agent folder"):
        agent_loading.load_agent(path.parent)


def test_default_zoo_and_algorithms(monkeypatch, tmp_path):
    monkeypatch.setenv(zoo_layout.ZOO_ENV_VAR, str(tmp_path))
    assert zoo_layout.default_zoo() == tmp_path
    monkeypatch.delenv(zoo_layout.ZOO_ENV_VAR)
    shipped = zoo_layout.AGENTS_ZOO
    assert zoo_layout.default_zoo() == (shipped if shipped.is_dir() else None)
    monkeypatch.setattr(zoo_layout, "AGENTS_ZOO", tmp_path / "absent")
    assert zoo_layout.default_zoo() is None
    with pytest.raises(FileNotFoundError, match="--zoo PATH or the environment variable"):
        zoo.zoo_runs("ppo", ARM)
    rl_zoo3_utils = rl_zoo3_module("rl_zoo3.utils")
    assert set(rl_zoo3_utils.ALGOS) <= set(zoo.ALGO_NAMES)
    assert zoo.algo_class("ppo_lstm") is rl_zoo3_utils.ALGOS["ppo_lstm"]
    with pytest.raises(ValueError, match="ppo_lstm.*nmpc_gym\\[rl\\]"):
        zoo.algo_class("nonsense")


def test_importing_the_store_imports_no_torch():
    proc = subprocess.run(
        [sys.executable, "-c", "import sys, nmpc_gym.agents, nmpc_gym.agents.store; "
         "print('torch' in sys.modules)"],
        capture_output=True, text=True, env=_subprocess_env(), timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "False"


def test_algorithm_table_is_rl_zoo3s_and_leaves_gymnasium_unpatched():
    """The store's algorithm names and classes are rl_zoo3's ``ALGOS``, read without
    importing rl_zoo3; importing rl_zoo3 through the package (the trainer does) puts
    Gymnasium's ``TimeLimit`` back, so envs made afterwards are what Gymnasium makes (no
    ``TimeLimit.truncated`` info key), whatever ran before in the process. Checked in a new
    process, where nothing has imported rl_zoo3 yet."""
    code = """
import gymnasium as gym, gymnasium.wrappers, sys
original = gymnasium.wrappers.TimeLimit
import nmpc_gym
from nmpc_gym.agents import store
from nmpc_gym.agents.registry import parse_policy
parse_policy("tqc:model.zip"); store.algo_class("ppo_lstm")
assert "rl_zoo3" not in sys.modules, "the store imported rl_zoo3"
import nmpc_gym.training.rl  # imports rl_zoo3's ExperimentManager
assert "rl_zoo3" in sys.modules
assert gymnasium.wrappers.TimeLimit is original
assert getattr(gymnasium.envs.registration, "TimeLimit", original) is original
env = gym.make("nmpc_gym/MobileRobot-v0", max_episode_steps=2)
env.reset(seed=0)
for _ in range(2):
    *_, truncated, info = env.step(env.action_space.sample() * 0)
assert truncated and "TimeLimit.truncated" not in info, sorted(info)
from rl_zoo3.utils import ALGOS
table = {name: store.algo_class(name) for name in store.ZOO_ALGOS}
assert table == dict(ALGOS), (sorted(table), sorted(ALGOS))
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=_subprocess_env(), timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_a_zoo_that_is_a_file_is_refused(tmp_path):
    not_a_folder = tmp_path / "agents.zip"
    not_a_folder.write_bytes(b"")
    with pytest.raises(ValueError, match="is a file: a zoo is a folder of runs"):
        zoo.zoo_runs("ppo", ARM, root=not_a_folder)
    assert zoo.zoo_runs("ppo", ARM, root=tmp_path / "absent") == []  # none: no runs

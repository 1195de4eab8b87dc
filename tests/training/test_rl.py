"""Tests of the training program ``nmpc-gym train`` (tiny budgets, a few seconds each)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

yaml = pytest.importorskip("yaml", reason="nmpc_gym.training.rl needs the rl extra")
pytest.importorskip("stable_baselines3", reason="nmpc_gym.training.rl needs the rl extra")

import nmpc_gym  # noqa: E402
from nmpc_gym.agents import agent_loading, zoo_layout  # noqa: E402
from nmpc_gym.agents import store as zoo  # noqa: E402
from nmpc_gym.training.rl import load_agent, main, resolve_env_id  # noqa: E402
from nmpc_gym.training.rl_hyperparams import (  # noqa: E402
    MAX_CHECKPOINTS,
    MAX_EVALUATIONS,
    load_hyperparams,
    plan_run,
)
from nmpc_gym.training.rl_runs import AtomicCheckpoint  # noqa: E402
from tests.helpers import rl_zoo3_module  # noqa: E402

ARM = "nmpc_gym/Arm-v0"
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
    """A hyperparameter file in the rl-zoo layout with a tiny budget for every shipped env
    (the crane's entry with control_steps=10, as in the shipped files)."""
    path = tmp_path / f"{algo}.yml"
    table = {env_id: dict(TINY[algo]) for env_id in nmpc_gym.ENV_IDS}
    table["nmpc_gym/Crane-v0"]["env_kwargs"] = {"control_steps": 10}
    path.write_text(yaml.safe_dump(table))
    return path


def tiny_hyperparams_dir(tmp_path: Path) -> Path:
    """A folder with tiny ``ppo.yml``, ``sac.yml`` and ``td3.yml``."""
    folder = tmp_path / "hyperparams"
    folder.mkdir(exist_ok=True)
    for algo in TINY:
        tiny_hyperparams(folder, algo)
    return folder


def tiny_argv(store: Path, algo: str, hp: Path, *extra: str) -> list[str]:
    return ["--algo", algo, "--env", "arm", "-f", str(store), "--hyperparams", str(hp),
            "--eval-episodes", "1", "--no-progress-bar", *extra]


# ---------------------------------------------------------------- hyperparameter files
@pytest.mark.parametrize("algo", zoo.SHIPPED_ALGOS)
def test_hyperparameter_files_cover_every_env(algo):
    for env_id in nmpc_gym.ENV_IDS:
        hp = load_hyperparams(algo, env_id)
        assert hp["n_timesteps"] >= (1_000_000 if algo == "ppo" else 200_000)
        assert hp["policy"] == "MlpPolicy"
        assert isinstance(hp["policy_kwargs"], dict)
        # rl_zoo3's normalize_kwargs: the file's, with the algorithm's gamma
        assert hp["normalize"] == {"norm_obs": True, "norm_reward": True, "gamma": hp["gamma"]}
        assert 0.98 <= hp["gamma"] <= 0.999
        if algo == "ppo":
            assert 4 <= hp["n_envs"] <= 8
            assert -2.0 <= hp["policy_kwargs"]["log_std_init"] <= -1.0
    # the crane holds each action for 10 samples of 2 ms
    assert load_hyperparams(algo, "nmpc_gym/Crane-v0")["env_kwargs"] == {"control_steps": 10}
    assert "env_kwargs" not in load_hyperparams(algo, ARM)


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


# ---------------------------------------------------------------- argument validation
@pytest.mark.parametrize("bad, message", [
    (["--eval-freq", "-5"], "--eval-freq must be >= 0"),
    (["--eval-freq", "often"], "--eval-freq must be an integer"),
    (["--checkpoint-freq", "-1"], "--checkpoint-freq must be >= 0"),
    (["-n", "0"], "--n-timesteps must be >= 1"),
    (["--seed", "-1"], "--seed must be >= 0"),
    (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
    (["--threads", "0"], "--threads must be >= 1"),
    (["--n-evaluations", "1000"], "--n-evaluations must be <= 100"),
    (["--n-checkpoints", "0"], "--n-checkpoints must be >= 1"),
    (["--env-kwargs", "[1, 2]"], "must be a JSON object"),
    (["--env-kwargs", "{nope"], "not valid JSON"),
    (["--variant", "bogus"], "unknown variant 'bogus'"),
    (["--resume", "/no/such/checkpoint.zip"], "no such checkpoint"),
    (["--resume", "--overwrite"], "--resume and --overwrite exclude each other"),
    (["--ship", "-f", "somewhere"], "not allowed with argument"),
    (["--hyperparams", "/no/such.yml"], "no such file"),
    (["--env", "Nope-v0"], "unknown env 'Nope-v0'"),
])
def test_nonsense_arguments_are_clear_argparse_errors(capsys, bad, message):
    argv = ["--algo", "ppo", "--env", "arm", *bad]
    with pytest.raises(SystemExit) as err:
        main(argv)
    assert err.value.code == 2
    assert message in capsys.readouterr().err


def test_default_store_is_not_the_shipped_one():
    from nmpc_gym.training.rl import DEFAULT_FOLDER, parse_args

    assert parse_args(["--algo", "ppo", "--env", "arm"]).folder == DEFAULT_FOLDER
    assert DEFAULT_FOLDER == Path("runs") / "zoo"
    assert parse_args(["--algo", "ppo", "--env", "arm", "--ship"]).folder == zoo_layout.AGENTS_ZOO


# ---------------------------------------------------------------- evaluation / checkpoint plan
def test_frequencies_follow_what_actually_runs():
    ppo = load_hyperparams("ppo", ARM)  # rollouts of 8 x 512 = 4096 steps
    plan = plan_run("ppo", ppo, 100, eval_freq=1, checkpoint_freq=1)
    assert plan.unit == 4096 and plan.total == 4096
    assert plan.eval_every == 4096 and plan.checkpoint_every == 4096
    assert plan.max_evaluations == 2 and plan.max_checkpoints == 1
    full = plan_run("ppo", ppo, 1_000_000)
    assert full.total == 245 * 4096 and full.eval_every % 4096 == 0
    assert 15 <= full.max_evaluations <= 21 and full.max_checkpoints <= 10
    # asking for an evaluation every step is capped
    sac = plan_run("sac", {"n_envs": 1, "train_freq": 1}, 10_000, eval_freq=1, checkpoint_freq=1)
    assert sac.max_evaluations <= MAX_EVALUATIONS + 1
    assert sac.max_checkpoints <= MAX_CHECKPOINTS
    off = plan_run("td3", load_hyperparams("td3", ARM), 200_000)
    assert off.unit == 8 and off.total == 200_000


def test_run_records_name_repository_paths_relative_to_the_root(tmp_path):
    """A run's config.json, args.yml and command name files inside the repository
    relative to its root (the shipped runs carry no directory of the training machine);
    paths elsewhere and other words are kept."""
    from nmpc_gym.training.rl_runs import REPO_ROOT, portable

    assert portable(REPO_ROOT / "agents_zoo") == "agents_zoo"
    assert portable(REPO_ROOT / "nmpc_gym" / "training" / "hyperparams" / "ppo.yml") == \
        "nmpc_gym/training/hyperparams/ppo.yml"
    assert portable(tmp_path / "zoo") == str(tmp_path / "zoo")
    assert portable("--resume") == "--resume" and portable("nmpc_gym/Arm-v0") == \
        "nmpc_gym/Arm-v0"
    store = REPO_ROOT / "runs" / f"test_portable_{tmp_path.name}"
    try:
        config = main(["--algo", "ppo", "--env", "arm", "-f", str(store), "-n", "100",
                       "--eval-episodes", "1", "--no-progress-bar"])
        folder = Path(config["folder"])
        root = str(REPO_ROOT)
        for name in ("config.json", "nmpc_gym-Arm-v0/args.yml",
                     "nmpc_gym-Arm-v0/command.txt"):
            assert root not in (folder / name).read_text(), name
        record = json.loads((folder / "config.json").read_text())
        assert record["hyperparams_file"] == "nmpc_gym/training/hyperparams/ppo.yml"
        assert f"-f runs/{store.name}" in record["command"]
    finally:
        import shutil

        shutil.rmtree(store, ignore_errors=True)


def test_small_budget_run_is_fast_and_bounded(tmp_path):
    """The shipped PPO hyperparameters with a 100-step budget: one rollout, one
    evaluation, at most one checkpoint (the old program evaluated at every step)."""
    store = tmp_path / "zoo"
    t0 = time.perf_counter()
    config = main(["--algo", "ppo", "--env", "arm", "-f", str(store), "-n", "100",
                   "--eval-episodes", "1", "--no-progress-bar", "--keep-checkpoints",
                   "--eval-freq", "1", "--checkpoint-freq", "1"])
    assert time.perf_counter() - t0 < 60
    assert config["num_timesteps_done"] == 4096
    assert config["eval"]["n"] == 1 and len(config["checkpoints"]["saved"]) <= 1
    folder = Path(config["folder"])
    evals = np.load(folder / "evaluations.npz")
    assert list(evals["timesteps"]) == [4096]
    assert len(list(folder.glob("rl_model_*_steps.zip"))) <= 1


def test_checkpoints_are_capped_and_only_the_newest_is_kept(tmp_path):
    store = tmp_path / "zoo"
    config = main(tiny_argv(store, "sac", tiny_hyperparams(tmp_path, "sac"),
                            "-n", "300", "--checkpoint-freq", "1", "--keep-checkpoints"))
    saved = config["checkpoints"]["saved"]
    assert 1 <= len(saved) <= MAX_CHECKPOINTS and saved == sorted(saved)
    folder = Path(config["folder"])
    assert [p.name for p in folder.glob("rl_model_*_steps.zip")] == \
        [f"rl_model_{saved[-1]}_steps.zip"]
    assert (folder / f"rl_model_replay_buffer_{saved[-1]}_steps.pkl").is_file()
    assert not list(folder.glob("*.tmp*"))


# ---------------------------------------------------------------- the run folder
@pytest.mark.parametrize("algo", zoo.SHIPPED_ALGOS)
def test_training_smoke_run_writes_the_zoo_layout(tmp_path, algo):
    store = tmp_path / "zoo"
    config = main(tiny_argv(store, algo, tiny_hyperparams(tmp_path, algo), "--seed", "3"))
    folder = store / algo / "nmpc_gym-Arm-v0_4"  # exp id = seed + 1
    assert Path(config["folder"]) == folder
    files = zoo_layout.run_files(folder, ARM)
    for key in ("model", "config_yml", "args_yml", "command", "config_json", "evaluations",
                "progress"):
        assert files[key].is_file(), key
    assert files["vecnormalize"].is_file() == (algo != "td3")
    assert (folder / "0.monitor.csv").is_file()
    assert not list(folder.glob("rl_model_*"))  # checkpoints are removed once complete
    assert not zoo_layout.staging_folder(folder).exists()
    on_disk = json.loads(files["config_json"].read_text())
    assert on_disk["complete"] is True
    assert on_disk["algorithm"] == algo and on_disk["env_id"] == ARM
    assert on_disk["seed"] == 3 and on_disk["exp_id"] == 4
    assert on_disk["n_timesteps"] == TINY[algo]["n_timesteps"]
    assert on_disk["command"].startswith("nmpc-gym train --algo")
    assert on_disk["versions"]["nmpc_gym"] == nmpc_gym.__version__
    assert on_disk["wall_time_s"] == pytest.approx(config["wall_time_s"])
    args = zoo_layout.read_yaml(files["args_yml"])
    assert args["env_kwargs"] == {} and args["seed"] == 3 and args["algo"] == algo
    assert zoo_layout.read_yaml(files["config_yml"])["n_timesteps"] == TINY[algo]["n_timesteps"]
    agent = load_agent(folder, env=ARM)
    obs = np.zeros(agent.model.observation_space.shape, dtype=np.float32)
    action, _ = agent.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match="trained on nmpc_gym/Arm-v0"):
        load_agent(folder, env="nmpc_gym/Crane-v0")


def test_a_complete_run_is_not_overwritten_without_overwrite(tmp_path, capsys):
    store, hp = tmp_path / "zoo", tiny_hyperparams(tmp_path, "td3")
    first = main(tiny_argv(store, "td3", hp, "-n", "100"))
    model = Path(first["folder"]) / "nmpc_gym-Arm-v0.zip"
    before = model.read_bytes()
    with pytest.raises(SystemExit, match="already holds a complete run.*--overwrite"):
        main(tiny_argv(store, "td3", hp, "-n", "100"))
    with pytest.raises(SystemExit, match="already holds a complete run"):
        main(tiny_argv(store, "td3", hp, "-n", "100", "--resume"))
    assert model.read_bytes() == before
    second = main(tiny_argv(store, "td3", hp, "-n", "150", "--overwrite"))
    assert second["folder"] == first["folder"] and second["n_timesteps"] == 150
    assert zoo_layout.is_complete(second["folder"], ARM)
    assert not list(model.parent.parent.glob(".*"))  # no partial or old folder left


class _Interrupt(BaseException):
    pass


def _interrupt_after_first_checkpoint(monkeypatch):
    save = AtomicCheckpoint.save

    def save_then_stop(self):
        path = save(self)
        raise _Interrupt(path)

    monkeypatch.setattr(AtomicCheckpoint, "save", save_then_stop)


def test_resume_continues_an_interrupted_run(tmp_path, monkeypatch):
    store, hp = tmp_path / "zoo", tiny_hyperparams(tmp_path, "sac")
    argv = tiny_argv(store, "sac", hp, "--checkpoint-freq", "100", "--eval-freq", "50")
    with monkeypatch.context() as m:
        _interrupt_after_first_checkpoint(m)
        with pytest.raises(_Interrupt):
            main(argv)
    final = zoo_layout.run_folder(store, "sac", ARM, 0)
    partial = zoo_layout.staging_folder(final)
    assert not final.exists()  # nothing published
    ckpt = partial / "rl_model_100_steps.zip"
    assert ckpt.is_file()
    assert (partial / "rl_model_vecnormalize_100_steps.pkl").is_file()
    assert (partial / "rl_model_replay_buffer_100_steps.pkl").is_file()
    # an interrupted run is neither restarted nor published silently
    with pytest.raises(SystemExit, match="interrupted run.*--resume"):
        main(argv)
    config = main([*argv, "--resume"])
    assert config["resumed_from"] == str(ckpt)
    assert config["num_timesteps_done"] == 200
    evals = np.load(final / "evaluations.npz")
    assert list(evals["timesteps"]) == [50, 100, 150, 200]  # the curve before the stop is kept
    assert json.loads((final / "config.json").read_text())["wall_time_s"] > 0
    assert not partial.exists()


def test_resume_from_an_explicit_checkpoint(tmp_path):
    store, hp = tmp_path / "zoo", tiny_hyperparams(tmp_path, "sac")
    first = main(tiny_argv(store, "sac", hp, "-n", "100", "--checkpoint-freq", "50",
                           "--keep-checkpoints"))
    ckpt = Path(first["folder"]) / "rl_model_50_steps.zip"
    assert ckpt.is_file()
    config = main(tiny_argv(store, "sac", hp, "--seed", "1", "--resume", str(ckpt)))
    assert config["resumed_from"] == str(ckpt)
    assert config["num_timesteps_done"] == 200


def test_a_run_stopped_while_being_published_is_published_next_time(tmp_path, monkeypatch):
    import nmpc_gym.training.rl as rl

    store, hp = tmp_path / "zoo", tiny_hyperparams(tmp_path, "td3")
    with monkeypatch.context() as m:
        m.setattr(rl, "publish", lambda partial, final: (_ for _ in ()).throw(_Interrupt()))
        with pytest.raises(_Interrupt):
            main(tiny_argv(store, "td3", hp, "-n", "100"))
    final = zoo_layout.run_folder(store, "td3", ARM, 0)
    assert not final.exists() and zoo_layout.is_complete(zoo_layout.staging_folder(final), ARM)
    t0 = time.perf_counter()
    config = main(tiny_argv(store, "td3", hp, "-n", "100", "--resume"))
    assert time.perf_counter() - t0 < 5  # published, not trained again
    assert config["folder"] == str(final) and zoo_layout.is_complete(final, ARM)
    assert not zoo_layout.staging_folder(final).exists()


# ---------------------------------------------------------------- frame stacking
def test_frame_stack_is_checked():
    from nmpc_gym.training.rl import frame_stack

    assert frame_stack({}) == 1 and frame_stack({"frame_stack": 4}) == 4
    for bad in (0, -2, 2.5, True, "4"):
        with pytest.raises(ValueError, match="frame_stack must be an integer >= 1"):
            frame_stack({"frame_stack": bad})


def test_loaded_agent_stacks_like_vec_frame_stack_with_episode_starts():
    """The stack kept by ``LoadedAgent`` for a batch of two rows, against a hand-written
    stack (oldest first, zeros before each episode's first observation)."""
    from gymnasium import spaces

    from nmpc_gym.agents.agent_loading import LoadedAgent

    class Echo:  # an SB3-like model that returns its (stacked) observation
        observation_space = spaces.Box(-np.inf, np.inf, (6,), np.float32)

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.array(obs, copy=True), state

    agent = LoadedAgent(Echo(), None, {}, frame_stack=3)
    a, b, c, d = (np.array([[k, 10 * k], [-k, -10 * k]], np.float32) for k in (1, 2, 3, 4))
    out, _ = agent.predict(a, episode_start=np.array([True, True]))
    np.testing.assert_array_equal(out, [[0, 0, 0, 0, 1, 10], [0, 0, 0, 0, -1, -10]])
    agent.predict(b, episode_start=np.array([False, False]))
    out, _ = agent.predict(c, episode_start=np.array([False, True]))  # row 1 starts anew
    np.testing.assert_array_equal(out, [[1, 10, 2, 20, 3, 30], [0, 0, 0, 0, -3, -30]])
    out, _ = agent.predict(d)  # no episode_start: both go on
    np.testing.assert_array_equal(out, [[2, 20, 3, 30, 4, 40], [0, 0, -3, -30, -4, -40]])
    single, _ = agent.predict(a[0])  # a new batch size: a new stack
    np.testing.assert_array_equal(single, [0, 0, 0, 0, 1, 10])
    with pytest.raises(ValueError, match="stacks 3 observations of 2 values"):
        agent.predict(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="frame_stack must be an integer >= 1"):
        LoadedAgent(Echo(), None, {}, frame_stack=0)


def test_a_frame_stacked_run_acts_as_sb3s_vec_frame_stack(tmp_path):
    """A tiny ``--variant stack`` run: its records say ``frame_stack: 4`` (for rl_zoo3),
    the policy takes 4 observations, and the loaded agent fed one raw observation per
    step gives the actions SB3's own ``VecNormalize`` + ``VecFrameStack`` stack gives the
    model, across an episode boundary."""
    import pickle

    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    store = tmp_path / "zoo"
    config = main(tiny_argv(store, "ppo", tiny_hyperparams(tmp_path, "ppo"),
                            "--variant", "stack"))
    folder = store / "stack" / "ppo" / "nmpc_gym-Arm-v0_1"
    assert Path(config["folder"]) == folder and config["frame_stack"] == 4
    files = zoo_layout.run_files(folder, ARM)
    assert zoo_layout.read_yaml(files["config_yml"])["frame_stack"] == 4
    assert json.loads(files["config_json"].read_text())["hyperparameters"]["frame_stack"] == 4
    agent = load_agent(folder, env=ARM)
    env = gym.make(ARM)
    dim = env.observation_space.shape[0]
    assert agent.frame_stack == 4 and agent.model.observation_space.shape == (4 * dim,)
    with open(files["vecnormalize"], "rb") as f:
        vecnorm = pickle.load(f)
    reference = DummyVecEnv([lambda: gym.make(ARM, max_episode_steps=7)])
    vecnorm.set_venv(reference)
    vecnorm.training = False
    stacked = VecFrameStack(vecnorm, 4)
    stacked.seed(5)
    obs_ref = stacked.reset()
    raw = vecnorm.get_original_obs()
    start = np.array([True])
    for _ in range(12):  # two episodes of 7 steps (the time limit): one boundary
        want, _ = agent.model.predict(obs_ref, deterministic=True)
        got, _ = agent.predict(raw, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(got, want)
        obs_ref, _, done, _ = stacked.step(want)
        raw, start = vecnorm.get_original_obs(), done
    with pytest.raises(ValueError, match=r"\(4 stacked\)"):
        load_agent(folder, env=gym.make(ARM, preview_steps=3))


# ---------------------------------------------------------------- one trainer per run
def test_a_run_being_trained_is_locked_against_a_second_trainer(tmp_path):
    """A live process's lock on the run makes a second trainer stop with a clear error
    (two sweeps once trained the same run folder at once); a lock whose process is gone
    is taken over, and no lock is left behind."""
    import subprocess
    import sys

    from nmpc_gym.training.rl import parse_args as parse
    from nmpc_gym.training.rl import train
    from nmpc_gym.training.rl_runs import RunExistsError, RunLock

    store = tmp_path / "zoo"
    hp = tiny_hyperparams(tmp_path, "ppo")
    args = parse(tiny_argv(store, "ppo", hp))
    final = zoo_layout.run_folder(store, "ppo", ARM, 0)
    lock = RunLock(final)
    holds = ("import sys, time; from pathlib import Path; "
             "from nmpc_gym.training.rl_runs import RunLock; RunLock(Path(sys.argv[1])).acquire(); "
             "print('held', flush=True); time.sleep(60)")
    sleeper = subprocess.Popen([sys.executable, "-c", holds, str(final)], text=True,
                               stdout=subprocess.PIPE)
    try:
        assert sleeper.stdout.readline().strip() == "held"
        with pytest.raises(RunExistsError, match=f"being trained by process {sleeper.pid}"):
            train(args)
        assert not final.exists() and lock.path.is_file()
    finally:
        sleeper.kill()
        sleeper.wait()
    # the holder is gone: its lock is stale and taken over
    config = train(args)
    assert Path(config["folder"]) == final and zoo_layout.is_complete(final, ARM)
    assert not lock.path.exists()
    with RunLock(final), pytest.raises(RunExistsError, match="being trained by process"):
        RunLock(final).__enter__()
    assert not lock.path.exists()


def test_rl_zoo_linear_schedules_are_rl_zoos(tmp_path):
    """``lin_<v>`` in a hyperparameter file is rl-zoo's linear schedule (compared with
    ``rl_zoo3.utils.linear_schedule`` where installed, up to rounding), and a run trains
    with it: PPO's learning rate falls to 0 at the end of the budget."""
    from nmpc_gym.training.rl_hyperparams import schedule

    lr = schedule("learning_rate", "lin_0.0003")
    for progress in (1.0, 0.75, 0.5, 0.1, 0.0):
        assert lr(progress) == pytest.approx(0.0003 * progress, rel=1e-12, abs=1e-15)
    zoo_utils = rl_zoo3_module("rl_zoo3.utils")
    ref = zoo_utils.linear_schedule(0.0003)
    for progress in (1.0, 0.3, 0.0):
        assert lr(progress) == pytest.approx(ref(progress), rel=1e-12, abs=1e-15)
    for bad in ("lin_", "lin_abc", "exp_0.1", "lin_-1", "lin_nan", "0.0003", "lin_1_0"):
        with pytest.raises(ValueError, match="linear schedule"):
            schedule("learning_rate", bad)
    hp = tiny_hyperparams(tmp_path, "ppo")
    table = yaml.safe_load(hp.read_text())
    for entry in table.values():
        entry["learning_rate"] = "lin_0.001"
        entry["clip_range"] = "lin_0.2"
    hp.write_text(yaml.safe_dump(table))
    config = main(tiny_argv(tmp_path / "zoo", "ppo", hp))
    assert zoo_layout.read_yaml(zoo_layout.run_files(config["folder"], ARM)["config_yml"])[
        "learning_rate"] == "lin_0.001"
    model = load_agent(config["folder"], env=ARM).model
    assert model.lr_schedule(1.0) == pytest.approx(0.001)
    assert model.lr_schedule(0.0) == 0.0
    assert model.clip_range(0.5) == pytest.approx(0.1)


def test_any_rl_zoo3_algorithm_trains_with_a_hyperparameter_entry(tmp_path):
    """An algorithm without a shipped file (A2C) trains from a file with an entry for the
    env, and the store loads the run back."""
    hp = tmp_path / "a2c.yml"
    hp.write_text(yaml.safe_dump({ARM: {"n_timesteps": 64, "policy": "MlpPolicy",
                                        "n_envs": 2, "n_steps": 8, "normalize": True,
                                        "learning_rate": "lin_0.0007",
                                        "policy_kwargs": "dict(net_arch=[16])"}}))
    config = main(tiny_argv(tmp_path / "zoo", "a2c", hp))
    assert config["algorithm"] == "a2c" and config["num_timesteps_done"] == 64
    (run,) = zoo.zoo_runs("a2c", ARM, tmp_path / "zoo")
    agent = agent_loading.load_run(run, ARM)
    assert type(agent.model).__name__ == "A2C" and agent.vecnormalize is not None
    assert agent.model.lr_schedule(1.0) == pytest.approx(0.0007)


def test_a_plant_declares_its_own_hyperparameter_files(tmp_path):
    """A plant's Training(hyperparams=...) is the default file of `train` on its env; the
    shipped envs keep the shipped files; a declared file must be an existing YAML file."""
    import dataclasses

    import examples.pendulum as pendulum
    from nmpc_gym.plants import PlantEnv, Training, register_plant
    from nmpc_gym.training.rl import parse_args
    from nmpc_gym.training.rl_hyperparams import HYPERPARAMS_DIR, default_hyperparams_file

    hp = tmp_path / "ppo.yml"
    hp.write_text("hp_plant/Hp-v0:\n  n_timesteps: 64\n  policy: MlpPolicy\n")

    class HpEnv(pendulum.PendulumEnv):
        plant = "hp_plant"

    register_plant(dataclasses.replace(pendulum.PENDULUM_SPEC, name="hp_plant"),
                   env=PlantEnv("hp_plant/Hp-v0", HpEnv, max_episode_steps=20),
                   tuning=pendulum.TUNING,
                   training=Training(episode_steps=20, hyperparams={"ppo": hp}))
    assert default_hyperparams_file("ppo", "hp_plant/Hp-v0") == hp
    assert default_hyperparams_file("sac", "hp_plant/Hp-v0") == HYPERPARAMS_DIR / "sac.yml"
    assert default_hyperparams_file("ppo", ARM) == HYPERPARAMS_DIR / "ppo.yml"
    assert parse_args(["--algo", "ppo", "--env", "hp_plant/Hp-v0"]).env == "hp_plant/Hp-v0"
    with pytest.raises(ValueError, match="existing .yml file"):
        Training(episode_steps=20, hyperparams={"ppo": tmp_path / "missing.yml"})
    with pytest.raises(TypeError, match="algorithm names to file paths"):
        Training(episode_steps=20, hyperparams={"ppo": 3})

"""Bad and edge inputs at the public boundaries: each is refused up front with a message
that says what was wrong and what is allowed (or handled), never a raw traceback after
the work, a silently wrong result or a lost output."""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401 - registers the envs

CRANE = "nmpc_gym/Crane-v0"


# ---------------------------------------------------------------------------- --import
def test_import_of_a_module_that_raises_is_a_value_error_naming_it(tmp_path, monkeypatch):
    from nmpc_gym.envs.registry import import_modules

    (tmp_path / "adv_raising_plant.py").write_text("raise RuntimeError('broken plant')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "adv_raising_plant", raising=False)
    with pytest.raises(ValueError, match="'adv_raising_plant'.*RuntimeError: broken plant"):
        import_modules(["adv_raising_plant"])


# ---------------------------------------------------------------------------- predict()
class _Returns:
    """A user policy whose ``predict`` returns ``value`` (``state`` included or not)."""

    def __init__(self, value):
        self.value = value

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.value


@pytest.mark.parametrize("value, error, message", [
    (np.zeros(2, np.float32), TypeError, r"must return \(action, state\).*got ndarray"),
    ((np.zeros(5), None), ValueError, r"action of shape \(5,\); the env's action space has "
                                      r"shape \(2,\)"),
    (("abc", None), TypeError, "action that is not numbers"),
    ((np.zeros(2), None, None), TypeError, "got a tuple of 3"),
])
def test_run_episode_names_a_bad_predict_result(value, error, message):
    from nmpc_gym.evaluation.episodes import run_episode

    env = gym.make(CRANE, max_episode_steps=3)
    with pytest.raises(error, match=message):
        run_episode(env, _Returns(value), seed=0)


def test_run_episode_takes_a_batch_of_one():
    from nmpc_gym.evaluation.episodes import run_episode

    batch = run_episode(gym.make(CRANE, max_episode_steps=3),
                        _Returns((np.full((1, 2), 0.5, np.float32), None)), seed=0)
    single = run_episode(gym.make(CRANE, max_episode_steps=3),
                         _Returns((np.full(2, 0.5), None)), seed=0)
    assert batch["steps"] == 3
    assert batch["return"] == single["return"] and batch["rms_error"] == single["rms_error"]


@pytest.mark.parametrize("obs", ["abc", np.zeros(181, complex)])
def test_nmpc_predict_refuses_observations_that_are_not_real_numbers(obs):
    from nmpc_gym.agents.nmpc import NMPCPolicy

    env = gym.make(CRANE)
    policy = NMPCPolicy.for_env(env)
    assert env.observation_space.shape == (181,)
    with pytest.raises(TypeError, match="observation must be an array of real numbers"):
        policy.predict(obs, episode_start=[True])


def test_make_policy_without_an_env_is_a_type_error():
    from nmpc_gym.agents.registry import make_policy

    with pytest.raises(TypeError, match="needs a Gymnasium env.*got NoneType"):
        make_policy("zero", None)


# ---------------------------------------------------------------------------- tasks
def test_make_tasks_runs_an_env_scenario_or_policy_given_twice_once():
    from nmpc_gym.evaluation.run import make_tasks

    tasks = make_tasks(["crane", CRANE], ["default", "default"], ["zero", "zero"], 2)
    assert [(t.env_id, t.scenario, t.policy, t.seed) for t in tasks] == [
        (CRANE, "default", "zero", 0), (CRANE, "default", "zero", 1)]
    assert len({t.key for t in tasks}) == len(tasks)


def test_make_tasks_refuses_seeds_the_results_file_cannot_hold():
    from nmpc_gym.evaluation.run import make_tasks

    top = 2**63 - 1
    assert [t.seed for t in make_tasks([CRANE], ["default"], ["zero"], 1, top)] == [top]
    with pytest.raises(ValueError, match=r"seed must be <= 9223372036854775806 .*2\*\*63"):
        make_tasks([CRANE], ["default"], ["zero"], 2, top)


# ---------------------------------------------------------------------------- programs
def test_tune_refuses_an_out_folder_before_any_episode(tmp_path, monkeypatch, capsys):
    from nmpc_gym.evaluation import tune

    monkeypatch.setattr(tune, "run_candidate", lambda task: pytest.fail("an episode ran"))
    with pytest.raises(SystemExit) as exc:
        tune.main(["--env", "crane", "--episodes", "1", "--workers", "0", "--out",
                   str(tmp_path)])
    assert exc.value.code == 2
    assert "is a folder: give a file name" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--device", "quantum"], "not a torch device: 'quantum'"),
    (["--hyperparams", "FILE.txt"], "must be a YAML file (.yml or .yaml)"),
    (["--hyperparams", "BAD.yml"], "is not valid YAML"),
    (["--hyperparams", "LIST.yml"], "must map env ids to hyperparameters, got a list"),
    (["--hyperparams", "OTHER.yml"], "has no entry for nmpc_gym/Crane-v0"),
    (["-f", "FILE.txt"], "is not a folder"),
    (["--env-kwargs", '{"nope": 1}'], "unexpected keyword argument 'nope'"),
    (["--env-kwargs", '{"control_steps": -3}'], "control_steps must be >= 1"),
])
def test_train_refuses_bad_arguments_up_front(tmp_path, capsys, extra, message):
    pytest.importorskip("rl_zoo3")
    from nmpc_gym.training.rl import parse_args

    (tmp_path / "FILE.txt").write_text("{}\n")
    (tmp_path / "BAD.yml").write_text("foo: [unclosed\n")
    (tmp_path / "LIST.yml").write_text("- 1\n- 2\n")
    (tmp_path / "OTHER.yml").write_text("other-env: {n_timesteps: 10}\n")
    extra = [str(tmp_path / a) if a.endswith((".txt", ".yml")) else a for a in extra]
    with pytest.raises(SystemExit) as exc:
        parse_args(["--algo", "ppo", "--env", CRANE, "-n", "64",
                    *(["-f", str(tmp_path / "zoo")] if "-f" not in extra else []), *extra])
    assert exc.value.code == 2
    assert message in " ".join(capsys.readouterr().err.split())
    assert not (tmp_path / "zoo").exists()


def test_train_sweep_refuses_a_folder_that_is_a_file(tmp_path, capsys):
    pytest.importorskip("rl_zoo3")
    from nmpc_gym.training.sweep import main

    (tmp_path / "f").write_text("x")
    with pytest.raises(SystemExit) as exc:
        main(["--dry-run", "-f", str(tmp_path / "f")])
    assert exc.value.code == 2
    assert "is not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--n-rules", "3"], "--n-rules: must be even, got 3"),
    (["--validation-fraction", "1.5"], "--validation-fraction"),
    (["--validation-fraction", "1"], "must be < 1"),
    (["--learning-rate", "nan"], "--learning-rate: must be a finite number > 0"),
    (["--max-epochs", "0"], "--max-epochs"),
    (["--name", "a/b"], "without folders"),
])
def test_train_friction_refuses_bad_arguments_before_the_experiment(tmp_path, capsys, extra,
                                                                    message):
    pytest.importorskip("torch")
    from nmpc_gym.training.friction import parse_args

    with pytest.raises(SystemExit) as exc:
        parse_args(["--run-experiment", "--out-dir", str(tmp_path / "out"), *extra])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "nmpc-gym train-friction" in err


def test_train_friction_names_missing_data(tmp_path, capsys):
    pytest.importorskip("torch")
    from nmpc_gym.training.friction import parse_args

    with pytest.raises(SystemExit):
        parse_args(["--data", str(tmp_path / "none.npz")])
    assert "--data: no such file" in capsys.readouterr().err


@pytest.mark.parametrize("where, message", [
    ("folder", "is a folder: give a file name"), ("device", "not a regular file"),
    ("under_a_file", "is not a folder")])
def test_realtime_refuses_a_log_path_that_cannot_hold_the_log(tmp_path, where, message):
    from nmpc_gym.realtime.runner import RunConfig

    (tmp_path / "f").write_text("x")
    path = {"folder": tmp_path, "device": Path("/dev/null"),
            "under_a_file": tmp_path / "f" / "log.jsonl"}[where]
    if where == "device" and not path.exists():
        pytest.skip("no /dev/null here")
    with pytest.raises(ValueError, match=message):
        RunConfig(env_id="nmpc_gym/Arm-v0", log_path=path)
    assert RunConfig(env_id="nmpc_gym/Arm-v0", log_path=tmp_path / "log.jsonl").log_path \
        == tmp_path / "log.jsonl"


# ---------------------------------------------------------------------------- the store
def test_read_yaml_of_a_damaged_file_is_a_value_error_naming_it(tmp_path):
    from nmpc_gym.agents.zoo_layout import read_yaml

    bad = tmp_path / "args.yml"
    bad.write_text("seed: [unclosed\n")
    with pytest.raises(ValueError, match="args.yml is not valid YAML"):
        read_yaml(bad)


def test_vecnormalize_of_another_env_is_refused():
    from nmpc_gym.agents.agent_loading import _check_vecnormalize

    model = SimpleNamespace(observation_space=gym.spaces.Box(-1, 1, (181,)))
    stats = SimpleNamespace(obs_rms=SimpleNamespace(mean=np.zeros(109)))
    with pytest.raises(ValueError, match=r"shape \(109,\).*shape \(181,\)"):
        _check_vecnormalize(stats, Path("vecnormalize.pkl"), model, None)
    _check_vecnormalize(SimpleNamespace(obs_rms=SimpleNamespace(mean=np.zeros(181))),
                        Path("vecnormalize.pkl"), model, None)
    stacked = SimpleNamespace(observation_space=gym.spaces.Box(-1, 1, (4 * 109,)))
    _check_vecnormalize(stats, Path("vecnormalize.pkl"), stacked, 4)


def test_a_model_of_another_algorithm_is_a_value_error(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import TD3

    from nmpc_gym.agents.agent_loading import load_agent

    model = TD3("MlpPolicy", gym.make("Pendulum-v1"), buffer_size=10, device="cpu")
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="cannot be loaded as a PPO model.*another algorithm"):
        load_agent(tmp_path / "model.zip", algo="ppo")
    assert type(load_agent(tmp_path / "model.zip", algo="td3").model).__name__ == "TD3"


def test_an_agent_interface_mismatch_does_not_claim_the_env_it_was_trained_on():
    from nmpc_gym.agents.learned import AgentRun, _check_agent_env
    from nmpc_gym.agents.registry import parse_policy

    run = AgentRun(None, Path("model.zip"), "0" * 16, (("control_steps", 10),))
    with pytest.raises(ValueError) as exc:
        _check_agent_env(parse_policy("td3:model.zip"), run, gym.make(CRANE), CRANE)
    assert "trained on" not in str(exc.value)
    assert f"trained with control_steps=10; this env ({CRANE}) has control_steps=1" \
        in str(exc.value)

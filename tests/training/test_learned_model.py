"""nmpc-learned's data and fit: closed-loop data of the unmodelled robot give a friction
residual near the plant's true one (the scenario's declared law), the env steps are
counted, the data seeds stay off the board's, the file round-trips through the loader and
the policy factory picks the model of the env's plant variant."""

import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.learned_friction import (
    learned_path,
    load_learned,
    make_learned_policy,
    plant_variant,
)
from nmpc_gym.evaluation.episodes import make_env
from nmpc_gym.evaluation.scenarios import get_scenario
from nmpc_gym.evaluation.scenarios import plant_variant as scenario_variant
from nmpc_gym.models.friction import ResidualFriction
from nmpc_gym.training.learned_model import (
    BOARD_SEEDS,
    LearningSettings,
    collect,
    learn,
    save_record,
)

ROBOT = "nmpc_gym/MobileRobot-v0"
STEPS = 500


@pytest.fixture(scope="module")
def record():
    st = LearningSettings(rounds=2, episodes=4, max_episode_steps=STEPS, seed=4000)
    return learn(ROBOT, "unmodelled", st, progress=False)


def test_the_learned_residual_is_near_the_plants_true_one(record):
    spec = gym.make(ROBOT).unwrapped.plant_spec
    truth = get_scenario("unmodelled").make_kwargs(ROBOT)["friction"]
    base = ResidualFriction(spec.controller_friction())
    # the commands the references ask for: v in [0.2, 0.7] m/s, omega in [-0.5, 0.5] rad/s
    grid = np.stack([np.linspace(0.2, 0.7, 11), np.linspace(-0.5, 0.5, 11)], axis=1)
    true_r = truth.evaluate(grid)[0] - base.evaluate(grid)[0]
    first = record["rounds"][0]
    from nmpc_gym.agents.learned_friction import model_from_record

    learned = model_from_record(record["model"]).evaluate(grid)[0] - base.evaluate(grid)[0]
    err = np.sqrt(((learned - true_r) ** 2).mean(axis=0))
    size = np.sqrt((true_r ** 2).mean(axis=0))
    # the nominal model's error is the residual itself: learning must remove most of it
    assert np.all(err < 0.5 * size), (err, size)
    assert first["env_steps"] == 4 * STEPS and record["env_steps"] == 8 * STEPS


def test_data_seeds_are_not_board_seeds(record):
    assert not set(record["data_seeds"]) & set(BOARD_SEEDS)
    assert record["data_seeds"] == list(range(4000, 4008))
    with pytest.raises(ValueError, match="overlap the board"):
        LearningSettings(seed=10)
    with pytest.raises(ValueError, match="board seed"):
        collect(ROBOT, "unmodelled", None, [3], max_episode_steps=5)


def test_file_round_trip_and_the_policy_picks_its_plant(record, tmp_path):
    path = save_record(record, tmp_path)
    assert path == learned_path(ROBOT, "unmodelled", tmp_path)
    model, back = load_learned(ROBOT, "unmodelled", tmp_path)
    assert back["env_steps"] == record["env_steps"]
    np.testing.assert_array_equal(
        model.as_array(), load_learned(ROBOT, "unmodelled", tmp_path, round=1)[0].as_array())
    assert json.loads(path.read_text())["kind"] == "nmpc-learned"
    env = make_env(ROBOT, "unmodelled")
    assert plant_variant(env) == "unmodelled"
    policy = make_learned_policy(env, zoo=tmp_path)
    np.testing.assert_array_equal(policy.friction.as_array(), model.as_array())
    # a scenario that changes only the noise runs the default plant: its model is missing
    noisy = make_env(ROBOT, "noise_x3")
    assert plant_variant(noisy) == "default"
    with pytest.raises(FileNotFoundError, match="nmpc-gym learn"):
        make_learned_policy(noisy, zoo=tmp_path)
    with pytest.raises(ValueError, match="round must be"):
        load_learned(ROBOT, "unmodelled", tmp_path, round=5)


def test_plant_variants_of_the_scenarios():
    assert scenario_variant("default", ROBOT) == "default"
    assert scenario_variant("disturbance_x2", ROBOT) == "default"
    assert scenario_variant("noise@3", ROBOT) == "default"
    assert scenario_variant("mismatch", ROBOT) == "mismatch"
    assert scenario_variant("unmodelled", ROBOT) == "unmodelled"
    assert scenario_variant("unmodelled@1", ROBOT) == "unmodelled"
    # the sweep runs the model of size 1 on the other sizes
    assert scenario_variant("unmodelled@0.5", ROBOT) == "unmodelled"
    assert scenario_variant("friction@2", ROBOT) == "friction@2"

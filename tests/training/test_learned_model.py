"""nmpc-learned's data and fit, for both model forms (a residual network, a neuro-fuzzy
model of the whole friction): closed-loop data of the unmodelled robot give a friction
model whose correction of the nominal one is near the plant's true one (the scenario's
declared law), the env steps are counted, the data seeds stay off the board's, the file
round-trips through the loader and the policy factory picks the model of the env's plant
variant."""

import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.learned_friction import (
    LEARNED_KINDS,
    learned_path,
    load_learned,
    make_learned_policy,
    plant_variant,
)
from nmpc_gym.evaluation.episodes import make_env
from nmpc_gym.evaluation.scenarios import get_scenario
from nmpc_gym.evaluation.scenarios import plant_variant as scenario_variant
from nmpc_gym.models.friction import ResidualFriction, TakagiSugenoFriction
from nmpc_gym.training.learned_model import (
    BOARD_SEEDS,
    LearningSettings,
    collect,
    learn,
    save_record,
)

ROBOT = "nmpc_gym/MobileRobot-v0"
STEPS = 500


@pytest.fixture(scope="module", params=sorted(LEARNED_KINDS))
def record(request):
    st = LearningSettings(rounds=2, episodes=4, max_episode_steps=STEPS, seed=4000,
                          model=request.param)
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
    # (the neuro-fuzzy form, 4 rules, on these 4,000 steps: about 3/4 on the v drive and
    # half on the omega drive)
    share = 0.5 if record["kind"] == "nmpc-learned" else 0.6
    assert np.all(err < share * size), (err, size)
    assert first["env_steps"] == 4 * STEPS and record["env_steps"] == 8 * STEPS


def test_data_seeds_are_not_board_seeds(record):
    assert not set(record["data_seeds"]) & set(BOARD_SEEDS)
    assert record["data_seeds"] == list(range(4000, 4008))
    with pytest.raises(ValueError, match="overlap the board"):
        LearningSettings(seed=10)
    with pytest.raises(ValueError, match="board seed"):
        collect(ROBOT, "unmodelled", None, [3], max_episode_steps=5)


def test_file_round_trip_and_the_policy_picks_its_plant(record, tmp_path):
    kind = record["kind"]
    form = {v: k for k, v in LEARNED_KINDS.items()}[kind]
    path = save_record(record, tmp_path)
    assert path == learned_path(ROBOT, "unmodelled", tmp_path, kind)
    assert path.parent.parent.name == kind
    model, back = load_learned(ROBOT, "unmodelled", tmp_path, kind=kind)
    assert isinstance(model, TakagiSugenoFriction if form == "neuro-fuzzy"
                      else ResidualFriction)
    assert back["env_steps"] == record["env_steps"]
    np.testing.assert_array_equal(
        model.as_array(),
        load_learned(ROBOT, "unmodelled", tmp_path, round=1, kind=kind)[0].as_array())
    assert json.loads(path.read_text())["kind"] == kind
    # the other form's file is not there
    other = next(v for v in LEARNED_KINDS.values() if v != kind)
    with pytest.raises(FileNotFoundError, match="nmpc-gym learn"):
        load_learned(ROBOT, "unmodelled", tmp_path, kind=other)
    env = make_env(ROBOT, "unmodelled")
    assert plant_variant(env) == "unmodelled"
    policy = make_learned_policy(env, zoo=tmp_path, kind=kind)
    np.testing.assert_array_equal(policy.friction.as_array(), model.as_array())
    # a scenario that changes only the noise runs the default plant: its model is missing
    noisy = make_env(ROBOT, "noise_x3")
    assert plant_variant(noisy) == "default"
    hint = "nmpc-gym learn" + (" .* --model neuro-fuzzy" if form == "neuro-fuzzy" else "")
    with pytest.raises(FileNotFoundError, match=hint):
        make_learned_policy(noisy, zoo=tmp_path, kind=kind)
    with pytest.raises(ValueError, match="round must be"):
        load_learned(ROBOT, "unmodelled", tmp_path, round=5, kind=kind)


def test_the_learned_model_vanishes_at_rest(record):
    from nmpc_gym.agents.learned_friction import model_from_record

    model = model_from_record(record["model"])
    np.testing.assert_allclose(model.evaluate(np.zeros((1, 2)))[0], 0.0, atol=1e-12)


def test_settings_check_the_model_form():
    assert LearningSettings(model="neuro-fuzzy").kind == "nmpc-learned-nf"
    assert LearningSettings().kind == "nmpc-learned"
    with pytest.raises(ValueError, match="model must be one of"):
        LearningSettings(model="gp")
    with pytest.raises(ValueError, match="rules must be even"):
        LearningSettings(model="neuro-fuzzy", rules=5)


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


def test_the_command_takes_short_env_names_and_refuses_unknown_ones(monkeypatch, tmp_path,
                                                                    capsys):
    from nmpc_gym.training import learned_model

    calls = []

    def fake_learn(env_id, scenario, settings):
        calls.append((env_id, scenario))
        return {"env_steps": 0, "wall_time_s": 0.0}

    monkeypatch.setattr(learned_model, "learn", fake_learn)
    monkeypatch.setattr(learned_model, "save_record", lambda record, zoo: tmp_path / "x.json")
    assert learned_model.main(["--env", "mobile_robot", "--env", ROBOT,
                               "--scenario", "unmodelled@2", "--zoo", str(tmp_path)]) == 0
    assert calls == [(ROBOT, "unmodelled@2")]  # one env, given twice
    for argv, message in ((["--env", "nosuch"], "unknown env 'nosuch'"),
                          (["--env", "arm", "--scenario", "nope"], "nope")):
        with pytest.raises(SystemExit):
            learned_model.main(argv)
        assert message in capsys.readouterr().err
    assert len(calls) == 1

"""The Optuna stage of ``nmpc-gym tune`` and the tuned NMPC (``nmpc-tuned``): the env-step
budget (counted from the episodes run, shared by the processes of one study), the training
seeds, the tuned file and the factory that reads it, and the errors on bad input."""

from __future__ import annotations

import json
import math
import multiprocessing
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.tuned import (
    EKF_FACTORS,
    NMPC_FACTORS,
    apply_factors,
    factor_names,
    load_tuned,
    make_tuned_policy,
    tuned_path,
)
from nmpc_gym.evaluation import tune_optuna
from nmpc_gym.evaluation.tune_optuna import (
    BOARD_SEEDS,
    _CountingVectorEnv,
    check_training_seeds,
    counted_steps,
    main,
)

ROBOT = "nmpc_gym/MobileRobot-v0"
SHIPPED = Path(__file__).resolve().parents[2] / "agents_zoo" / "nmpc-tuned"
CUT = 15  # samples per episode in the small studies
EPISODES = 2
PLANNED = CUT * EPISODES


def _small(tmp_path: Path, budget: int, *extra: str) -> list[str]:
    return ["--env", ROBOT, "--budget-steps", str(budget), "--episodes", str(EPISODES),
            "--max-episode-steps", str(CUT), "--storage", str(tmp_path / "study.journal"),
            "--zoo", str(tmp_path / "zoo"), *extra]


def _study(tmp_path: Path) -> optuna.Study:
    return optuna.load_study(
        study_name=tune_optuna.study_name_for("nmpc-tuned", ROBOT),
        storage=tune_optuna.make_storage(str(tmp_path / "study.journal")))


def _record(tmp_path: Path) -> dict:
    return json.loads(tuned_path(ROBOT, tmp_path / "zoo").read_text())


# ------------------------------------------------------------------------------ budget
class _FakeVectorEnv:
    """Sub-env i's episode ends after ``lengths[i]`` steps (then it is stepped on)."""

    def __init__(self, lengths):
        self.lengths = np.asarray(lengths)
        self.num_envs = len(lengths)
        self.t = np.zeros(self.num_envs, int)

    def reset(self, seed=None):
        self.t[:] = 0
        return np.zeros(self.num_envs), {}

    def step(self, actions):
        self.t += 1
        ended = self.t == self.lengths
        self.t[self.t > self.lengths] = 1  # auto-reset: a new episode
        return None, None, ended, np.zeros(self.num_envs, bool), {}


def test_the_counting_env_counts_each_episodes_steps_up_to_its_end():
    venv = _CountingVectorEnv(_FakeVectorEnv([3, 7, 5]))
    venv.reset()
    for _ in range(10):  # stepped on after the ends, as run_episodes does
        venv.step(None)
    assert venv.steps == 3 + 7 + 5
    assert venv.num_envs == 3  # everything else is the wrapped env's
    venv.reset()
    venv.step(None)
    assert venv.steps == 15 + 3


def test_counted_steps_reserves_running_trials_and_yields_to_earlier_ones():
    study = optuna.create_study()
    first, second = study.ask(), study.ask()  # running, numbers 0 and 1
    study.add_trial(optuna.trial.create_trial(value=1.0, user_attrs={"env_steps": 30}))
    study.add_trial(optuna.trial.create_trial(state=optuna.trial.TrialState.FAIL))
    study.enqueue_trial({})  # waiting: not counted
    trials = study.get_trials()
    # two running trials at 40 planned each, 30 counted, a failed one without a count at 40
    assert counted_steps(trials, 40) == 40 + 40 + 30 + 40
    # trial 1 counts trial 0 (asked before it) but not itself nor later running ones
    assert counted_steps([t for t in trials if t.number != 1], 40, before=1) == 40 + 30 + 40
    assert counted_steps([t for t in trials if t.number != 0], 40, before=0) == 30 + 40
    assert first.number == 0 and second.number == 1


def test_the_budget_stops_the_study_and_counts_the_steps_run(tmp_path, monkeypatch):
    seen = []
    from nmpc_gym.evaluation import episodes

    real = episodes.run_episodes

    def spy(venv, policy, seeds):
        seen.append(list(seeds))
        return real(venv, policy, seeds)

    monkeypatch.setattr(episodes, "run_episodes", spy)
    budget = 4 * PLANNED + PLANNED // 2  # room for four trials, not five
    out = main(_small(tmp_path, budget))
    study = _study(tmp_path)
    trials = study.get_trials()
    assert [t.state for t in trials] == [optuna.trial.TrialState.COMPLETE] * 4
    # each trial ran its episodes to the cut (truncated, none ended early)
    assert [t.user_attrs["env_steps"] for t in trials] == [PLANNED] * 4
    assert len(seen) == 4 and all(s == [1000, 1001] for s in seen)
    record = json.loads(Path(out[ROBOT]).read_text())
    assert record["steps_used"] == 4 * PLANNED <= record["budget_steps"] == budget
    assert [t["env_steps"] for t in record["trials"]] == [PLANNED] * 4
    # the first trial is the declared settings
    assert trials[0].params == {k: 1.0 for k in factor_names("mobile_robot")}
    # the best: the lowest value (no early ends); its factors and settings in the file
    best = min(trials, key=lambda t: t.value)
    assert record["best"]["trial"] == best.number
    assert record["factors"] == best.params
    nmpc, est = apply_factors("mobile_robot", best.params)
    assert record["settings"]["nmpc"]["input_weight"] == list(nmpc.input_weight)
    assert record["settings"]["estimator"]["r"] == list(est.r)
    # a trial's value is the IQM of its episodes' RMSE (two: their mean)
    assert best.value == pytest.approx(np.mean(best.user_attrs["rms_errors"]))
    # resumed with the same budget: nothing more runs
    main(_small(tmp_path, budget))
    assert len(_study(tmp_path).trials) == 4


def test_a_second_process_shares_the_count(tmp_path):
    """A resumed study counts the steps of the trials before it; two processes at once on
    one storage together stay within the budget."""
    main(_small(tmp_path, 2 * PLANNED))
    main(_small(tmp_path, 5 * PLANNED, "--worker-index", "1"))
    trials = _study(tmp_path).get_trials()
    assert sum(t.user_attrs["env_steps"] for t in trials) == 5 * PLANNED
    assert len(trials) == 5
    # two processes at once
    shared = tmp_path / "shared"
    shared.mkdir()
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=main, args=(_small(shared, 6 * PLANNED + 5, "--worker-index",
                                                   str(i)),)) for i in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    trials = _study(shared).get_trials()
    steps = [t.user_attrs.get("env_steps") for t in trials]
    assert all(s is not None for s in steps)
    assert sum(steps) == 6 * PLANNED  # exactly the six trials that fit
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 6
    # anything else is a trial that found the budget taken, with no steps
    assert all(t.user_attrs.get("skipped") == "budget" and t.user_attrs["env_steps"] == 0
               for t in trials if t not in complete)


def test_a_study_refuses_other_search_settings(tmp_path):
    main(_small(tmp_path, PLANNED))
    argv = _small(tmp_path, 2 * PLANNED)
    argv[argv.index("--episodes") + 1] = "3"
    with pytest.raises(ValueError, match="other search settings.*episodes: 2"):
        main(argv)


# ------------------------------------------------------------------------------- seeds
def test_tuning_seeds_are_disjoint_from_the_boards():
    from nmpc_gym.evaluation.leaderboard import DEFAULT_EPISODES

    assert BOARD_SEEDS == range(0, DEFAULT_EPISODES)
    assert check_training_seeds([1000, 1003]) == [1000, 1003]
    for bad in ([0], [15], [999, 1000]):
        with pytest.raises(ValueError, match="training seeds >= 1000"):
            check_training_seeds(bad)
    with pytest.raises(SystemExit):
        main(["--seed", "0", "--env", ROBOT])


def test_the_shipped_tuned_files_use_training_seeds_only():
    files = sorted(SHIPPED.glob("*/tuned.json"))
    assert {f.parent.name for f in files} == {"nmpc_gym-Arm-v0", "nmpc_gym-Crane-v0",
                                              "nmpc_gym-MobileRobot-v0"}
    for f in files:
        data = json.loads(f.read_text())
        assert data["seeds"] and not set(data["seeds"]) & set(BOARD_SEEDS)
        assert min(data["seeds"]) >= 1000
        assert data["scenario"] == "default"
        assert data["steps_used"] <= data["budget_steps"] <= 1_000_000
        assert data["steps_used"] == sum(t["env_steps"] for t in data["trials"])
        load_tuned(data["env_id"])  # valid


# ----------------------------------------------------------------------------- factory
def _declared(plant: str):
    """The plant's declaration, read from its tuning module directly."""
    import importlib

    mod = importlib.import_module(f"nmpc_gym.plants.{plant}.tuning")
    return mod.NMPC, mod.ADAPTIVE


@pytest.mark.parametrize("env_id", ["nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", ROBOT])
def test_the_factory_policy_has_the_shipped_factors_times_the_declared_defaults(env_id):
    data = json.loads(tuned_path(env_id).read_text())
    f = data["factors"]
    env = gym.make(env_id)
    policy = make_tuned_policy(env)
    nmpc, est = _declared(data["plant"])
    s, e = policy.settings, policy.estimator_settings

    def times(values, k):
        return pytest.approx(tuple(k * v for v in values), rel=1e-12)

    assert s.state_weight == times(nmpc.state_weight, f["state_weight"])
    assert s.terminal_state_weight == times(nmpc.terminal_state_weight,
                                            f["state_weight"] * f["terminal_weight"])
    assert s.terminal_output_weight == times(nmpc.terminal_output_weight,
                                             f["terminal_weight"])
    assert s.input_weight == times(nmpc.input_weight, f["input_weight"])
    assert s.output_weight == nmpc.output_weight and s.horizon == nmpc.horizon
    assert s.penalty_weight == nmpc.penalty_weight
    assert e.q_state == times(est.q_state, f["q_state"])
    assert e.q_disturbance == times(est.q_disturbance, f["q_disturbance"])
    assert e.q_disturbance_rate == times(est.q_disturbance_rate, f["q_disturbance"])
    assert e.r == times(est.r, f["r"])
    for name in ("p0_state", "p0_disturbance", "p0_disturbance_rate", "p0_params"):
        assert getattr(e, name) == times(getattr(est, name), f["p0"])
    assert e.q_params == times(est.q_params, f.get("q_params", 1.0))
    assert e.estimated_params == est.estimated_params
    assert e.adaptive_noise == est.adaptive_noise
    assert e.initial_noise_scale == est.initial_noise_scale
    action, _ = policy.predict(env.reset(seed=1000)[0], episode_start=np.array([True]))
    assert env.action_space.contains(np.asarray(action, dtype=env.action_space.dtype))
    env.close()


def test_all_factors_one_are_the_declared_adaptive_settings():
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.agents.ocp import settings_for

    for plant in ("arm", "crane", "mobile_robot"):
        names = factor_names(plant)
        assert set(names) <= set(NMPC_FACTORS) | set(EKF_FACTORS)
        assert ("q_params" in names) == bool(adaptive_settings(plant).estimated_params)
        nmpc, est = apply_factors(plant, {k: 1.0 for k in names})
        assert nmpc == settings_for(plant) and est == adaptive_settings(plant)


def _write(zoo: Path, env_id: str, text: str) -> None:
    path = tuned_path(env_id, zoo)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_the_factory_rejects_a_missing_or_damaged_file(tmp_path):
    env = gym.make(ROBOT)
    with pytest.raises(ValueError, match="does not exist.*nmpc-gym tune --stage optuna "
                       "--env nmpc_gym/MobileRobot-v0"):
        make_tuned_policy(env, zoo=tmp_path)
    good = json.loads(tuned_path(ROBOT).read_text())
    cases = {
        "{not json": "JSONDecodeError",
        "[1, 2]": "not an object",
        json.dumps({**good, "format": "other/9"}): "format 'other/9'",
        json.dumps({**good, "env_id": "nmpc_gym/Arm-v0"}): "file of env 'nmpc_gym/Arm-v0'",
        json.dumps({**good, "factors": {**good["factors"], "r": -1.0}}): "'r' must be",
        json.dumps({**good, "factors": {**good["factors"], "r": math.inf}}): "'r' must be",
        json.dumps({**good, "factors": {"r": 1.0}}): "missing",
        json.dumps({**good, "factors": {**good["factors"], "q_params": 1.0}}): "unknown",
        json.dumps({**good, "plant": "submarine"}): "damaged",
    }
    for text, why in cases.items():
        _write(tmp_path, ROBOT, text)
        with pytest.raises(ValueError, match=f"damaged.*{why}|{why}.*rerun") as info:
            make_tuned_policy(env, zoo=tmp_path)
        assert "nmpc-gym tune --stage optuna --env nmpc_gym/MobileRobot-v0" in str(info.value)
    env.close()


def test_bad_factors_raise_clear_errors():
    with pytest.raises(TypeError, match="mapping"):
        apply_factors("arm", [1.0])
    with pytest.raises(ValueError, match="factor 'p0' must be a finite number > 0"):
        apply_factors("arm", {**{k: 1.0 for k in factor_names("arm")}, "p0": 0.0})
    with pytest.raises(ValueError, match="factor 'r' must be"):
        apply_factors("arm", {**{k: 1.0 for k in factor_names("arm")}, "r": True})


# ------------------------------------------------------------------------ command line
@pytest.mark.parametrize("argv, message", [
    (["--budget-steps", "0"], "--budget-steps"),
    (["--budget-steps", "1000001"], "--budget-steps"),
    (["--episodes", "0"], "--episodes"),
    (["--seed", "15"], "--seed"),
    (["--low", "2"], "must bracket 1"),
    (["--high", "0.5"], "must bracket 1"),
    (["--storage", "study.db"], "RDB URL"),
    (["--env", "nosuch"], "nosuch"),
])
def test_bad_arguments_stop_before_any_trial(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["--zoo", str(tmp_path), "--storage", str(tmp_path / "s.journal"), *argv])
    assert info.value.code == 2
    assert message in capsys.readouterr().err
    assert not tmp_path.joinpath("nmpc-tuned").exists()
    assert not tmp_path.joinpath("s.journal").exists()


def test_the_tune_command_dispatches_the_optuna_stage(tmp_path):
    from nmpc_gym.evaluation.tune import main as tune_main

    out = tune_main(["--stage", "optuna", *_small(tmp_path, PLANNED)])
    assert set(out) == {ROBOT}
    record = _record(tmp_path)
    assert record["steps_used"] == PLANNED and len(record["trials"]) == 1
    assert record["command"].startswith("nmpc-gym tune --stage optuna --env " + ROBOT)


def test_the_kind_is_unavailable_for_a_plant_without_a_tuned_file(tmp_path):
    from nmpc_gym.agents.tuned import tuned_files, unavailable_reason

    assert tuned_files("arm", tmp_path) == []
    why = unavailable_reason("arm", tmp_path)
    assert "no tuned NMPC of plant 'arm'" in why and "nmpc-gym tune --stage optuna" in why
    good = json.loads(tuned_path("nmpc_gym/Arm-v0").read_text())
    _write(tmp_path, "nmpc_gym/Arm-v0", json.dumps(good))
    _write(tmp_path, ROBOT, "{damaged")
    assert tuned_files("arm", tmp_path) == [tuned_path("nmpc_gym/Arm-v0", tmp_path)]
    assert unavailable_reason("arm", tmp_path) is None
    assert unavailable_reason("mobile_robot", tmp_path) is not None


def test_a_failed_trial_counts_the_steps_it_ran(tmp_path, monkeypatch):
    from nmpc_gym.evaluation import episodes

    def breaks(venv, policy, seeds):
        venv.reset(seed=list(seeds))
        for _ in range(5):
            venv.step(np.zeros((venv.num_envs, 2)))
        raise FloatingPointError("diverged")

    monkeypatch.setattr(episodes, "run_episodes", breaks)
    with pytest.raises(RuntimeError, match="5 trials in a row failed.*diverged"):
        main(_small(tmp_path, 20 * PLANNED))
    trials = _study(tmp_path).get_trials()
    assert [t.state for t in trials] == [optuna.trial.TrialState.FAIL] * 5
    assert [t.user_attrs["env_steps"] for t in trials] == [5 * EPISODES] * 5
    assert all("diverged" in t.user_attrs["error"] for t in trials)
    assert counted_steps(trials, PLANNED) == 25 * EPISODES

"""The evaluation runner ``nmpc_gym.evaluation.run``: seeded, resumable, clear errors."""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import json
import shutil
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.evaluation.metrics import episode_metrics, iqm
from nmpc_gym.evaluation.run import (
    TIMING_FIELDS,
    LocalBackend,
    ResultsFile,
    build_policy,
    main,
    make_env,
    make_tasks,
    parse_policy_spec,
    record_key,
    run_tasks,
)
from nmpc_gym.evaluation.scenarios import SCENARIOS, get_scenario
from nmpc_gym.plants.arm.model import ARM_SPEC, ArmParams
from nmpc_gym.plants.mobile_robot.model import MOBILE_ROBOT_SPEC
from nmpc_gym.plants.parts import ReportMetric

STEPS = 40


def tasks():
    return make_tasks(["nmpc_gym/Arm-v0"], ["default", "mismatch"],
                      ["nmpc", "baseline", "random"], episodes=2, seed=5,
                      max_episode_steps=STEPS)


def seed_part(record):
    """A record without the fields that depend on the machine's speed."""
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


def by_key(records):
    return {record_key(r): seed_part(r) for r in records}


def assert_same_metrics(a, b, rtol=1e-9):
    """Equal records, numbers equal to ``rtol``. Across processes (pool, Ray) the same
    seeded episode can differ in the last bits: small BLAS calls and vectorised sums
    round differently with the memory alignment of their operands."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, (a, b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same_metrics(a[k], b[k], rtol)
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_same_metrics(x, y, rtol)
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=rtol, abs=1e-12), (a, b)
    else:
        assert a == b


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """All tasks in one uninterrupted serial run."""
    path = tmp_path_factory.mktemp("ref") / "results.jsonl"
    records = run_tasks(tasks(), path, progress=False)
    return path, records


def test_one_record_per_task_with_the_metrics(reference_run):
    path, records = reference_run
    assert len(records) == len(tasks()) == len(path.read_text().splitlines())
    for r in records:
        assert r["steps"] == STEPS or (r["agent"] == "random" and r["terminated"])
        assert r["plant"] == "arm" and r["error_unit"] == "rad"
        assert r["label"] == {"nmpc": "NMPC+EKF (Gauss-Newton)", "baseline": "computed-torque-pd",
                              "random": "random"}[r["agent"]]
        assert r["constraints"]["state"]["name"] == "joint_speed"
        assert set(r["constraints"]["input_saturation"]) == {"steps", "duration_s",
                                                             "max_excess"}
        if r["agent"] == "nmpc":
            s = r["solver"]
            assert 0 < s["p50"] <= s["p99"] <= s["max"]
            assert s["deadline_s"] == 0.025 and sum(s["histogram"]) == STEPS
        else:
            assert r["solver"] is None
    assert {(r["scenario"], r["agent"], r["seed"]) for r in records} == {
        (s, a, seed) for s in ("default", "mismatch") for a in ("nmpc", "baseline", "random")
        for seed in (5, 6)}


def test_interrupted_run_resumes_with_identical_metrics(reference_run, tmp_path, capsys):
    _, reference = reference_run
    path = tmp_path / "results.jsonl"
    all_tasks = tasks()
    run_tasks(all_tasks[:5], path, progress=False)
    with open(path, "a") as f:  # an interruption in the middle of writing a line
        f.write('{"env_id": "nmpc_gym/Arm-v0", "scenario": "def')
    records = run_tasks(all_tasks, path, progress=False)
    assert "corrupted results line(s) skipped" in capsys.readouterr().err
    assert by_key(records) == by_key(reference)
    # nothing is run twice: one valid line per task (the corrupted one is removed, kept
    # in a backup)
    lines = path.read_text().splitlines()
    assert len(lines) == len(all_tasks)
    assert len(list(tmp_path.glob("results.jsonl.corrupt-*"))) == 1
    again = run_tasks(all_tasks, path, progress=False)
    assert "corrupted" not in capsys.readouterr().err  # reported once
    assert len(path.read_text().splitlines()) == len(lines)
    assert by_key(again) == by_key(reference)


def test_process_pool_gives_the_same_metrics(reference_run, tmp_path):
    _, reference = reference_run
    records = run_tasks(tasks()[:6], tmp_path / "pool.jsonl", backend=LocalBackend(2),
                        progress=False)
    ref = by_key(reference)
    got = by_key(records)
    assert_same_metrics(got, {k: ref[k] for k in got})


def test_ray_backend_matches_if_ray_is_installed(reference_run, tmp_path):
    pytest.importorskip("ray")
    from nmpc_gym.evaluation.run import RayBackend

    _, reference = reference_run
    records = run_tasks(tasks()[:4], tmp_path / "ray.jsonl", backend=RayBackend(num_cpus=2),
                        progress=False)
    ref = by_key(reference)
    got = by_key(records)
    assert_same_metrics(got, {k: ref[k] for k in got})


def test_corrupted_line_is_reported_and_skipped(reference_run, tmp_path):
    src, _ = reference_run
    path = tmp_path / "results.jsonl"
    lines = src.read_text().splitlines()
    path.write_text("\n".join([lines[0], "not json {", lines[1], '{"no": "keys"}']) + "\n")
    messages = []
    results = ResultsFile(path)
    records = results.load(report=messages.append)
    assert len(records) == 2
    assert [i for i, _ in results.corrupted] == [2, 4]
    assert len(messages) == 1  # one warning naming both lines
    assert "line 2 (" in messages[0] and "line 4 (" in messages[0]


def test_unknown_policy_spec_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown policy 'mpc'.*known: nmpc"):
        parse_policy_spec("mpc")
    with pytest.raises(ValueError, match="takes no path"):
        parse_policy_spec("nmpc:model.zip")
    with pytest.raises(ValueError, match="needs a model path"):
        parse_policy_spec("ppo:")
    with pytest.raises(SystemExit):
        main(["--policy", "dqn", "--episodes", "1"])


def test_bad_scenario_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown scenario 'windy'.*default, disturbance_x2"):
        get_scenario("windy")
    with pytest.raises(ValueError, match="unknown scenario"):
        make_tasks(["nmpc_gym/Arm-v0"], ["windy"], ["zero"], episodes=1)
    with pytest.raises(SystemExit):
        main(["--policy", "zero", "--scenario", "windy"])


def test_scenarios_change_the_plant_not_the_controller():
    assert list(SCENARIOS)[:1] == ["default"]
    env = make_env("nmpc_gym/Arm-v0", "mismatch")
    assert env.unwrapped.params.m2 == pytest.approx(6.0)
    assert env.unwrapped.params.m1 == ArmParams().m1  # only m2 changes
    policy, _ = build_policy(parse_policy_spec("nmpc"), env, "nmpc_gym/Arm-v0")
    assert policy.params.m2 == pytest.approx(5.0)
    crane = make_env("nmpc_gym/Crane-v0", "mismatch")
    assert crane.unwrapped.params.m == pytest.approx(0.13)
    # the robot's params do not enter its kinematics: its mismatch is the friction alone
    assert "params" not in get_scenario("mismatch").make_kwargs("nmpc_gym/MobileRobot-v0")
    assert make_env("nmpc_gym/Arm-v0", "disturbance_x4").unwrapped.disturbance_scale == 4.0
    assert make_env("nmpc_gym/Arm-v0", "noise_x3").unwrapped.noise_scale == 3.0


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_mismatch_scales_every_plants_friction_by_one_and_a_half(env_id):
    """Friction is linear in its levels: the mismatch plant's friction torque is 1.5 times
    the default plant's at every velocity (and the controller's model is unchanged)."""
    nominal = make_env(env_id, "default").unwrapped.friction_params
    plant = make_env(env_id, "mismatch").unwrapped.friction_params
    for v in np.linspace(-3.0, 3.0, 25):
        vv = np.array([v, -0.5 * v])
        np.testing.assert_allclose(plant.torque(vv), 1.5 * nominal.torque(vv),
                                   rtol=1e-12, atol=1e-15)


def test_state_constraint_metric_counts_the_steps_beyond_the_limit():
    """Hand-made arm states: joint speeds beyond 7 rad/s at three known steps."""
    dq = np.array([[0.0, 1.0], [7.5, 0.0], [0.0, -9.0], [6.9, 6.9], [-7.25, 0.0]])
    states = np.hstack([np.zeros((5, 2)), dq])
    common = dict(dt=0.025, rewards=np.zeros(5), actions=np.zeros((5, 2)),
                  inputs=np.ones((5, 2)), states=states, tracking_errors=np.full((5, 2), 0.1),
                  terminated=False, truncated=True, termination=None)
    m = episode_metrics(spec=ARM_SPEC, params=ArmParams(), **common)
    c = m["constraints"]["state"]
    assert (c["name"], c["unit"]) == ("joint_speed", "rad/s")
    assert c["steps"] == 3 and c["duration_s"] == pytest.approx(3 * 0.025)
    assert c["max_excess"] == pytest.approx(2.0)  # |-9| - 7
    assert set(m["rms_error_components"]) == {"q1", "q2"}
    assert set(m["effort_rms"]) == {"tau1", "tau2"}
    assert m["rms_error"] == pytest.approx(np.hypot(0.1, 0.1))
    # a plant without a state constraint has none, whatever its states
    free = dataclasses.replace(ARM_SPEC, name="unconstrained_arm", report=ReportMetric())
    c = episode_metrics(spec=free, params=ArmParams(), **common)["constraints"]["state"]
    assert c["name"] is None and c["steps"] == 0 and c["max_excess"] == 0.0
    # the robot's constraint is on the position error (0.5 m)
    errors = np.array([[0.3, 0.4], [0.6, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    robot = episode_metrics(spec=MOBILE_ROBOT_SPEC, params=None,
                            **{**common, "states": np.zeros((5, 3)), "tracking_errors": errors})
    c = robot["constraints"]["state"]
    assert c["steps"] == 1 and c["max_excess"] == pytest.approx(0.1)


def test_baseline_and_nmpc_nf_only_where_the_plant_has_them():
    with pytest.raises(ValueError, match=r"nmpc-nf needs a neuro-fuzzy friction model .* the "
                                         r"plant 'crane' declares none \(plants declaring one: "
                                         r"\['arm'"):
        make_tasks(["nmpc_gym/Crane-v0"], ["default"], ["nmpc-nf"], 1)
    env = make_env("nmpc_gym/Arm-v0", "default")
    policy, _ = build_policy(parse_policy_spec("nmpc-nf"), env, "nmpc_gym/Arm-v0")
    assert type(policy.friction).__name__ == "TakagiSugenoFriction"
    assert parse_policy_spec("baseline").label("crane") == "flatness-pd"
    assert parse_policy_spec("baseline").label("mobile_robot") == "kanayama"


def _user_plant_module(tmp_path, monkeypatch):
    """A module outside the package that registers a tracking env under its own id."""
    name = "user_plant_for_tests"
    (tmp_path / f"{name}.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        if "user_ns/UserArm-v0" not in gym.registry:
            gym.register("user_ns/UserArm-v0", entry_point="nmpc_gym.plants.arm.env:ArmEnv",
                         max_episode_steps=400)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


def test_an_env_registered_by_an_imported_module_is_evaluated(tmp_path, monkeypatch):
    """``--import MODULE`` registers a tracking env under an id outside ``nmpc_gym/``;
    the runner takes it, also in its worker processes (which import the module too)."""
    module = _user_plant_module(tmp_path, monkeypatch)
    out = tmp_path / "user.jsonl"
    argv = ["--import", module, "--env", "user_ns/UserArm-v0", "--policy", "zero",
            "--policy", "baseline", "--episodes", "2", "--max-episode-steps", "10",
            "--out", str(out), "--no-progress"]
    with contextlib.redirect_stdout(io.StringIO()):
        records = main([*argv, "--workers", "2"])
    assert {(r["env_id"], r["agent"], r["seed"]) for r in records} == {
        ("user_ns/UserArm-v0", a, s) for a in ("zero", "baseline") for s in (0, 1)}
    assert all(r["plant"] == "arm" and r["error_unit"] == "rad" and r["steps"] == 10
               for r in records)
    # the same episodes in this process give the same metrics
    serial = main([*argv, "--workers", "0", "--out", str(tmp_path / "serial.jsonl")])
    assert_same_metrics(by_key(serial), by_key(records))
    with pytest.raises(SystemExit):  # not a tracking env
        main(["--env", "CartPole-v1", "--policy", "zero"])


def test_a_plant_registered_outside_the_package_is_evaluated(tmp_path):
    """The example user plant (a damped pendulum with its own PlantSpec and env id):
    evaluated with its plant's names and units, its own declared baseline among the
    policies."""
    if importlib.util.find_spec("examples") is None or \
            importlib.util.find_spec("examples.pendulum") is None:
        pytest.skip("examples/pendulum.py (the user-plant example) is not there")
    out = tmp_path / "pendulum.jsonl"
    argv = ["--import", "examples.pendulum", "--env", "pendulum_example/Pendulum-v0",
            "--episodes", "1", "--max-episode-steps", "30", "--workers", "0",
            "--out", str(out), "--no-progress"]
    with contextlib.redirect_stdout(io.StringIO()):
        records = main([*argv, "--policy", "nmpc", "--policy", "zero"])
    spec = gym.make("pendulum_example/Pendulum-v0").unwrapped.plant_spec
    assert {r["agent"] for r in records} == {"nmpc", "zero"}
    for r in records:
        assert r["env_id"] == "pendulum_example/Pendulum-v0" and r["plant"] == spec.name
        assert r["error_unit"] == spec.tracked.units[0]
        assert set(r["rms_error_components"]) == set(spec.tracked_names)
        assert set(r["effort_rms"]) == set(spec.input_names)
    nmpc = next(r for r in records if r["agent"] == "nmpc")
    zero = next(r for r in records if r["agent"] == "zero")
    assert nmpc["solver"] is not None and nmpc["rms_error"] < zero["rms_error"]
    with contextlib.redirect_stdout(io.StringIO()):
        baseline = main([*argv, "--policy", "baseline", "--out", str(tmp_path / "b.jsonl")])
    assert [(r["agent"], r["label"]) for r in baseline] == [("baseline", "pd-gravity")]


def test_model_for_the_wrong_env_is_a_clear_error(tiny_zoo, tmp_path):
    out = tiny_zoo.plain_run  # a crane agent, rl-baselines3-zoo run folder
    model = out / "nmpc_gym-Crane-v0.zip"
    ok = make_tasks(["nmpc_gym/Crane-v0"], ["default"], [f"ppo:{model}"], 1,
                    max_episode_steps=20)
    (record,) = run_tasks(ok, tmp_path / "ok.jsonl", progress=False)
    assert record["train_seed"] == 0 and record["steps"] <= 20
    wrong = make_tasks(["nmpc_gym/Arm-v0"], ["default"], [f"ppo:{out}"], 1)
    with pytest.raises(ValueError, match="trained on nmpc_gym/Crane-v0, not nmpc_gym/Arm-v0"):
        run_tasks(wrong, tmp_path / "wrong.jsonl", progress=False)
    # without its config the spaces are still checked
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(model, bare / "model.zip")
    env = make_env("nmpc_gym/Arm-v0", "default")
    with pytest.raises(ValueError, match="expects observations of shape"):
        build_policy(parse_policy_spec(f"ppo:{bare / 'model.zip'}"), env, "nmpc_gym/Arm-v0")
    with pytest.raises(FileNotFoundError, match="no model"):
        build_policy(parse_policy_spec(f"sac:{tmp_path / 'none.zip'}"), env,
                     "nmpc_gym/Arm-v0")


def test_iqm():
    assert iqm(np.array([0.0, 1.0, 2.0, 100.0])) == pytest.approx(1.5)
    x = np.random.default_rng(0).normal(1.0, 0.1, 200)
    assert iqm(x) == pytest.approx(np.mean(np.sort(x)[50:150]))
    json.dumps(float(iqm(x)))


def test_the_evaluation_says_where_its_results_went_and_what_it_reused(tmp_path, capsys):
    out = tmp_path / "results.jsonl"
    argv = ["--env", "mobile_robot", "--policy", "zero", "--episodes", "2",
            "--max-episode-steps", "5", "--workers", "0", "--no-progress", "--out", str(out)]
    main(argv)
    err = capsys.readouterr().err
    assert f"results: 2 episodes in {out.resolve()}" in err and "reused" not in err
    main([*argv[:5], "3", *argv[6:]])  # one more episode: the first two are reused
    err = capsys.readouterr().err
    assert f"2 of 3 episodes reused from {out}" in err and "running 1" in err
    assert f"results: 3 episodes in {out.resolve()}" in err

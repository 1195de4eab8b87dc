"""The evaluation runner ``evaluate.run``: seeded, resumable, clear errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from evaluate.metrics import iqm, stratified_bootstrap_ci
from evaluate.run import (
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
from evaluate.scenarios import SCENARIOS, get_scenario
from tests.train.test_rl import tiny_hyperparams
from train.rl import main as train_main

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
    assert "corrupted results line skipped" in capsys.readouterr().err
    assert by_key(records) == by_key(reference)
    # nothing is run twice: one valid line per task, plus the corrupted one
    lines = path.read_text().splitlines()
    assert len(lines) == len(all_tasks) + 1
    again = run_tasks(all_tasks, path, progress=False)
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
    from evaluate.run import RayBackend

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
    assert len(messages) == 2 and ":2:" in messages[0] and ":4:" in messages[1]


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
    policy, _ = build_policy(parse_policy_spec("nmpc"), env, "nmpc_gym/Arm-v0")
    assert policy.params.m2 == pytest.approx(5.0)
    crane = make_env("nmpc_gym/Crane-v0", "mismatch")
    assert crane.unwrapped.params.m == pytest.approx(0.13)
    assert make_env("nmpc_gym/Arm-v0", "disturbance_x4").unwrapped.disturbance_scale == 4.0
    assert make_env("nmpc_gym/Arm-v0", "noise_x3").unwrapped.noise_scale == 3.0


def test_model_for_the_wrong_env_is_a_clear_error(tmp_path):
    out = tmp_path / "ppo_arm"
    train_main(["--algo", "ppo", "--env", "arm", "--out", str(out), "--log-dir",
                str(tmp_path / "logs"), "--hyperparams", str(tiny_hyperparams(tmp_path, "ppo")),
                "--eval-episodes", "1", "--no-progress-bar"])
    ok = make_tasks(["nmpc_gym/Arm-v0"], ["default"], [f"ppo:{out / 'model.zip'}"], 1,
                    max_episode_steps=20)
    (record,) = run_tasks(ok, tmp_path / "ok.jsonl", progress=False)
    assert record["train_seed"] == 0 and record["steps"] <= 20
    wrong = make_tasks(["nmpc_gym/Crane-v0"], ["default"], [f"ppo:{out}"], 1)
    with pytest.raises(ValueError, match="trained on nmpc_gym/Arm-v0, not nmpc_gym/Crane-v0"):
        run_tasks(wrong, tmp_path / "wrong.jsonl", progress=False)
    # without its config the spaces are still checked
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(out / "model.zip", bare / "model.zip")
    env = make_env("nmpc_gym/Crane-v0", "default")
    with pytest.raises(ValueError, match="expects observations of shape"):
        build_policy(parse_policy_spec(f"ppo:{bare / 'model.zip'}"), env, "nmpc_gym/Crane-v0")
    with pytest.raises(FileNotFoundError, match="no model"):
        build_policy(parse_policy_spec(f"sac:{tmp_path / 'none.zip'}"), env,
                     "nmpc_gym/Crane-v0")


def test_bootstrap_interval_and_iqm():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 0.1, 200)
    est, lo, hi = stratified_bootstrap_ci([x], iqm, reps=500)
    assert lo < est < hi and hi - lo < 0.05
    assert iqm(np.array([0.0, 1.0, 2.0, 100.0])) == pytest.approx(1.5)
    assert stratified_bootstrap_ci([np.ones(5)], iqm) == (1.0, 1.0, 1.0)
    # strata: each keeps its size in every resample
    est, lo, hi = stratified_bootstrap_ci([np.zeros(10), np.ones(10)], np.mean, reps=300)
    assert est == lo == hi == 0.5
    json.dumps([est, lo, hi])

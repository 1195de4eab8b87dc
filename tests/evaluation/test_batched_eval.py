"""Batched evaluation: the episodes of one (env, scenario, policy, cut) group run together
in one native vector env with one batched predict per step, and their records are the
single-episode records (wall and solve times aside)."""

import json

import gymnasium as gym
import numpy as np
import pytest

from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.registry import ZeroPolicy
from nmpc_gym.evaluation.episodes import (
    execute_task,
    execute_tasks,
    make_env,
    make_vector_env,
    run_episode,
    run_episodes,
    supports_batches,
)
from nmpc_gym.evaluation.records import TIMING_FIELDS, ResultsFile, record_key
from nmpc_gym.evaluation.run import make_tasks, run_tasks
from nmpc_gym.jobs import LocalBackend, SerialBackend, group_tasks, run_batched

ROBOT = "nmpc_gym/MobileRobot-v0"
CUT = 60  # samples per episode: short episodes, the same code


def same(a, b):
    """Records equal but for the fields that measure the machine's speed."""
    strip = [{k: v for k, v in r.items() if k not in TIMING_FIELDS} for r in (a, b)]
    return json.dumps(strip[0], sort_keys=True) == json.dumps(strip[1], sort_keys=True)


class BatchZero(ZeroPolicy):
    """Zero actions, declared batch-equivalent (they are, row by row)."""

    batch_equivalent = True


def test_which_policies_batch():
    env = gym.make(ROBOT)
    assert supports_batches(NMPCPolicy.for_env(env))
    assert not supports_batches(ZeroPolicy(2))
    assert supports_batches(BatchZero(2))


def test_rows_that_end_early_stop_counting_and_match_single_episodes():
    """With zero actions the robot loses its reference after a seed-dependent number of
    steps: rows end at different steps, each row's metrics are its single episode's."""
    seeds = [0, 1, 2, 3]
    venv = gym.make_vec(ROBOT, num_envs=len(seeds), vectorization_mode="vector_entry_point",
                        max_episode_steps=600)
    policy = BatchZero(venv.single_action_space.shape[0])
    batched = run_episodes(venv, policy, seeds)
    env = gym.make(ROBOT, max_episode_steps=600)
    single = [run_episode(env, policy, s) for s in seeds]
    steps = [m["env_steps"] for m in single]
    assert len(set(steps)) > 1 and all(m["terminated"] for m in single)  # the premise
    for a, b in zip(single, batched):
        assert same(a, b)


def test_run_episodes_checks_its_seeds():
    venv = gym.make_vec(ROBOT, num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="one seed per sub-env"):
        run_episodes(venv, BatchZero(2), [1, 2, 3])


def test_execute_tasks_gives_the_single_episode_records():
    tasks = make_tasks([ROBOT], ["default"], ["nmpc"], 3, seed=5, max_episode_steps=CUT)
    batched = execute_tasks(tasks)
    for task, record in zip(tasks, batched):
        assert record["seed"] == task.seed
        assert same(execute_task(task), record)


def test_execute_tasks_runs_a_policy_without_batches_one_episode_at_a_time():
    tasks = make_tasks([ROBOT], ["default"], ["zero"], 2, seed=3, max_episode_steps=CUT)
    for task, record in zip(tasks, execute_tasks(tasks)):
        assert same(execute_task(task), record)


def test_execute_tasks_refuses_mixed_groups_and_repeated_seeds():
    a = make_tasks([ROBOT], ["default"], ["nmpc", "zero"], 1, max_episode_steps=CUT)
    with pytest.raises(ValueError, match="differ only in their seeds"):
        execute_tasks(a)
    t = make_tasks([ROBOT], ["default"], ["nmpc"], 1, max_episode_steps=CUT)
    with pytest.raises(ValueError, match="seed more than once"):
        execute_tasks([t[0], t[0]])


def test_make_vector_env_is_the_task_env_times_n():
    single = make_env(ROBOT, "default", CUT)
    venv = make_vector_env(ROBOT, "default", 3, CUT)
    assert venv.num_envs == 3 and venv.max_episode_steps == single.spec.max_episode_steps
    obs, _ = venv.reset(seed=[7, 8, 9])
    np.testing.assert_array_equal(obs[1], single.reset(seed=8)[0])


def test_run_tasks_batched_equals_one_at_a_time_and_resumes(tmp_path):
    tasks = make_tasks([ROBOT], ["default"], ["nmpc", "zero"], 3, seed=0,
                       max_episode_steps=CUT)
    one = run_tasks(tasks, tmp_path / "one.jsonl", SerialBackend(), progress=False,
                    batch_envs=1)
    # resume: one NMPC episode is in the file already, the others run batched
    done = [t for t in tasks if t.policy == "nmpc"][:1]
    path = tmp_path / "batched.jsonl"
    run_tasks(done, path, SerialBackend(), progress=False, batch_envs=1)
    first = ResultsFile(path).load()
    batched = run_tasks(tasks, path, SerialBackend(), progress=False, batch_envs=8)
    records = ResultsFile(path).load()
    assert len(records) == len(tasks)  # the finished one was not run again
    assert records[0] == first[0]
    by_key = {record_key(r): r for r in batched}
    for r in one:
        assert same(r, by_key[record_key(r)])


def test_run_tasks_checks_batch_envs(tmp_path):
    with pytest.raises(ValueError, match="batch_envs"):
        run_tasks([], tmp_path / "r.jsonl", SerialBackend(), progress=False, batch_envs=0)


def test_process_pool_runs_batched_groups(tmp_path):
    tasks = make_tasks([ROBOT], ["default"], ["nmpc"], 4, seed=2, max_episode_steps=CUT)
    pooled = run_tasks(tasks, tmp_path / "pool.jsonl", LocalBackend(2), progress=False,
                       batch_envs=4)
    for task, record in zip(tasks, pooled):
        assert same(execute_task(task), record)


def test_group_tasks():
    keys = ["a", None, "a", "b", "a", "a", None, "b"]
    assert group_tasks(keys, 16) == [[0, 2, 4, 5], [1], [3, 7], [6]]
    assert group_tasks(keys, 3) == [[0, 2], [4, 5], [1], [3, 7], [6]]
    # at least min(min_groups, tasks // 2) groups of a key, none of one task for it
    assert group_tasks(keys, 16, min_groups=2) == [[0, 2], [4, 5], [1], [3, 7], [6]]
    groups = group_tasks(["k"] * 10, 4, min_groups=5)
    assert sorted(i for g in groups for i in g) == list(range(10))
    assert len(groups) == 5 and all(len(g) == 2 for g in groups)
    with pytest.raises(ValueError, match="max_size"):
        group_tasks(keys, 0)


def _twice(xs):
    if 13 in xs:
        raise RuntimeError("unlucky")
    return [2 * x for x in xs]


def test_run_batched_yields_per_task_and_fails_a_whole_group():
    tasks = [1, 2, 13, 4, 5]
    out = dict(run_batched(SerialBackend(), _twice, tasks, [[0, 1], [2, 3], [4]],
                           on_error=lambda e, i: f"failed: {e}"))
    assert out == {0: 2, 1: 4, 2: "failed: unlucky", 3: "failed: unlucky", 4: 10}
    with pytest.raises(ValueError, match="exactly once"):
        list(run_batched(SerialBackend(), _twice, tasks, [[0, 1], [1, 2, 3, 4]]))
    with pytest.raises(RuntimeError, match="unlucky"):
        list(run_batched(SerialBackend(), _twice, tasks, [[0, 1, 2, 3, 4]]))


def test_batch_envs_option_of_evaluate_and_robustness():
    from nmpc_gym.evaluation import robustness
    from nmpc_gym.evaluation.run import DEFAULT_BATCH_ENVS, parse_args

    assert parse_args(["--policy", "nmpc"]).batch_envs == DEFAULT_BATCH_ENVS
    assert parse_args(["--policy", "nmpc", "--batch-envs", "4"]).batch_envs == 4
    assert robustness.parse_args(["--batch-envs", "1"]).batch_envs == 1
    for parse in (lambda a: parse_args(["--policy", "nmpc", *a]), robustness.parse_args):
        with pytest.raises(SystemExit) as exc:
            parse(["--batch-envs", "0"])
        assert exc.value.code == 2

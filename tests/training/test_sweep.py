"""The sweep that trains the shipped agents (``nmpc-gym train-sweep``): its plan, its
resume / skip logic and its two backends, on tiny budgets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="nmpc_gym.training.rl needs the rl extra")

from nmpc_gym.agents import zoo_layout  # noqa: E402
from nmpc_gym.training import sweep  # noqa: E402
from nmpc_gym.training.sweep import Job  # noqa: E402
from tests.training.test_rl import _interrupt_after_first_checkpoint, tiny_hyperparams_dir  # noqa: E402

ARM = "nmpc_gym/Arm-v0"


def _evaluations(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(folder / "evaluations.npz") as data:
        return data["timesteps"].copy(), data["results"].copy()


def test_the_plan_is_in_priority_order():
    plan = sweep.shipped_plan()
    assert len(plan) == 42 and len(set(plan)) == 42
    envs = list(sweep.ENV_IDS)
    head = [(j.agent, j.env_id, j.seed) for j in plan[:14]]
    assert head == ([("ppo", e, 0) for e in envs] + [("ppo-residual", e, 0) for e in envs]
                    + [("sac", e, 0) for e in envs] + [("td3", e, 0) for e in envs]
                    + [("ppo-stack", e, 0) for e in envs[:2]])  # not the robot
    assert [j.seed for j in plan] == [0] * 14 + [1] * 14 + [2] * 14
    assert [(j.agent, j.env_id) for j in plan[14:28]] == [(j.agent, j.env_id) for j in plan[:14]]
    budgets = {j.algo: sweep._budget(j, sweep.HYPERPARAMS_DIR) for j in plan}
    assert budgets["ppo"] == 1_000_000 and budgets["sac"] >= 200_000 \
        and budgets["td3"] >= 200_000
    only = sweep.filter_plan(plan, algos=["sac"], envs=[ARM], seeds=[1, 2], variants=[""])
    assert [(j.agent, j.env_id, j.seed) for j in only] == [("sac", ARM, 1), ("sac", ARM, 2)]
    # the set without the frame-stacked agents fits about 4 hours on 2 workers (estimated
    # from slow-side speeds); the frame-stacked PPO runs add about 1.3 h
    base = [j for j in plan if j.variant != "stack"]
    total = sweep.plan_wall_s([sweep.estimate_s(j, "/nonexistent") for j in base], 2)
    assert 2 * 3600 < total < 5 * 3600
    full = sweep.plan_wall_s([sweep.estimate_s(j, "/nonexistent") for j in plan], 2)
    assert total < full < total + 1.5 * 3600


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, capsys):
    assert sweep.main(["--dry-run", "-f", str(tmp_path), "--env", "crane"]) == []
    out = capsys.readouterr().out
    assert "sweep of 15 runs" in out and "estimated wall time" in out
    assert out.count("nmpc_gym/Crane-v0") == 15 and "new" in out
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("bad, message", [
    (["--workers", "0"], "must be an integer >= 1"),
    (["--seeds", "-1"], "must be an integer >= 0"),
    (["--seeds", "7"], "the shipped set has seeds"),
    (["--env", "Nope-v0"], "unknown env"),
    (["--variant", "odd"], "unknown variant"),
    (["--backend", "slurm"], "invalid choice"),
    (["-n", "0"], "must be an integer >= 1"),
])
def test_sweep_arguments_are_checked(capsys, bad, message):
    with pytest.raises(SystemExit) as err:
        sweep.main(["--dry-run", *bad])
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_sweep_trains_resumes_and_then_skips(tmp_path, monkeypatch, capsys):
    from nmpc_gym.training.rl import main as train_main

    root, hp = tmp_path / "zoo", tiny_hyperparams_dir(tmp_path)
    td3 = Job("td3", "", ARM, 0)
    # an interrupted TD3 run: its partial folder holds the checkpoint at 100 steps
    with monkeypatch.context() as m:
        _interrupt_after_first_checkpoint(m)
        with pytest.raises(BaseException, match="rl_model_100_steps"):
            train_main([*sweep.job_argv(td3, root, hp, 1), "--checkpoint-freq", "100"])
    assert sweep.job_status(td3, root) == ("resume", 100)
    assert sweep.job_status(Job("ppo", "", ARM, 0), root) == ("new", 0)
    argv = ["-f", str(root), "--algo", "ppo", "--algo", "td3", "--env", "arm", "--seeds", "0",
            "--variant", "plain", "--hyperparams-dir", str(hp), "--eval-episodes", "1",
            "--workers", "2"]
    results = sweep.main(argv)
    assert [r["status"] for r in results] == ["done", "done"]
    out = capsys.readouterr().out
    assert "resumes at 100 steps" in out and "2 trained, 0 skipped, 0 failed" in out
    for job in (Job("ppo", "", ARM, 0), td3):
        assert sweep.job_status(job, root)[0] == "complete"
        assert zoo_layout.is_complete(job.folder(root), ARM)
    record = json.loads((td3.folder(root) / "config.json").read_text())
    assert record["resumed_from"].endswith("rl_model_100_steps.zip")
    assert record["num_timesteps_done"] == 200 and record["threads"] == 1
    # the second time everything is complete: nothing runs
    assert sweep.main(argv) == []
    assert "(0 to train, 2 complete)" in capsys.readouterr().out
    # a job in a pool worker gives the same run as in this process
    other = tmp_path / "here"
    train_main(sweep.job_argv(Job("ppo", "", ARM, 0), other, hp, 1))
    a, b = _evaluations(Job("ppo", "", ARM, 0).folder(root)), \
        _evaluations(Job("ppo", "", ARM, 0).folder(other))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_estimates_use_the_complete_runs(tmp_path):
    job = Job("ppo", "", ARM, 0)
    folder = job.folder(tmp_path)
    fresh = sweep.estimate_s(Job("ppo", "", ARM, 1), tmp_path)
    files = zoo_layout.run_files(folder, ARM)
    files["params"].mkdir(parents=True)
    files["model"].write_bytes(b"x")
    files["config_yml"].write_text("normalize: false\n")
    files["args_yml"].write_text("env_kwargs: {}\n")
    files["config_json"].write_text(json.dumps({"complete": True, "seed": 0,
                                                "num_timesteps_done": 1_000_000,
                                                "wall_time_s": 500.0}))
    assert sweep.estimate_s(job, tmp_path) == 0.0
    assert sweep.estimate_s(Job("ppo", "", ARM, 1), tmp_path) == pytest.approx(500.0)
    assert fresh > 500.0
    assert sweep.plan_wall_s([3.0, 1.0, 1.0, 1.0], 2) == 3.0
    assert sweep.plan_wall_s([1.0, 1.0, 1.0], 1) == 3.0


@pytest.mark.slow
def test_local_and_ray_backends_give_the_same_run(tmp_path):
    pytest.importorskip("ray")
    hp = tiny_hyperparams_dir(tmp_path)
    job = Job("sac", "", ARM, 2)
    runs = {}
    for backend in ("local", "ray"):
        root = tmp_path / backend
        (result,) = sweep.run_jobs([job], root, backend, 1, hp, 1)
        assert result["status"] == "done", result.get("error")
        runs[backend] = _evaluations(job.folder(root))
    np.testing.assert_array_equal(runs["local"][0], runs["ray"][0])
    np.testing.assert_array_equal(runs["local"][1], runs["ray"][1])


_POOL_SCRIPT = """
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from nmpc_gym.jobs import init_worker
if __name__ == "__main__":
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                               initializer=init_worker, initargs=(os.getpid(),))
    print(pool.submit(os.getpid).result(), flush=True)
    pool.submit(time.sleep, 120)
    time.sleep(120)
"""


def test_a_killed_sweep_leaves_no_worker_training(tmp_path):
    """The local pool's workers end with the sweep's process (a killed sweep must not
    leave training runs going on beside the next one)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    script = tmp_path / "pool.py"
    script.write_text(_POOL_SCRIPT)
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
    try:
        worker = int(proc.stdout.readline())
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            os.kill(worker, signal.SIGKILL)
            raise AssertionError("the pool worker outlived the sweep's process")
    finally:
        if proc.poll() is None:
            proc.kill()

"""Output and episode errors are messages, not tracebacks: a full disk, ``--out`` that
is not a file, a leaderboard folder that cannot be written (found before any episode),
a damaged numba cache, a failing or hanging episode (named; the others kept)."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import nmpc_gym.evaluation.leaderboard as leaderboard
import nmpc_gym.evaluation.records as records_module
import nmpc_gym.evaluation.run as run_module
from nmpc_gym.evaluation.records import ResultsFile, ResultsWriteError, record_key
from nmpc_gym.evaluation.run import EpisodeFailedError, make_tasks, run_tasks

ROOT = Path(__file__).parents[2]
ROBOT = "nmpc_gym/MobileRobot-v0"
TINY = ["--env", "mobile_robot", "--episodes", "2", "--max-episode-steps", "5",
        "--no-progress", "--workers", "0"]


def robot_tasks(policy: str = "zero", episodes: int = 3):
    return make_tasks([ROBOT], ["default"], [policy], episodes=episodes, seed=0,
                      max_episode_steps=5)


def _no_episode(*args, **kwargs):
    raise AssertionError("an episode ran")


# ---------------------------------------------------------------------- a full disk
class _FullDisk:
    """A file object that writes half of what it is given, then fails with ENOSPC."""

    def __init__(self, real):
        self.real = real

    def __getattr__(self, name):
        return getattr(self.real, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.real.close()

    def write(self, data):
        self.real.write(bytes(data[:len(data) // 2]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_is_a_message_and_leaves_no_partial_line(tmp_path, monkeypatch):
    path = tmp_path / "results.jsonl"
    tasks = robot_tasks()
    run_tasks(tasks[:1], path, progress=False)
    before = path.read_bytes()
    real_open = open

    def full_open(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        return _FullDisk(f) if "a" in mode else f

    monkeypatch.setattr(records_module, "open", full_open, raising=False)
    with pytest.raises(ResultsWriteError, match="No space left on device.*ENOSPC") as info:
        run_tasks(tasks, path, progress=False)
    assert str(path) in str(info.value) and "run the same command again" in str(info.value)
    assert path.read_bytes() == before  # the half-written line was taken back
    monkeypatch.undo()
    got = run_tasks(tasks, path, progress=False)  # resumes
    assert {record_key(r) for r in got} == {t.key for t in tasks}
    assert len(path.read_text().splitlines()) == 3


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_dev_full_as_the_results_file_is_refused_before_running(monkeypatch):
    monkeypatch.setattr(run_module, "execute_task", _no_episode)
    with pytest.raises(SystemExit, match="/dev/full is not a regular file"):
        run_module.main(["--policy", "zero", *TINY, "--out", "/dev/full"])


# ---------------------------------------------------------------------- --out
def test_out_a_directory_or_a_device_is_refused_before_any_episode(tmp_path, monkeypatch):
    monkeypatch.setattr(run_module, "execute_task", _no_episode)
    with pytest.raises(SystemExit, match=f"{tmp_path} is a directory: give a file name"):
        run_module.main(["--policy", "zero", *TINY, "--out", str(tmp_path)])
    assert list(tmp_path.iterdir()) == []  # no lock file left either
    if Path("/dev/null").exists():
        with pytest.raises(SystemExit, match="/dev/null is not a regular file"):
            run_module.main(["--policy", "zero", *TINY, "--out", "/dev/null"])
    afile = tmp_path / "file"
    afile.write_text("")
    with pytest.raises(SystemExit, match="cannot be made: .*file is not a folder"):
        run_module.main(["--policy", "zero", *TINY, "--out", str(afile / "r.jsonl")])


@pytest.mark.parametrize("where", ["a file", "under a file", "read-only"])
def test_a_leaderboard_folder_that_cannot_be_written_fails_before_any_episode(
        tmp_path, monkeypatch, where):
    monkeypatch.setattr(leaderboard, "run_tasks", _no_episode)
    monkeypatch.setattr(run_module, "execute_task", _no_episode)
    out = tmp_path / "board"
    if where == "a file":
        out.write_text("")
    elif where == "under a file":
        (tmp_path / "x").write_text("")
        out = tmp_path / "x" / "board"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes to read-only folders")
        out.mkdir()
        out.chmod(0o555)
    with pytest.raises(SystemExit, match=f"output folder \\(--out\\) {out} is not"):
        leaderboard.main(["--quick", "--policy", "zero", "--env", "mobile_robot",
                          "--episodes", "1", "--out", str(out), "--results",
                          str(tmp_path / "r.jsonl"), "--no-progress", "--workers", "0"])


# ---------------------------------------------------------------------- a damaged cache
_KERNEL = '''
import numba

@numba.njit(cache=True)
def twice(x):
    return 2.0 * x
'''


def test_a_damaged_numba_cache_is_reported_and_recompiled(tmp_path):
    (tmp_path / "damaged_kernel.py").write_text(_KERNEL)
    script = textwrap.dedent("""
        import sys
        sys.path.insert(0, sys.argv[1])
        from damaged_kernel import twice
        from nmpc_gym._numba import bind
        print(bind(twice, 1.5)(1.5))
    """)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def run():
        return subprocess.run([sys.executable, "-c", script, str(tmp_path)], env=env,
                              capture_output=True, text=True, cwd=ROOT, timeout=120)

    first = run()
    assert first.returncode == 0 and first.stdout.strip() == "3.0", first.stderr
    data = [p for p in (tmp_path / "cache").rglob("*.nbc")]
    assert data
    for p in data:
        p.write_bytes(b"\x80\x04 not a pickle")
    damaged = run()
    assert damaged.returncode == 0, damaged.stderr
    assert damaged.stdout.strip() == "3.0"
    assert "could not be loaded (UnpicklingError" in damaged.stderr
    assert str(tmp_path / "cache") in damaged.stderr and "recompiling" in damaged.stderr
    again = run()  # the fresh entry is written: loaded quietly
    assert again.returncode == 0 and again.stdout.strip() == "3.0"
    assert "could not be loaded" not in again.stderr


# ---------------------------------------------------------------------- failing episodes
_POLICY = '''
import time
import numpy as np

class Policy:
    """Action 0; raises on episode seed 1, hangs on seed 2."""
    def __init__(self, env):
        self.shape = env.action_space.shape
        self.episode = None
    def seed(self, seed):
        self.episode = seed
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        if self.episode == 1:
            raise RuntimeError("the policy broke")
        if self.episode == 2:
            try:
                time.sleep(60)
            except Exception:  # a policy that swallows errors cannot swallow the timeout
                pass
        return np.zeros(self.shape, np.float32), state

def make(env):
    return Policy(env)
'''


@pytest.fixture
def flaky(tmp_path, monkeypatch) -> str:
    (tmp_path / "flaky_policy.py").write_text(_POLICY)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "flaky_policy:make"


def test_a_failing_episode_is_named_and_the_others_are_kept(tmp_path, flaky):
    path = tmp_path / "results.jsonl"
    tasks = make_tasks([ROBOT], ["default"], [flaky], episodes=4, seed=0, max_episode_steps=5)
    messages: list[str] = []
    start = time.monotonic()
    with pytest.raises(EpisodeFailedError) as info:
        run_tasks([t for t in tasks if t.seed != 2] + [tasks[2]], path, progress=False,
                  report=messages.append, episode_timeout=1.0)
    assert time.monotonic() - start < 30
    text = str(info.value)
    assert "2 of 4 episodes failed" in text and "the 2 others finished" in text
    assert (f"{ROBOT} scenario default policy {flaky} seed 1: RuntimeError: the policy broke"
            in text)
    assert f"policy {flaky} seed 2: TaskTimeoutError: timed out after 1 s" in text
    assert [t.seed for t, _ in info.value.failures] == [1, 2]
    assert sum("episode failed" in m for m in messages) == 2
    kept = [json.loads(line) for line in path.read_text().splitlines()]
    assert sorted(r["seed"] for r in kept) == [0, 3]
    assert len(ResultsFile(path).load()) == 2


def test_episode_timeout_on_the_command_line(tmp_path, flaky):
    out = tmp_path / "r.jsonl"
    with pytest.raises(SystemExit, match="1 of 3 episodes failed.*seed 2: TaskTimeoutError"):
        run_module.main(["--policy", flaky, "--policy", "zero", "--policy", "random",
                         "--env", "mobile_robot", "--episodes", "1", "--seed", "2",
                         "--max-episode-steps", "5", "--no-progress", "--workers", "0",
                         "--episode-timeout", "0.5", "--out", str(out)])
    assert len(out.read_text().splitlines()) == 2
    for bad in ("0", "-1", "nan", "x"):
        with pytest.raises(SystemExit) as info:
            run_module.parse_args(["--policy", "zero", "--episode-timeout", bad])
        assert info.value.code == 2
    assert leaderboard.parse_args(["--episode-timeout", "5"]).episode_timeout == 5.0

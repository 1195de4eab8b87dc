"""The process plumbing (:mod:`nmpc_gym.jobs`): the one lock, atomic writes, versions and
the backends' indexed results."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from nmpc_gym import jobs

ROOT = Path(__file__).resolve().parents[1]


def test_the_lock_through_a_symlink_is_the_same_lock(tmp_path):
    target = tmp_path / "results.jsonl"
    target.write_text("")
    link = tmp_path / "link.jsonl"
    link.symlink_to(target)
    assert jobs.RunLock(link).path == jobs.RunLock(target).path
    with jobs.RunLock(target) as held:
        holder = held.holder()
        assert holder["pid"] == str(os.getpid()) and holder["host"] == platform.node()
        assert "T" in holder["since"]  # an ISO time
        with pytest.raises(jobs.LockedError, match=f"pid {os.getpid()}") as info:
            jobs.RunLock(link).acquire()
        assert info.value.holder["pid"] == str(os.getpid())
        with held:  # reentrant for its holder
            pass
        assert held.held
    assert not held.path.exists()  # removed on release
    with jobs.RunLock(link):  # free again
        pass


def test_a_lock_left_by_a_killed_process_is_taken_over(tmp_path):
    target = tmp_path / "run"
    script = ("import sys, time; from nmpc_gym.jobs import RunLock; "
              "lock = RunLock(sys.argv[1], hidden=True).acquire(); print('held', flush=True); "
              "time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert proc.stdout.readline().strip() == "held"
        lock = jobs.RunLock(target, hidden=True)
        assert lock.path.name == ".run.lock"
        with pytest.raises(jobs.LockedError, match=f"pid {proc.pid}"):
            lock.acquire()
    finally:
        proc.kill()
        proc.wait()
    assert lock.path.is_file()  # left behind by the killed holder: stale
    with lock:
        assert lock.holder()["pid"] == str(os.getpid())


def test_atomic_writes_leave_no_partial_file_on_a_failure(tmp_path, monkeypatch):
    path = tmp_path / "record.json"
    jobs.atomic_write_text(path, "old")

    def broken_fsync(fd: int) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        jobs.atomic_write_text(path, "new, half written")
    monkeypatch.undo()
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]
    with pytest.raises(RuntimeError), jobs.atomic_path(tmp_path / "model.zip") as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]
    jobs.atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_versions_are_the_installed_distributions():
    from importlib.metadata import version

    import numpy as np

    import nmpc_gym

    found = jobs.versions()
    assert found["nmpc_gym"] == nmpc_gym.__version__
    assert found["python"] == platform.python_version()
    assert found["numpy"] == np.__version__ == version("numpy")
    for name in ("torch", "stable_baselines3", "rl_zoo3"):
        try:
            assert found[name] == version(name)
        except Exception:  # noqa: BLE001 - not installed here: not reported either
            assert name not in found


def _half(x: int) -> int:
    if x == 3:
        raise ZeroDivisionError("three")
    return x // 2


def test_backends_yield_indexed_results_and_report_failures():
    serial = jobs.make_backend("local", 0)
    assert isinstance(serial, jobs.SerialBackend)
    got = dict(serial.run_indexed(_half, [4, 3, 8],
                                  on_error=lambda exc, i: f"failed {i}: {exc}"))
    assert got == {0: 2, 1: "failed 1: three", 2: 4}
    with pytest.raises(ZeroDivisionError):
        list(serial.run(_half, [4, 3]))
    pool = jobs.make_backend("local", 1, fresh_process=True)
    assert isinstance(pool, jobs.LocalBackend)
    got = dict(pool.run_indexed(_half, [4, 3], on_error=lambda exc, i: type(exc).__name__))
    assert got == {0: 2, 1: "ZeroDivisionError"}
    with pytest.raises(ValueError, match="workers"):
        jobs.make_backend("local", -1)
    with pytest.raises(ValueError, match="unknown backend"):
        jobs.make_backend("slurm", 1)


# ---------------------------------------------------------------------- timeouts
def _nap(seconds: float) -> float:
    import time

    time.sleep(seconds)
    return seconds


def _stubborn(seconds: float) -> float:
    """Sleeps ``seconds``, swallowing every interruption (the timer's included): only a
    kill stops it."""
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            time.sleep(0.05)
        except BaseException:  # noqa: BLE001, S110 - the point of the test
            pass
    return seconds


def test_a_task_past_its_timeout_fails_and_the_others_run():
    import time

    start = time.monotonic()
    serial = jobs.SerialBackend()
    got = dict(serial.run_indexed(_nap, [0.0, 30.0, 0.01], timeout=0.5,
                                  on_error=lambda exc, i: (type(exc).__name__, str(exc))))
    assert got == {0: 0.0, 1: ("TaskTimeoutError", "timed out after 0.5 s"), 2: 0.01}
    assert time.monotonic() - start < 5
    with pytest.raises(jobs.TaskTimeoutError, match="timed out after 0.2 s"):
        jobs.call_with_timeout(_nap, 5.0, 0.2)
    pool = jobs.LocalBackend(2)
    got = dict(pool.run_indexed(_nap, [0.0, 30.0, 0.01], timeout=1.0,
                                on_error=lambda exc, i: type(exc).__name__))
    assert got == {0: 0.0, 1: "TaskTimeoutError", 2: 0.01}
    assert time.monotonic() - start < 20


def test_a_task_that_ignores_its_timeout_is_killed_with_its_worker():
    pool = jobs.LocalBackend(1, kill_grace=1.0)
    got = dict(pool.run_indexed(_stubborn, [0.0, 60.0, 0.01], timeout=0.5,
                                on_error=lambda exc, i: str(exc)))
    assert got[0] == 0.0 and got[2] == 0.01
    assert "did not stop" in got[1] and "killed" in got[1]


def test_timeouts_are_checked():
    import threading

    for bad in (0, -1.0, float("nan"), float("inf"), True, "3"):
        with pytest.raises(ValueError, match="timeout must be"):
            list(jobs.SerialBackend().run_indexed(_nap, [0.0], timeout=bad))
    errors = []
    thread = threading.Thread(target=lambda: errors.append(
        pytest.raises(ValueError, jobs.call_with_timeout, _nap, 0.0, 1.0)))
    thread.start()
    thread.join()
    assert "main thread" in str(errors[0].value)


def test_writable_dir_check(tmp_path):
    jobs.check_writable_dir(tmp_path / "new" / "out")
    assert (tmp_path / "new" / "out").is_dir()
    assert list((tmp_path / "new" / "out").iterdir()) == []  # the probe is removed
    afile = tmp_path / "file"
    afile.write_text("x")
    with pytest.raises(ValueError, match="is not a folder"):
        jobs.check_writable_dir(afile)
    with pytest.raises(ValueError, match="is not writable"):
        jobs.check_writable_dir(afile / "sub")

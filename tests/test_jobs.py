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

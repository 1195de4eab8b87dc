"""``nmpc_gym.evaluation.run`` and ``nmpc_gym.evaluation.leaderboard`` under misuse: bad
options, two runs on one results file, a corrupted results file, and a run killed with SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import nmpc_gym.evaluation.leaderboard as leaderboard
import nmpc_gym.evaluation.run as run_module
from nmpc_gym.cli import HelpFormatter
from nmpc_gym.evaluation.records import ResultsFile, ResultsLockedError
from nmpc_gym.evaluation.run import SerialBackend, make_tasks, run_tasks
from nmpc_gym.jobs import make_backend

ROOT = Path(__file__).parents[2]


def tiny_tasks(episodes: int = 3):
    return make_tasks(["nmpc_gym/Arm-v0"], ["default"], ["zero"], episodes=episodes, seed=0,
                      max_episode_steps=5)


def _no_episode(*args, **kwargs):
    raise AssertionError("an episode ran")


# ---------------------------------------------------------------------- command lines
@pytest.mark.parametrize("argv, expected", [
    (["--episodes", "0"], "--episodes: must be an integer >= 1, got 0"),
    (["--episodes", "-3"], "--episodes: must be an integer >= 1, got -3"),
    (["--episodes", "ten"], "--episodes: must be an integer >= 1, got 'ten'"),
    (["--workers", "-1"], "--workers: must be an integer >= 0, got -1"),
    (["--seed", "-1"], "--seed: must be an integer >= 0, got -1"),
    (["--max-episode-steps", "0"], "--max-episode-steps: must be an integer >= 1, got 0"),
])
def test_run_rejects_bad_values_before_any_episode(argv, expected, capsys, monkeypatch):
    monkeypatch.setattr(run_module, "run_tasks", _no_episode)
    with pytest.raises(SystemExit) as info:
        run_module.main(["--policy", "zero", "--env", "arm", *argv])
    assert info.value.code == 2
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize("argv, expected", [
    (["--bootstrap-reps", "-5"], "--bootstrap-reps: must be an integer >= 10, got -5"),
    (["--bootstrap-reps", "0"], "--bootstrap-reps: must be an integer >= 10, got 0"),
    (["--episodes", "0"], "--episodes: must be an integer >= 1, got 0"),
    (["--workers", "-1"], "--workers: must be an integer >= 0, got -1"),
    (["--quick", "--episodes", "0"], "--episodes: must be an integer >= 1, got 0"),
])
def test_leaderboard_rejects_bad_values_before_any_episode(argv, expected, capsys,
                                                           monkeypatch):
    monkeypatch.setattr(leaderboard, "run_tasks", _no_episode)
    with pytest.raises(SystemExit) as info:
        leaderboard.main(argv)
    assert info.value.code == 2
    assert expected in capsys.readouterr().err


def test_leaderboard_defaults_are_explicit():
    a = leaderboard.parse_args([])
    assert (a.episodes, a.bootstrap_reps) == (16, 2000)
    assert a.out == Path("reports") and a.results == Path("runs/leaderboard.jsonl")
    assert a.scenario == list(leaderboard.SCENARIOS)
    q = leaderboard.parse_args(["--quick"])
    assert (q.episodes, q.bootstrap_reps, q.scenario) == (2, 500, ["default", "mismatch"])
    assert q.results == Path("out/leaderboard_quick/leaderboard.jsonl")
    given = leaderboard.parse_args(["--quick", "--episodes", "1", "--bootstrap-reps", "10",
                                    "--out", "x"])
    assert (given.episodes, given.bootstrap_reps) == (1, 10)
    assert given.results == Path("x/leaderboard.jsonl")


@pytest.mark.parametrize("build", [run_module.build_parser, leaderboard.build_parser])
def test_every_option_has_help_and_shows_its_default(build):
    parser = build()
    formatter = HelpFormatter("prog")
    for action in parser._actions:
        if not action.option_strings or action.dest == "help":
            continue
        text = formatter._get_help_string(action) % {"default": action.default}
        assert text.strip(), action.option_strings
        if action.default not in (None, []) and action.nargs != 0:
            assert f"(default: {action.default})" in text, (action.option_strings, text)
        elif action.nargs != 0 and action.dest not in ("env", "imports", "policy"):
            assert "default" in text.lower(), (action.option_strings, text)


def test_backend_rejects_a_negative_worker_count():
    with pytest.raises(ValueError, match="workers must be an int >= 0"):
        make_backend("local", -1)
    assert isinstance(make_backend("local", 0), SerialBackend)


# ---------------------------------------------------------------------- one file, one run
def test_a_second_run_on_a_locked_file_fails_and_names_the_holder(tmp_path):
    path = tmp_path / "results.jsonl"
    holder = ResultsFile(path)
    with holder.locked():
        assert holder.lock_path.read_text().split()[0] == str(os.getpid())
        with pytest.raises(ResultsLockedError) as info:
            run_tasks(tiny_tasks(), path, progress=False)
        assert str(path) in str(info.value) and f"pid {os.getpid()}" in str(info.value)
        with holder.locked():  # reentrant for its holder
            pass
    assert not path.exists()  # nothing ran
    assert not holder.lock_path.exists()  # removed on release
    assert len(run_tasks(tiny_tasks(), path, progress=False)) == 3


class _GatedBackend:
    """Runs the tasks in this process after ``gate`` opens."""

    def __init__(self, gate: threading.Event, started: threading.Event) -> None:
        self.gate, self.started = gate, started

    def run(self, fn, tasks):
        self.started.set()
        assert self.gate.wait(60)
        for t in tasks:
            yield fn(t)


def test_two_concurrent_runs_do_not_duplicate_episodes(tmp_path):
    path = tmp_path / "results.jsonl"
    gate, started = threading.Event(), threading.Event()
    out: dict = {}
    first = threading.Thread(target=lambda: out.update(records=run_tasks(
        tiny_tasks(), path, backend=_GatedBackend(gate, started), progress=False)))
    first.start()
    try:
        assert started.wait(60)
        with pytest.raises(ResultsLockedError, match="in use by another run"):
            run_tasks(tiny_tasks(), path, progress=False)
    finally:
        gate.set()
        first.join(60)
    assert len(out["records"]) == 3
    assert len(path.read_text().splitlines()) == 3


_HOLD_LOCK = """
import sys, time
from nmpc_gym.evaluation.records import ResultsFile
with ResultsFile(sys.argv[1]).locked():
    print("locked", flush=True)
    time.sleep(120)
"""


def test_the_lock_of_another_process_is_reported_and_freed_when_it_dies(tmp_path, capsys,
                                                                      monkeypatch):
    path = tmp_path / "results.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        monkeypatch.setattr(run_module, "check_policies", _no_episode)
        with pytest.raises(SystemExit) as info:
            run_module.main(["--policy", "zero", "--env", "arm", "--episodes", "2",
                             "--out", str(path), "--no-progress", "--workers", "0"])
        message = str(info.value)
        assert str(path) in message and f"pid {proc.pid}" in message
        assert not path.exists()
    finally:
        proc.kill()  # SIGKILL: the operating system releases its lock
        proc.wait(10)
    with ResultsFile(path).locked():
        pass


# ---------------------------------------------------------------------- corrupted lines
def test_a_corrupted_last_line_is_removed_once_with_a_backup(tmp_path):
    path = tmp_path / "results.jsonl"
    tasks = tiny_tasks()
    run_tasks(tasks[:2], path, progress=False)
    cut = '{"env_id": "nmpc_gym/Arm-v0", "scenario": "def'  # a run killed mid-write
    with open(path, "a") as f:
        f.write(cut)
    original = path.read_bytes()
    messages: list[str] = []
    records = run_tasks(tasks, path, progress=False, report=messages.append)
    assert len(records) == 3
    assert len(messages) == 1, messages  # one warning for the file
    assert f"{path}: 1 corrupted results line(s) skipped: line 3" in messages[0]
    backups = list(tmp_path.glob("results.jsonl.corrupt-*"))
    assert len(backups) == 1 and str(backups[0]) in messages[0]
    assert backups[0].read_bytes() == original
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and all(json.loads(line) for line in lines)
    # the next resume finds a clean file: nothing reported, nothing run
    again: list[str] = []
    assert len(run_tasks(tasks, path, progress=False, report=again.append)) == 3
    assert again == [] and path.read_text().splitlines() == lines


def test_loading_without_repair_leaves_the_file_alone(tmp_path):
    path = tmp_path / "results.jsonl"
    run_tasks(tiny_tasks(1), path, progress=False)
    path.write_bytes(path.read_bytes() + b"\xff\xfe not utf-8\n" + b"[" * 100_000 + b"\n")
    before = path.read_bytes()
    messages: list[str] = []
    results = ResultsFile(path)
    assert len(results.load(messages.append)) == 1
    assert [i for i, _ in results.corrupted] == [2, 3]
    assert len(messages) == 1 and "line 2" in messages[0] and "line 3" in messages[0]
    assert path.read_bytes() == before and results.backup is None


# ---------------------------------------------------------------------- no orphans
def _stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name, or None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            fields = _stat(int(entry.name))
            if fields is not None and fields[1] == str(pid):
                out.append(int(entry.name))
    return out


def _alive(pid: int, start_time: str) -> bool:
    fields = _stat(pid)
    # state Z: dead, not yet reaped; another start time: the pid was reused
    return fields is not None and fields[0] != "Z" and fields[19] == start_time


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _threads(pid: int) -> int:
    try:
        return len(list(Path(f"/proc/{pid}/task").iterdir()))
    except OSError:
        return 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkill_of_a_pool_run_leaves_no_orphans(tmp_path):
    cmd = [sys.executable, "-m", "nmpc_gym.evaluation.run", "--policy", "zero", "--env", "arm",
           "--episodes", "4", "--max-episode-steps", "200000", "--workers", "2",
           "--no-progress", "--out", str(tmp_path / "results.jsonl")]
    parent = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    seen: dict[int, str] = {}
    try:
        t_end = time.monotonic() + 120
        workers: list[int] = []
        while time.monotonic() < t_end and parent.poll() is None:
            kids = _children(parent.pid)
            workers = [k for k in kids if "spawn_main" in _cmdline(k)]
            # the watchdog thread runs: the worker initializer set up its parent death
            if len(workers) == 2 and all(_threads(w) >= 2 for w in workers):
                break
            time.sleep(0.1)
        assert parent.poll() is None, "the run ended before it could be killed"
        assert len(workers) == 2, _children(parent.pid)
        for pid in _children(parent.pid):  # the workers and the resource tracker
            fields = _stat(pid)
            if fields is not None:
                seen[pid] = fields[19]
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and any(_alive(p, s) for p, s in seen.items()):
            time.sleep(0.1)
        left = {p: _cmdline(p) for p, s in seen.items() if _alive(p, s)}
        assert not left, f"orphans: {left}"
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid, start in seen.items():
            if _alive(pid, start):
                os.kill(pid, signal.SIGKILL)

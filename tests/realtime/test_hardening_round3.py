"""The real-time runner, third round of hardening: senders are known by the socket a message
arrives on, sequence numbers must be plausible, frames and queues are bounded, a log in use
is refused, an endpoint on every interface is reported, a silent controller is reported as
a stall, and the deadline accounting replayed from a script of arrival times."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

zmq = pytest.importorskip("zmq", reason="the real-time runner needs the realtime extra")

from nmpc_gym.jobs import LockedError, RunLock  # noqa: E402
from nmpc_gym.realtime import (  # noqa: E402
    ControllerSettings,
    Endpoints,
    LoggerSettings,
    MessageError,
    PlantSettings,
    RealtimeRun,
    RunConfig,
    RunReport,
    decode,
    encode,
    make_message,
    read_log,
    run_controller,
    run_logger,
    run_plant,
)

ENV = "nmpc_gym/MobileRobot-v0"  # 20 ms samples; 10 ms at rate_scale 2
WALL_DT = 0.01


def _frame_limit() -> int:
    from nmpc_gym.realtime.guards import frame_limit

    return frame_limit(gym.make(ENV).unwrapped)


class _Peers:
    """The processes a test plays: PUB sockets bound at ``bind`` (name -> address) and one
    SUB socket connected to ``listen``."""

    def __init__(self, bind: dict[str, str], listen: list[str]) -> None:
        self.ctx = zmq.Context()
        self.pubs = {}
        for name, address in bind.items():
            pub = self.ctx.socket(zmq.PUB)
            pub.bind(address)
            self.pubs[name] = pub
        self.sub = self.ctx.socket(zmq.SUB)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        for address in listen:
            self.sub.connect(address)

    def send(self, via: str, kind: str, source: str, **fields) -> None:
        self.pubs[via].send_multipart(encode(make_message(kind, source, **fields)))

    def raw(self, via: str, frames: list[bytes]) -> None:
        self.pubs[via].send_multipart(frames, copy=False)

    def recv(self, timeout_s: float = 0.2) -> dict | None:
        if self.sub.poll(int(timeout_s * 1000)):
            return decode(self.sub.recv_multipart())
        return None

    def close(self) -> None:
        for pub in self.pubs.values():
            pub.close(0)
        self.sub.close(0)
        self.ctx.term()


def _received(peers: _Peers, seconds: float = 90.0):
    """The messages ``peers`` receive, one by one, for at most ``seconds`` (the caller
    stops when its script is done)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        msg = peers.recv()
        if msg is not None:
            yield msg


def _in_thread(results: dict, name: str, fn: Callable[[], dict]) -> threading.Thread:
    def target() -> None:
        try:
            results[name] = fn()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            results[f"{name}_error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread


def _command(seq: int) -> dict:
    return {"seq": seq, "action": [0.0, 0.0], "solve_time": None, "compute_time": 1e-4,
            "status": None}


# ---------------------------------------------------------------------- item 2: senders
def test_decode_checks_the_sender_of_the_socket():
    frames = encode(make_message("end", "plant", summary={}))
    assert decode(frames, sender="plant")["source"] == "plant"
    with pytest.raises(MessageError, match="claims to come from 'plant' but arrived on the "
                                           "controller's socket"):
        decode(frames, sender="controller")
    ready = encode(make_message("ready", "logger", env_id=ENV))
    with pytest.raises(MessageError, match="arrived on the controller's socket"):
        decode(ready, sender="controller")
    with pytest.raises(ValueError, match="sender must be one of"):
        decode(frames, sender="someone")


def test_the_plant_ignores_a_logger_ready_from_the_controller_socket():
    """And an oversized frame from the controller's socket is dropped, counted, and the
    commands after it still arrive."""
    endpoints = Endpoints.local("tcp")
    limit = _frame_limit()
    peers = _Peers({"controller": endpoints.commands, "logger": endpoints.logger},
                   [endpoints.measurements])
    results: dict = {}
    thread = _in_thread(results, "plant", lambda: run_plant(
        PlantSettings(ENV, 1.0, rate_scale=2.0, startup_timeout=60.0), endpoints))
    t_spoof_end = None
    first_measurement_at = None
    try:
        for msg in _received(peers):
            if msg["kind"] == "hello":
                peers.send("controller", "ready", "controller", env_id=ENV)
                # a ready claiming to be the logger's, on the controller's socket
                peers.send("controller", "ready", "logger", env_id=ENV)
                t_spoof_end = t_spoof_end or time.monotonic() + 1.0
                if time.monotonic() > t_spoof_end:  # then the logger's own
                    peers.send("logger", "ready", "logger", env_id=ENV)
            elif msg["kind"] == "measurement":
                if first_measurement_at is None:
                    first_measurement_at = time.monotonic()
                if msg["seq"] == 30:
                    peers.raw("controller", [b"command", b"x" * (limit + 1)])
                peers.send("controller", "command", "controller", **_command(msg["seq"]))
            elif msg["kind"] == "end":
                break
        thread.join(10.0)
    finally:
        peers.close()
    assert "plant_error" not in results, results.get("plant_error")
    p = results["plant"]
    assert first_measurement_at is not None and first_measurement_at >= t_spoof_end
    assert p["steps"] == 100
    assert sum(n for reason, n in p["rejected_reasons"].items()
               if "arrived on the controller's socket" in reason) >= 1
    assert p["dropped_connections"] == {"controller": 1, "logger": 0}
    assert p["commands_received"] >= 85  # a few lost while the connection was re-made


def test_the_logger_ignores_an_end_claiming_the_plant_on_the_controller_socket(tmp_path):
    """The log stays open to the real end, is complete with the plant's own summary, and
    records the rejected message and the dropped connection of an oversized frame."""
    endpoints = Endpoints.local("tcp")
    limit = _frame_limit()
    obs_dim = gym.make(ENV).observation_space.shape[0]
    peers = _Peers({"plant": endpoints.measurements, "controller": endpoints.commands},
                   [endpoints.logger])
    results: dict = {}
    thread = _in_thread(results, "logger", lambda: run_logger(
        LoggerSettings(tmp_path / "spoof.jsonl", ENV, end_grace=0.3, startup_timeout=60.0),
        endpoints))
    steps, real_summary = 60, {"steps": 60, "source": "the real plant"}
    try:
        t_end = time.monotonic() + 60.0
        ready = False
        while not ready and time.monotonic() < t_end:
            peers.send("plant", "hello", "plant", env_id=ENV, dt=0.02, wall_dt=WALL_DT,
                       obs_dim=obs_dim, nu=2)
            peers.send("controller", "ready", "controller", env_id=ENV)
            msg = peers.recv(0.05)
            ready = msg is not None and msg["kind"] == "ready"
        assert ready
        for seq in range(steps):
            peers.send("plant", "measurement", "plant", seq=seq, obs=[0.0] * obs_dim,
                       episode=0, episode_start=seq == 0, sim_time=seq * 0.02, safe=False)
            if seq == 5:  # the faked end: it would close the log 0.3 s later
                peers.send("controller", "end", "plant", summary={"steps": 5, "fake": True})
            if seq == 20:
                peers.raw("controller", [b"command", b"x" * (limit + 1)])
            time.sleep(0.02)
        peers.send("plant", "end", "plant", summary=real_summary)
        peers.send("controller", "end", "controller", summary={"commands_sent": 0})
        thread.join(20.0)
    finally:
        peers.close()
    assert "logger_error" not in results, results.get("logger_error")
    lg = results["logger"]
    log = read_log(lg["path"])
    assert log.complete and log.footer["plant_summary"] == real_summary
    assert log.footer["reason"] == "plant and controller ended"
    assert [m["seq"] for m in log.of_kind("measurement")] == list(range(steps))
    assert len(log.of_kind("end")) == 2  # the real ones
    rejected = log.of_kind("rejected")
    assert len(rejected) == lg["rejected"] == 1
    assert "claims to come from 'plant' but arrived on the controller's socket" in \
        rejected[0]["reason"]
    assert log.footer["dropped_connections"] == {"plant": 0, "controller": 1}
    dropped = log.of_kind("dropped")
    assert len(dropped) == 1 and dropped[0]["peer"] == "controller"


# ---------------------------------------------------------------------- item 3: sequences
def test_the_sequence_window():
    from nmpc_gym.realtime.guards import SeqWindow

    w = SeqWindow(slack=10, rate_tolerance=0.1)
    assert w.check(0, now=5.0) == "measurement before the plant's hello"
    w.start(t0=100.0, wall_dt=0.01)
    # 1 s after the first ready: at most 1.1 * 100 + 10 samples can have been sent
    assert w.limit(101.0) == 120
    assert w.check(120, now=101.0) is None
    assert "implausible sequence number 121" in w.check(121, now=101.0)
    assert "implausible" in w.check(10**15, now=101.0)
    assert w.check(0, now=100.0) is None and w.check(10, now=100.0) is None
    with pytest.raises(ValueError):
        SeqWindow(slack=-1)
    with pytest.raises(ValueError):
        w.start(t0=0.0, wall_dt=0.0)


def test_a_huge_sequence_number_does_not_silence_the_controller(tmp_path):
    """Nor the logger; a faked controller end on the plant's socket is ignored too, and an
    oversized measurement frame drops (and counts) one connection."""
    endpoints = Endpoints.local("tcp")
    limit = _frame_limit()
    env = gym.make(ENV)
    obs_dim = env.observation_space.shape[0]
    obs = [float(v) for v in env.reset(seed=0)[0]]
    peers = _Peers({"plant": endpoints.measurements}, [endpoints.commands, endpoints.logger])
    results: dict = {}
    threads = [
        _in_thread(results, "controller", lambda: run_controller(
            ControllerSettings(ENV, "baseline", startup_timeout=60.0), endpoints)),
        _in_thread(results, "logger", lambda: run_logger(
            LoggerSettings(tmp_path / "seq.jsonl", ENV, end_grace=0.5, startup_timeout=60.0),
            endpoints)),
    ]
    answered: list[int] = []
    steps = 80
    try:
        ready: set[str] = set()
        t_end = time.monotonic() + 90.0
        while len(ready) < 2 and time.monotonic() < t_end:
            peers.send("plant", "hello", "plant", env_id=ENV, dt=0.02, wall_dt=WALL_DT,
                       obs_dim=obs_dim, nu=2)
            msg = peers.recv(0.05)
            if msg is not None and msg["kind"] == "ready":
                ready.add(msg["source"])
        assert ready == {"controller", "logger"}
        for seq in range(steps):
            meas = dict(obs=obs, episode=0, episode_start=seq == 0, sim_time=seq * 0.02,
                        safe=False)
            if seq == 10:
                peers.send("plant", "measurement", "plant", seq=10**15, **meas)
                peers.send("plant", "end", "controller", summary={"fake": True})
            if seq == 40:
                peers.raw("plant", [b"measurement", b"x" * (limit + 1)])
            peers.send("plant", "measurement", "plant", seq=seq, **meas)
            t_next = time.monotonic() + WALL_DT
            while time.monotonic() < t_next:
                msg = peers.recv(0.002)
                if msg is not None and msg["kind"] == "command":
                    answered.append(msg["seq"])
        peers.send("plant", "end", "plant", summary={"steps": steps})
        for t in threads:
            t.join(20.0)
        while (msg := peers.recv(0.05)) is not None:
            if msg["kind"] == "command":
                answered.append(msg["seq"])
    finally:
        peers.close()
    assert not any(t.is_alive() for t in threads)
    c, lg = results["controller"], results["logger"]
    assert c["stopped_by"] == "end"
    assert c["implausible_sequence_numbers"] == 1
    assert sum(n for reason, n in c["rejected_reasons"].items()
               if "implausible sequence number" in reason) == 1
    assert sum(n for reason, n in c["rejected_reasons"].items()
               if "arrived on the plant's socket" in reason) == 1
    assert c["dropped_connections"] == {"plant": 1}
    later = [s for s in answered if s > 10]
    assert len(later) >= 0.85 * (steps - 11)  # answered after the huge number
    log = read_log(lg["path"])
    assert log.complete and log.footer["plant_summary"] == {"steps": steps}
    seqs = [m["seq"] for m in log.of_kind("measurement")]
    assert 10**15 not in seqs and len(seqs) >= 0.9 * steps
    assert sum(log.footer["lost"].values()) < 10  # not 10**15
    reasons = [r["reason"] for r in log.of_kind("rejected")]
    assert sum("implausible sequence number" in r for r in reasons) == 1
    assert sum("arrived on the plant's socket" in r for r in reasons) == 1
    assert log.footer["dropped_connections"]["plant"] == 1


def test_a_silent_controller_is_reported_as_a_stall():
    endpoints = Endpoints.local("tcp", with_logger=False)
    peers = _Peers({"controller": endpoints.commands}, [endpoints.measurements])
    results: dict = {}
    thread = _in_thread(results, "plant", lambda: run_plant(
        PlantSettings(ENV, 2.0, rate_scale=2.0, startup_timeout=60.0, stall_timeout=0.5),
        endpoints))
    try:
        for msg in _received(peers):
            if msg["kind"] == "hello":
                peers.send("controller", "ready", "controller", env_id=ENV)
            elif msg["kind"] == "measurement" and msg["seq"] < 20:  # then silent
                peers.send("controller", "command", "controller", **_command(msg["seq"]))
            elif msg["kind"] == "end":
                break
        thread.join(10.0)
    finally:
        peers.close()
    p = results["plant"]
    assert p["steps"] == 200 and p["commands_received"] == 20
    # silent from about the 20th sample to the end of the 200: 1.8 s of 2
    assert 1.6 < p["longest_silence_s"] <= 2.0
    assert p["controller_stalled"] is True and p["stall_timeout"] == 0.5


def _report(plant: dict, warnings: tuple[str, ...] = ()) -> RunReport:
    return RunReport(plant=plant, controller={"policy": "baseline"},
                     logger={"path": "x.jsonl", "complete": True, "lost": {}},
                     log_path=Path("x.jsonl"), exit_codes={}, errors={}, warnings=warnings)


def _plant_figures(stalled: bool) -> dict:
    return {"env_id": ENV, "dt": 0.02, "wall_dt": 0.01, "rate_scale": 2.0, "steps": 200,
            "deadline_misses": 180, "deadline_miss_rate": 0.9, "episodes": 1,
            "longest_silence_s": 1.8 if stalled else 0.02, "stall_timeout": 0.5,
            "controller_stalled": stalled}


def test_a_stall_makes_the_command_line_fail(monkeypatch, capsys):
    import nmpc_gym.realtime.runner as runner
    from nmpc_gym.realtime.__main__ import main

    for stalled, status in ((True, 3), (False, 0)):
        report = _report(_plant_figures(stalled))
        assert report.ok and report.stalled is stalled
        monkeypatch.setattr(runner, "run", lambda config, timeout=None, r=report: r)
        assert main(["--env", "mobile_robot", "--policy", "baseline", "--duration", "1"]) \
            == status
        out = capsys.readouterr()
        assert ("STALLED" in out.out) is stalled
        assert ("the controller sent no command for 1.8 s" in out.err) is stalled
        assert report.figures()["controller_stalled"] is stalled


# ---------------------------------------------------------------------- item 7: sizes
def test_the_frame_limit_covers_every_legitimate_message_and_little_more():
    from nmpc_gym.realtime.guards import FRAME_MARGIN, frame_limit
    from nmpc_gym.realtime.messages import MAX_PAYLOAD_BYTES

    for env_id in ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0", ENV):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0)
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
        big = [-1.2345678901234567e-300] * 1  # the longest repr of a float
        step = make_message(
            "step", "plant", seq=2**62, command_seq=2**62,
            action=big * len(info["input"]), input=big * len(info["input"]),
            state=big * len(info["state"]), reference=big * len(info["reference"]),
            tracking_error=big * len(info["tracking_error"]), reward=big[0],
            deadline_met=True, held=False, safe=False, terminated=False, truncated=False,
            termination="x" * 200, lateness=big[0])
        meas = make_message("measurement", "plant", seq=1, obs=big * obs.shape[0], episode=0,
                            episode_start=True, sim_time=0.0, safe=False)
        json_meas = json.dumps(meas).encode()
        limit = frame_limit(env.unwrapped)
        for frames in (encode(step), encode(meas), [b"measurement", json_meas]):
            assert len(frames[1]) + FRAME_MARGIN // 2 < limit
        assert limit <= MAX_PAYLOAD_BYTES
        assert limit < FRAME_MARGIN + 64 * 1024  # bounded by the env's sizes


def test_every_receiving_socket_is_bounded():
    from nmpc_gym.realtime.guards import QUEUE_LIMIT, Inbox

    ctx = zmq.Context()
    try:
        inbox = Inbox(ctx, "tcp://127.0.0.1:1", "plant", (b"",), max_frame=1234)
        try:
            assert inbox.socket.getsockopt(zmq.MAXMSGSIZE) == 1234
            assert 0 < inbox.socket.getsockopt(zmq.RCVHWM) == QUEUE_LIMIT
        finally:
            inbox.close()
    finally:
        ctx.term()


# ---------------------------------------------------------------------- item 8: the log
def test_a_log_in_use_is_refused_before_any_process(tmp_path):
    log = tmp_path / "run.jsonl"
    link = tmp_path / "link.jsonl"
    link.symlink_to(log)  # the same file by another name
    with RunLock(log):  # another run writes this log
        for path in (log, link):
            r = RealtimeRun(RunConfig(ENV, duration=1.0, policy="baseline", log_path=path))
            with pytest.raises(LockedError, match="the log .* is in use by another run"):
                r.start()
            assert r.processes == {}
        with pytest.raises(LockedError, match="is in use by another run"):
            run_logger(LoggerSettings(link, ENV, startup_timeout=1.0), Endpoints.local("tcp"))
    assert not log.exists()  # nothing was written


def test_the_command_line_refuses_a_log_in_use(tmp_path, capsys):
    from nmpc_gym.realtime.__main__ import main

    log = tmp_path / "run.jsonl"
    with RunLock(log), pytest.raises(SystemExit) as info:
        main(["--env", "mobile_robot", "--policy", "baseline", "--duration", "1",
              "--log", str(log)])
    assert info.value.code == 2
    assert "is in use by another run" in capsys.readouterr().err


# ---------------------------------------------------------------------- item 11: tcp://*
@pytest.mark.parametrize("host", ["*", "0.0.0.0", "[::]", "::"])
def test_an_endpoint_on_every_interface_is_reported(host):
    e = Endpoints(f"tcp://{host}:5556", "tcp://127.0.0.1:5557", "ipc:///tmp/x")
    warnings = e.exposed()
    assert len(warnings) == 1
    assert f"measurements address tcp://{host}:5556 binds every network interface" in \
        warnings[0]
    assert Endpoints.local("tcp").exposed() == [] and Endpoints.local("ipc").exposed() == []


def test_a_run_warns_of_an_endpoint_on_every_interface(tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    endpoints = Endpoints("tcp://*:5556", "tcp://127.0.0.1:5557", "tcp://127.0.0.1:5558")
    r = RealtimeRun(RunConfig(ENV, duration=1.0, policy="baseline", log_path=log,
                              endpoints=endpoints))
    with RunLock(log), pytest.raises(LockedError):  # stops it before any process
        r.start()
    assert r.processes == {}
    assert "warning: the measurements address tcp://*:5556 binds every network interface" \
        in capsys.readouterr().err
    assert r.warnings == tuple(endpoints.exposed())
    report = _report(_plant_figures(False), r.warnings)
    assert report.figures()["warnings"] == list(r.warnings)
    assert "warning              the measurements address tcp://*:5556" in report.format()


# ---------------------------------------------------------------------- item 12: deadlines
def test_deadline_accounting_of_a_scripted_run():
    """Six samples, 1 s apart: sample k is published at k and its deadline is k + 1.
    Counts worked out by hand from the script."""
    from nmpc_gym.realtime.deadlines import replay

    arrivals = [
        (0.5, 0),  # on time
        (1.5, 9),  # a command for a measurement not yet sent
        (2.5, 2),  # on time
        (2.7, 1),  # late (deadline 2) and stale: overtaken by 2
        (4.3, 4),  # on time
        (4.6, 4),  # a duplicate
        (6.5, 5),  # late: after its deadline 6, in the linger
        # 3: never answered
    ]
    book = replay(t0=0.0, wall_dt=1.0, n=6, arrivals=arrivals)
    counts = book.counts()
    assert counts["on_time"] == 3  # 0, 2, 4
    assert counts["deadline_misses"] == 3  # 1, 3, 5
    assert counts["late_commands"] == 2  # 1, 5
    assert counts["unanswered"] == 1  # 3
    assert counts["commands_received"] == 5
    assert counts["duplicate_commands"] == 1 and counts["stale_commands"] == 1
    assert counts["unsent_commands"] == 1
    assert counts["deadline_misses"] == counts["late_commands"] + counts["unanswered"]
    np.testing.assert_allclose(book.latency(), [0.5, 1.7, 0.5, 0.3, 1.5])
    assert list(book.applied_on_time) == [True, False, True, False, True, False]
    # receipts at 0.5, 2.5, 2.7, 4.3 within the loop [0, 6]: the longest gap is 2.5 - 0.5
    assert book.longest_silence(0.0, 6.0) == pytest.approx(2.0)
    assert replay(0.0, 1.0, 3, []).longest_silence(0.0, 3.0) == pytest.approx(3.0)


def test_a_command_at_its_deadline_is_late():
    from nmpc_gym.realtime.deadlines import replay

    counts = replay(t0=0.0, wall_dt=1.0, n=2, arrivals=[(1.0, 0), (1.999, 1)]).counts()
    assert counts["on_time"] == 1 and counts["late_commands"] == 1


# ---------------------------------------------------------------------- 400 MB
@pytest.mark.slow
def test_a_400_MB_frame_neither_stalls_the_plant_nor_reaches_it():
    endpoints = Endpoints.local("tcp", with_logger=False)
    peers = _Peers({"controller": endpoints.commands}, [endpoints.measurements])
    huge = bytearray(400 * 1024 * 1024)
    results: dict = {}
    thread = _in_thread(results, "plant", lambda: run_plant(
        PlantSettings(ENV, 1.2, rate_scale=2.0, startup_timeout=60.0), endpoints))
    try:
        for msg in _received(peers):
            if msg["kind"] == "hello":
                peers.send("controller", "ready", "controller", env_id=ENV)
            elif msg["kind"] == "measurement":
                if msg["seq"] == 30:
                    peers.raw("controller", [b"command", huge])
                peers.send("controller", "command", "controller", **_command(msg["seq"]))
            elif msg["kind"] == "end":
                break
        thread.join(10.0)
    finally:
        peers.close()
    p = results["plant"]
    assert p["steps"] == 120
    assert p["dropped_connections"]["controller"] == 1
    assert p["plant_lateness_ms"]["max"] < 50.0  # was 755 ms
    assert p["deadline_misses"] <= 30  # was 90 of 120

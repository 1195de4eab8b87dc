"""The real-time runner: messages, settings, safe actions, the log file, and runs of the
three processes on loopback (each run a few seconds of wall time)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

zmq = pytest.importorskip("zmq", reason="the real-time runner needs the realtime extra")

import nmpc_gym  # noqa: E402
from nmpc_gym.realtime import (  # noqa: E402
    ControllerSettings,
    Endpoints,
    LoggerSettings,
    MessageError,
    PlantSettings,
    RealtimeRun,
    RunConfig,
    decode,
    encode,
    make_message,
    read_log,
    run,
    run_controller,
    run_logger,
    run_plant,
    safe_action,
    safe_input,
)
from nmpc_gym.realtime.controller import check_policy, make_policy  # noqa: E402
from nmpc_gym.realtime.logger import (  # noqa: E402
    LivePlot,
    LogWriter,
    display_available,
    partial_path,
)
from nmpc_gym.scaling import action_to_input  # noqa: E402

DT = {"nmpc_gym/Arm-v0": 0.025, "nmpc_gym/Crane-v0": 0.002, "nmpc_gym/MobileRobot-v0": 0.02}


# ---------------------------------------------------------------------- messages
def _command(seq: int = 3, action=(0.1, -0.2)) -> dict:
    return make_message("command", "controller", seq=seq, action=list(action),
                        solve_time=1e-4, compute_time=2e-4, status="converged")


def test_message_round_trip():
    msg = _command()
    frames = encode(msg)
    assert frames[0] == b"command"
    out = decode(frames)
    assert out == msg


MALFORMED = {
    "one frame": [b"command"],
    "three frames": [b"command", b"{}", b"x"],
    "not json": [b"command", b"{not json"],
    "not utf-8": [b"command", b"\xff\xfe"],
    "not an object": [b"command", b"[1, 2]"],
    "nan": [b"command", json.dumps(_command()).replace("0.1", "NaN").encode()],
    "wrong schema": [b"command", json.dumps({**_command(), "schema": 99}).encode()],
    "unknown kind": [b"command", json.dumps({**_command(), "kind": "bogus"}).encode()],
    "topic mismatch": [b"measurement", json.dumps(_command()).encode()],
    "wrong source": [b"command", json.dumps({**_command(), "source": "plant"}).encode()],
    "missing field": [b"command", json.dumps(
        {k: v for k, v in _command().items() if k != "action"}).encode()],
    "bool seq": [b"command", json.dumps({**_command(), "seq": True}).encode()],
    "negative seq": [b"command", json.dumps({**_command(), "seq": -1}).encode()],
    "string in action": [b"command", json.dumps({**_command(), "action": [0.1, "x"]}).encode()],
    "empty action": [b"command", json.dumps({**_command(), "action": []}).encode()],
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_message_raises(case):
    with pytest.raises(MessageError):
        decode(MALFORMED[case])


def test_make_and_encode_check_their_arguments():
    with pytest.raises(ValueError, match="kind"):
        make_message("bogus", "plant")
    with pytest.raises(ValueError, match="source"):
        make_message("command", "someone")
    with pytest.raises(ValueError):
        encode({**_command(), "action": [math.nan, 0.0]})


# ---------------------------------------------------------------------- settings
@pytest.mark.parametrize("kwargs, error", [
    ({"env_id": "nmpc_gym/Nope-v0"}, ValueError),
    ({"env_id": "CartPole-v1"}, ValueError),  # registered, but not a tracking env
    ({"env_id": 3}, TypeError),
    ({"imports": "os"}, TypeError),
    ({"imports": ("no_such_module_xyz",)}, ValueError),
    ({"duration": 0.0}, ValueError),
    ({"duration": "1"}, TypeError),
    ({"rate_scale": -2.0}, ValueError),
    ({"hold_timeout": 1.5}, TypeError),
    ({"hold_timeout": -1}, ValueError),
    ({"safe_mode": "panic"}, ValueError),
    ({"spin": math.inf}, ValueError),
])
def test_plant_settings_are_checked(kwargs, error):
    base = {"env_id": "nmpc_gym/Arm-v0", "duration": 1.0}
    with pytest.raises(error):
        PlantSettings(**{**base, **kwargs})


def test_other_settings_are_checked(tmp_path):
    with pytest.raises(ValueError, match="policy"):
        ControllerSettings("nmpc_gym/Arm-v0", policy="magic")
    with pytest.raises(ValueError):
        ControllerSettings("nmpc_gym/Arm-v0", extra_delay=-1.0)
    with pytest.raises(TypeError):
        LoggerSettings(tmp_path / "x.jsonl", "nmpc_gym/Arm-v0", live_plot="yes")
    with pytest.raises(ValueError, match="ZeroMQ address"):
        Endpoints("http://x", "tcp://127.0.0.1:5", None)
    with pytest.raises(ValueError, match="port"):
        Endpoints("tcp://127.0.0.1", "tcp://127.0.0.1:5", None)
    with pytest.raises(ValueError, match="distinct"):
        Endpoints("tcp://127.0.0.1:5", "tcp://127.0.0.1:5", None)
    with pytest.raises(ValueError):
        RunConfig("nmpc_gym/Arm-v0", transport="udp")
    with pytest.raises(ValueError, match="spin"):
        RunConfig("nmpc_gym/Arm-v0", spin=-0.001)
    assert RunConfig("nmpc_gym/Arm-v0", spin=0.0).plant_settings().spin == 0.0
    assert RunConfig("nmpc_gym/Arm-v0").plant_settings().spin == PlantSettings("arm", 1.0).spin
    e = Endpoints.local("tcp")
    assert len({e.measurements, e.commands, e.logger}) == 3
    s = PlantSettings("nmpc_gym/Arm-v0", 1.0)
    with pytest.raises(AttributeError):
        s.duration = 2.0  # frozen


def test_short_names_resolve_to_the_registered_ids(tmp_path):
    assert PlantSettings("arm", 1.0).env_id == "nmpc_gym/Arm-v0"
    assert ControllerSettings("Crane-v0").env_id == "nmpc_gym/Crane-v0"
    assert LoggerSettings(tmp_path / "x.jsonl", "mobile_robot").env_id == \
        "nmpc_gym/MobileRobot-v0"
    config = RunConfig("crane", duration=1.0)
    assert config.env_id == "nmpc_gym/Crane-v0"
    assert config.controller_settings().env_id == config.plant_settings().env_id


def test_a_plant_registered_by_an_imported_module_is_accepted(tmp_path):
    import importlib.util

    if importlib.util.find_spec("examples") is None or \
            importlib.util.find_spec("examples.pendulum") is None:
        pytest.skip("examples/pendulum.py (the user-plant example) is not there")
    env_id = "pendulum_example/Pendulum-v0"
    config = RunConfig(env_id, duration=1.0, imports=["examples.pendulum"])
    assert config.imports == ("examples.pendulum",)
    for settings in (config.plant_settings(), config.controller_settings(),
                     config.logger_settings(tmp_path / "p.jsonl")):
        assert settings.env_id == env_id and settings.imports == ("examples.pendulum",)
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    # the plant's own safe input: hold against gravity, brake
    x = np.array([0.4, 1.0])
    p = env.params
    np.testing.assert_allclose(safe_input(env, x), [p.m * p.g * p.l * np.sin(0.4) - 0.5])
    # its own declared baseline (a PD with gravity compensation)
    assert type(make_policy("baseline", env)).__name__ == "PendulumPD"


def test_baseline_of_a_plant_without_one_is_a_clear_error():
    pytest.importorskip("examples.cartpole")  # a user plant that declares no baseline
    with pytest.raises(ValueError, match="'cartpole' declares no classical baseline"):
        check_policy("baseline", "cartpole_example/CartPole-v0")
    arm = gym.make("nmpc_gym/Arm-v0")
    assert type(make_policy("baseline", arm)).__name__ == "ComputedTorquePD"


def test_adaptive_nmpc_is_a_realtime_policy_where_the_plant_has_one():
    """``--policy nmpc-adaptive``: NMPC with the plant's adaptive EKF (estimating the
    crane's load mass); a plant without an adaptive estimator gets a clear error."""
    crane = gym.make("nmpc_gym/Crane-v0")
    policy = make_policy("nmpc-adaptive", crane)
    obs, _ = crane.reset(seed=0)
    policy.predict(obs, episode_start=np.array([True]))
    assert policy.estimator(0).model.estimated_params == ("m",)
    assert "m" in policy.last_stats[0]["theta"]
    pytest.importorskip("examples.pendulum")  # registers the user-plant example
    pendulum = gym.make("pendulum_example/Pendulum-v0")
    with pytest.raises(ValueError, match="'pendulum' declares none"):
        make_policy("nmpc-adaptive", pendulum)


def test_safe_input_needs_a_tracking_env():
    from types import SimpleNamespace

    with pytest.raises(TypeError, match="no safe action"):
        safe_input(SimpleNamespace(), np.zeros(4))


# ---------------------------------------------------------------------- safe actions
def test_safe_actions_in_physical_units():
    arm = gym.make("nmpc_gym/Arm-v0").unwrapped
    arm.reset(seed=0)
    x = np.array([0.3, -0.4, 0.0, 0.0])
    np.testing.assert_allclose(safe_input(arm, x), arm.model.gravity(x[:2]))
    moving = np.array([0.3, -0.4, 1.0, -1.0])
    u = safe_input(arm, moving)
    assert u[0] < arm.model.gravity(x[:2])[0] and u[1] > arm.model.gravity(x[:2])[1]  # brakes
    np.testing.assert_allclose(safe_input(arm, x, "zero"), 0.0)
    a = safe_action(arm, x)
    np.testing.assert_allclose(action_to_input(a, arm.u_low, arm.u_high), safe_input(arm, x),
                               atol=1e-9)

    crane = gym.make("nmpc_gym/Crane-v0").unwrapped
    crane.reset(seed=0)
    np.testing.assert_allclose(safe_input(crane, crane.state),
                               crane.model.static_input(crane.state))
    robot = gym.make("nmpc_gym/MobileRobot-v0").unwrapped
    robot.reset(seed=0)
    np.testing.assert_allclose(action_to_input(safe_action(robot, robot.state), robot.u_low,
                                               robot.u_high), 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        safe_input(robot, robot.state, "panic")
    with pytest.raises(ValueError):
        safe_input(robot, np.zeros(5))


def test_crane_hold_keeps_the_load_up():
    env = gym.make("nmpc_gym/Crane-v0", max_episode_steps=10**6)
    env.reset(seed=0)
    base = env.unwrapped
    for _ in range(500):  # 1 s
        _, _, terminated, _, info = env.step(safe_action(base, base.state).astype(np.float32))
        assert not terminated, info["termination"]


# ---------------------------------------------------------------------- the log file
def test_log_writer_is_atomic_and_partial_logs_are_readable(tmp_path):
    path = tmp_path / "run.jsonl"
    w = LogWriter(path, {"kind": "header", "format": "nmpc_gym.realtime.log"})
    w.write({"kind": "measurement", "seq": 0})
    w.flush()
    assert not path.exists() and partial_path(path).exists()
    with open(partial_path(path), "ab") as fh:  # a line cut off by a kill
        fh.write(b'{"kind": "measurement", "se')
    log = read_log(path)
    assert log.partial and log.footer is None and not log.complete
    assert log.bad_lines == 1 and len(log.of_kind("measurement")) == 1
    w2 = LogWriter(tmp_path / "b.jsonl", {"kind": "header", "format": "nmpc_gym.realtime.log"})
    w2.write({"kind": "step", "seq": 0})
    final = w2.close({"kind": "footer", "complete": True})
    assert final.exists() and not partial_path(final).exists()
    log = read_log(final)
    assert log.complete and not log.partial and len(log.records) == 1
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "missing.jsonl")
    (tmp_path / "other.jsonl").write_text('{"kind": "something"}\n')
    with pytest.raises(ValueError, match="header"):
        read_log(tmp_path / "other.jsonl")


def test_live_plot_draws_with_agg():
    import matplotlib

    matplotlib.use("Agg")
    plot = LivePlot("nmpc_gym/Arm-v0", window=1.0)
    for k in range(60):  # more than the window
        plot.update({"kind": "measurement", "seq": k, "sim_time": k * 0.025,
                     "obs": [0.1 * k, 0.2] + [0.0] * 66})
        plot.update({"kind": "step", "seq": k, "input": [1.0, 2.0], "state": [0, 1, 2, 3]})
    plot.draw()
    assert [len(lines) for lines in plot._lines] == [2, 4, 2]
    # the signals are named after the plant description
    assert [[line.get_label() for line in lines] for lines in plot._lines] == [
        ["tau1", "tau2"], ["q1", "q2", "dq1", "dq2"], ["q1", "q2"]]
    t, _ = plot._lines[2][0].get_data()
    assert len(t) <= int(1.0 / 0.025) + 1
    plot.close()


def test_no_display_skips_the_live_plot(monkeypatch):
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is about X11 / Wayland")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    ok, why = display_available()
    assert not ok and "display" in why


# ---------------------------------------------------------------------- runs
def _check_consistent(report, env_id, duration, rate_scale=1.0):
    assert report.ok, report.errors
    p, c, lg = report.plant, report.controller, report.logger
    steps = round(duration / (DT[env_id] / rate_scale))
    assert p["steps"] == steps
    assert p["deadline_misses"] == p["late_commands"] + p["unanswered"]
    assert 0 <= p["deadline_misses"] <= steps
    assert p["commands_received"] == p["latency_ms"]["n"] == steps - p["unanswered"]
    assert c["commands_sent"] >= p["commands_received"]
    assert c["measurements_received"] + c["missing_measurements"] == steps
    assert p["rejected_messages"] == c["rejected_messages"] == lg["rejected"] == 0
    if p["latency_ms"]["n"]:
        assert 0 < p["latency_ms"]["p50"] <= p["latency_ms"]["p99"] <= p["latency_ms"]["max"]
    log = read_log(report.log_path)
    assert log.complete and not log.partial and log.bad_lines == 0
    assert log.header["env_id"] == env_id
    # every message is in the file
    assert len(log.of_kind("measurement")) == len(log.of_kind("step")) == steps
    assert len(log.of_kind("command")) == c["commands_sent"]
    assert [m["seq"] for m in log.of_kind("step")] == list(range(steps))
    met = sum(m["deadline_met"] for m in log.of_kind("step"))
    assert steps - met == p["deadline_misses"]
    assert log.footer["plant_summary"] == p
    return log


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_two_second_run_at_the_paper_sample_time(env_id, tmp_path, record_property):
    report = run(RunConfig(env_id, duration=2.0, log_path=tmp_path / "run.jsonl"))
    _check_consistent(report, env_id, 2.0)
    f = report.figures()
    record_property("deadline_miss_rate", f["deadline_miss_rate"])
    record_property("latency_ms", f["latency_ms"])
    print(f"\n{report.format()}")
    assert f["solve_time_ms"]["n"] > 0 and f["solve_time_ms"]["p50"] > 0
    if env_id != "nmpc_gym/Crane-v0":
        # 20-25 ms samples leave ample slack; at the crane's 2 ms the rate depends on the
        # machine's load and is reported, not asserted
        assert f["deadline_miss_rate"] <= 0.05
        assert f["terminations"] == {}


def test_killed_controller_makes_the_plant_go_safe(tmp_path):
    env_id, hold = "nmpc_gym/Arm-v0", 4
    r = RealtimeRun(RunConfig(env_id, duration=3.0, hold_timeout=hold,
                              log_path=tmp_path / "kill.jsonl"))
    r.start()
    try:
        assert r.wait_started(200.0), "the run did not start"
        time.sleep(1.0)
        r.processes["controller"].kill()
    finally:
        report = r.join()
    assert report.exit_codes["controller"] < 0  # killed
    assert "controller" in report.errors and report.controller is None
    p = report.plant
    assert p is not None and p["steps"] == 120
    assert p["safe_entries"] >= 1
    log = read_log(report.log_path)
    assert log.complete and not log.partial
    assert "no end message from the controller" in log.footer["reason"]
    steps = log.of_kind("step")
    last_new = max(s["seq"] for s in steps if not s["held"] and not s["safe"])
    after = steps[last_new + 1:]
    assert all(s["held"] for s in after[:hold])
    assert all(s["safe"] for s in after[hold:]) and len(after) > hold + 10
    # the safe action is the arm's hold: gravity compensation with braking
    base = gym.make(env_id).unwrapped
    s = after[-1]
    prev = steps[s["seq"] - 1]
    np.testing.assert_allclose(s["action"], safe_action(base, np.array(prev["state"])),
                               atol=1e-9)
    meas = log.of_kind("measurement")
    assert meas[-1]["safe"]


def test_killed_logger_leaves_a_readable_partial_log(tmp_path):
    env_id = "nmpc_gym/MobileRobot-v0"
    r = RealtimeRun(RunConfig(env_id, duration=2.0, policy="baseline",
                              log_path=tmp_path / "killed.jsonl"))
    r.start()
    try:
        assert r.wait_started(200.0), "the run did not start"
        time.sleep(0.8)
        r.processes["logger"].kill()
    finally:
        report = r.join()
    assert report.plant is not None and report.plant["steps"] == 100  # the run went on
    assert not (tmp_path / "killed.jsonl").exists()
    log = read_log(tmp_path / "killed.jsonl")
    assert log.partial and log.footer is None and log.bad_lines <= 1
    assert log.header["env_id"] == env_id
    seqs = [m["seq"] for m in log.of_kind("measurement")]
    assert len(seqs) >= 10 and seqs == list(range(len(seqs)))


def test_slow_policy_gives_counted_misses_not_a_hang(tmp_path):
    env_id = "nmpc_gym/MobileRobot-v0"  # 10 ms per sample at rate 2
    t0 = time.monotonic()
    report = run(RunConfig(env_id, duration=2.0, rate_scale=2.0, policy="baseline",
                           extra_delay=0.015, catch_up=0, log_path=tmp_path / "slow.jsonl"))
    assert time.monotonic() - t0 < 120
    log = _check_consistent(report, env_id, 2.0, 2.0)
    p, c = report.plant, report.controller
    assert p["deadline_misses"] >= 0.95 * p["steps"]
    assert p["late_commands"] > 0 and p["unanswered"] > 0
    assert p["latency_ms"]["p50"] >= 15.0
    assert c["skipped_measurements"] > 0
    assert any(s["held"] for s in log.of_kind("step"))


# ---------------------------------------------------------------------- malformed messages
def _recv(sock: zmq.Socket, timeout_s: float) -> dict | None:
    if sock.poll(int(timeout_s * 1000)):
        return decode(sock.recv_multipart())
    return None


def _garbage(seq: int) -> list[list[bytes]]:
    good = _command(seq=seq)
    return [
        [b"command", b"{oops"],
        [b"command", json.dumps({**good, "schema": 0}).encode()],
        [b"command", json.dumps({**good, "action": [0.0, 0.0, 0.0]}).encode()],  # length
        [b"command", json.dumps({**good, "seq": seq + 1000}).encode()],  # future
        [b"ready", json.dumps(make_message("ready", "controller",
                                           env_id="nmpc_gym/Arm-v0")).encode()],  # wrong env
    ]


def test_plant_rejects_and_counts_malformed_commands():
    env_id = "nmpc_gym/MobileRobot-v0"
    endpoints = Endpoints.local("tcp", with_logger=False)
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoints.commands)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.measurements)
    result: dict = {}

    def plant() -> None:
        result.update(run_plant(PlantSettings(env_id, 1.0, rate_scale=2.0,
                                              startup_timeout=60.0), endpoints))

    thread = threading.Thread(target=plant, daemon=True)
    thread.start()
    sent_bad = 0
    try:
        t_end = time.monotonic() + 90.0
        while time.monotonic() < t_end:
            msg = _recv(sub, 0.2)
            if msg is None:
                continue
            if msg["kind"] == "hello":
                pub.send_multipart(encode(make_message("ready", "controller", env_id=env_id)))
            elif msg["kind"] == "measurement":
                if msg["seq"] % 5 == 0:
                    for frames in _garbage(msg["seq"]):
                        pub.send_multipart(frames)
                        sent_bad += 1
                pub.send_multipart(encode(_command(seq=msg["seq"], action=(0.0, 0.0))))
            elif msg["kind"] == "end":
                break
        thread.join(10.0)
    finally:
        pub.close(0)
        sub.close(0)
        ctx.term()
    assert not thread.is_alive() and result, "the plant did not finish"
    assert result["steps"] == 100
    assert result["rejected_messages"] == sent_bad > 0
    assert result["commands_received"] >= 90  # the valid ones still arrive


def test_controller_and_logger_reject_and_count_malformed_measurements(tmp_path):
    env_id = "nmpc_gym/MobileRobot-v0"
    endpoints = Endpoints.local("tcp")
    obs_dim = gym.make(env_id).observation_space.shape[0]
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoints.measurements)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.commands)
    sub.connect(endpoints.logger)
    results: dict = {}
    threads = [
        threading.Thread(target=lambda: results.update(controller=run_controller(
            ControllerSettings(env_id, "baseline", startup_timeout=60.0), endpoints)),
            daemon=True),
        threading.Thread(target=lambda: results.update(logger=run_logger(
            LoggerSettings(tmp_path / "bad.jsonl", env_id, end_grace=0.5,
                           startup_timeout=60.0), endpoints)), daemon=True),
    ]
    for t in threads:
        t.start()
    hello = make_message("hello", "plant", env_id=env_id, dt=0.02, wall_dt=0.02,
                         obs_dim=obs_dim, nu=2)
    obs = gym.make(env_id).reset(seed=0)[0]
    bad = [
        [b"measurement", b"\x00\x01"],
        [b"measurement", json.dumps({**make_message(
            "measurement", "plant", seq=1, obs=[0.0] * obs_dim, episode=0,
            episode_start=False, sim_time=0.0, safe=False), "schema": 2}).encode()],
        [b"measurement", json.dumps(make_message(
            "measurement", "plant", seq=1, obs=[0.0] * 3, episode=0, episode_start=False,
            sim_time=0.0, safe=False)).encode()],  # wrong length: only the controller knows
    ]
    answered = []
    try:
        ready = set()
        t_end = time.monotonic() + 90.0
        while len(ready) < 2 and time.monotonic() < t_end:
            pub.send_multipart(encode(hello))
            msg = _recv(sub, 0.05)
            if msg is not None and msg["kind"] == "ready":
                ready.add(msg["source"])
        assert ready == {"controller", "logger"}
        for seq in range(20):
            for frames in bad:
                pub.send_multipart(frames)
            pub.send_multipart(encode(make_message(
                "measurement", "plant", seq=seq, obs=[float(v) for v in obs], episode=0,
                episode_start=seq == 0, sim_time=seq * 0.02, safe=False)))
            t_next = time.monotonic() + 0.02
            while time.monotonic() < t_next:
                msg = _recv(sub, 0.005)
                if msg is not None and msg["kind"] == "command":
                    answered.append(msg["seq"])
        pub.send_multipart(encode(make_message("end", "plant", summary={"steps": 20})))
        for t in threads:
            t.join(20.0)
    finally:
        pub.close(0)
        sub.close(0)
        ctx.term()
    assert not any(t.is_alive() for t in threads)
    c, lg = results["controller"], results["logger"]
    assert c["rejected_messages"] == 60  # every bad one, counted
    assert c["commands_sent"] == 20 and c["stopped_by"] == "end"
    assert lg["rejected"] == 40  # the logger cannot know the env's observation length
    log = read_log(lg["path"])
    assert log.complete and len(log.of_kind("rejected")) == 40
    assert len(log.of_kind("measurement")) == 40  # 20 good + 20 of the wrong length
    assert len(log.of_kind("command")) == 20


# ---------------------------------------------------------------------- command line
def test_command_line_prints_figures_as_json(tmp_path):
    log = tmp_path / "cli.jsonl"
    out = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.realtime", "--env", "mobile_robot",
         "--policy", "baseline", "--duration", "1", "--rate-scale", "2", "--json",
         "--log", str(log), "--transport", "tcp"],
        capture_output=True, text=True, timeout=240, cwd=Path(__file__).parents[2],
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["steps"] == 100 and figures["log"] == str(log)
    assert figures["env_id"] == "nmpc_gym/MobileRobot-v0"  # the short name, resolved
    for key in ("deadline_misses", "latency_ms", "solve_time_ms", "late_commands",
                "unanswered_measurements", "lost_messages"):
        assert key in figures
    assert any(line.startswith("deadline misses") for line in lines)
    assert read_log(log).complete


def test_command_line_refuses_an_env_that_is_not_a_tracking_env():
    from nmpc_gym.realtime.__main__ import main

    with pytest.raises(SystemExit):
        main(["--env", "CartPole-v1"])
    with pytest.raises(SystemExit):
        main(["--env", "arm", "--import", "no_such_module_xyz"])

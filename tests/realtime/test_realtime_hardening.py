"""The real-time runner under hostile input: deeply nested messages sent to a live plant,
controller and logger, and the command line's early checks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium as gym
import pytest

zmq = pytest.importorskip("zmq", reason="the real-time runner needs the realtime extra")

from nmpc_gym.cli import HelpFormatter  # noqa: E402
from nmpc_gym.realtime import (  # noqa: E402
    ControllerSettings,
    Endpoints,
    LoggerSettings,
    PlantSettings,
    RealtimeRun,
    RunConfig,
    decode,
    encode,
    make_message,
    read_log,
    run_controller,
    run_logger,
    run_plant,
)
from nmpc_gym.realtime.__main__ import build_parser, main  # noqa: E402
from nmpc_gym.realtime.controller import check_policy  # noqa: E402

ENV = "nmpc_gym/MobileRobot-v0"
ROOT = Path(__file__).parents[2]


def _recv(sock, timeout_s: float) -> dict | None:
    if sock.poll(int(timeout_s * 1000)):
        return decode(sock.recv_multipart())
    return None


def _bombs(kind: bytes) -> list[list[bytes]]:
    """Payloads that once crashed a receiver (RecursionError in the JSON parser)."""
    cmd = make_message("command", "controller", seq=0, action=[0.0, 0.0], solve_time=None,
                       compute_time=1e-4, status=None)
    deep_field = json.dumps({**cmd, "action": "X"}).replace('"X"', "[" * 5000 + "]" * 5000)
    return [
        [kind, b"[" * 200_000],  # the 200 kB of nested '['
        [kind, b'{"a":' * 40_000],
        [kind, deep_field.encode()],  # nested inside an otherwise valid message
    ]


def test_a_200_kB_nested_payload_does_not_stop_the_live_plant():
    endpoints = Endpoints.local("tcp", with_logger=False)
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)  # the controller's address: what the plant listens to
    pub.bind(endpoints.commands)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.measurements)
    result: dict = {}
    errors: list[BaseException] = []

    def plant() -> None:
        try:
            result.update(run_plant(PlantSettings(ENV, 1.0, rate_scale=2.0,
                                                  startup_timeout=60.0), endpoints))
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)

    thread = threading.Thread(target=plant, daemon=True)
    thread.start()
    sent_bad, end = 0, None
    try:
        t_end = time.monotonic() + 90.0
        while time.monotonic() < t_end:
            msg = _recv(sub, 0.2)
            if msg is None:
                continue
            if msg["kind"] == "hello":
                pub.send_multipart(encode(make_message("ready", "controller", env_id=ENV)))
            elif msg["kind"] == "measurement":
                if msg["seq"] in (10, 50):  # while the run is live
                    for frames in _bombs(b"command"):
                        pub.send_multipart(frames)
                        sent_bad += 1
                pub.send_multipart(encode(make_message(
                    "command", "controller", seq=msg["seq"], action=[0.0, 0.0],
                    solve_time=None, compute_time=1e-4, status=None)))
            elif msg["kind"] == "end":
                end = msg
                break
        thread.join(10.0)
    finally:
        pub.close(0)
        sub.close(0)
        ctx.term()
    assert not errors, errors
    assert not thread.is_alive() and result, "the plant did not finish"
    assert end is not None, "no end message"
    assert end["summary"] == result
    assert result["steps"] == 100
    assert result["rejected_messages"] == sent_bad == 6
    assert any("nested" in reason for reason in result["rejected_reasons"])
    assert result["commands_received"] >= 90  # the valid ones still arrive


def test_nested_payloads_do_not_stop_the_controller_and_logger(tmp_path):
    endpoints = Endpoints.local("tcp")
    env = gym.make(ENV)
    obs_dim = env.observation_space.shape[0]
    obs = [float(v) for v in env.reset(seed=0)[0]]
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)  # the plant's address
    pub.bind(endpoints.measurements)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.commands)
    sub.connect(endpoints.logger)
    results: dict = {}
    threads = [
        threading.Thread(target=lambda: results.update(controller=run_controller(
            ControllerSettings(ENV, "baseline", startup_timeout=60.0), endpoints)),
            daemon=True),
        threading.Thread(target=lambda: results.update(logger=run_logger(
            LoggerSettings(tmp_path / "bombs.jsonl", ENV, end_grace=0.5,
                           startup_timeout=60.0), endpoints)), daemon=True),
    ]
    for t in threads:
        t.start()
    hello = make_message("hello", "plant", env_id=ENV, dt=0.02, wall_dt=0.02,
                         obs_dim=obs_dim, nu=2)
    try:
        ready: set[str] = set()
        t_end = time.monotonic() + 90.0
        while len(ready) < 2 and time.monotonic() < t_end:
            pub.send_multipart(encode(hello))
            msg = _recv(sub, 0.05)
            if msg is not None and msg["kind"] == "ready":
                ready.add(msg["source"])
        assert ready == {"controller", "logger"}
        for seq in range(10):
            for frames in _bombs(b"measurement"):
                pub.send_multipart(frames)
            pub.send_multipart(encode(make_message(
                "measurement", "plant", seq=seq, obs=obs, episode=0, episode_start=seq == 0,
                sim_time=seq * 0.02, safe=False)))
            time.sleep(0.03)
        pub.send_multipart(encode(make_message("end", "plant", summary={"steps": 10})))
        for t in threads:
            t.join(20.0)
    finally:
        pub.close(0)
        sub.close(0)
        ctx.term()
    assert not any(t.is_alive() for t in threads)
    c, lg = results["controller"], results["logger"]
    assert c["rejected_messages"] == 30 and c["stopped_by"] == "end"
    assert c["measurements_received"] == 10 and c["commands_sent"] >= 1
    assert lg["rejected"] == 30 and lg["complete"]
    log = read_log(lg["path"])
    assert log.complete and len(log.of_kind("rejected")) == 30
    assert len(log.of_kind("measurement")) == 10


# ---------------------------------------------------------------------- command line
@pytest.mark.parametrize("argv, expected", [
    (["--duration", "0"], "--duration: must be a finite number > 0, got '0'"),
    (["--duration", "nan"], "--duration: must be a finite number > 0"),
    (["--rate-scale", "-2"], "--rate-scale: must be a finite number > 0"),
    (["--hold-timeout", "-1"], "--hold-timeout: must be an integer >= 0, got -1"),
    (["--seed", "-1"], "--seed: must be an integer >= 0"),
    (["--seed", "1.5"], "--seed: must be an integer >= 0, got '1.5'"),
    (["--catch-up", "-3"], "--catch-up: must be an integer >= 0"),
    (["--extra-delay", "-0.1"], "--extra-delay: must be a finite number >= 0"),
    (["--startup-timeout", "0"], "--startup-timeout: must be a finite number > 0"),
    (["--startup-timeout", "inf"], "--startup-timeout: must be a finite number > 0"),
])
def test_bad_values_are_rejected_by_the_parser(argv, expected, capsys, monkeypatch):
    monkeypatch.setattr(RealtimeRun, "start", _no_process)
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert expected in capsys.readouterr().err


def _no_process(self) -> None:
    raise AssertionError("a process was started")


@pytest.mark.parametrize("policy, expected", [
    ("foo:bar", "cannot import 'foo'"),
    ("os:no_such_function", "'os' has no attribute 'no_such_function'"),
    ("os:sep", "is not callable"),
    ("foo", "unknown policy 'foo'; known: nmpc, nmpc-cg"),
    (":bar", "unknown policy ':bar': neither ALGO:PATH"),
    ("a2c", "a2c needs a model: a2c:PATH"),
])
def test_a_bad_policy_fails_at_once_before_any_process(policy, expected, capsys,
                                                       monkeypatch):
    monkeypatch.setattr(RealtimeRun, "start", _no_process)
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as info:
        main(["--env", "arm", "--policy", policy, "--duration", "1"])
    elapsed = time.perf_counter() - t0
    assert info.value.code == 2
    assert expected in capsys.readouterr().err
    assert elapsed < 1.0, elapsed


def test_the_policy_is_checked_only_where_the_controller_runs():
    check_policy("nmpc", "nmpc_gym/Arm-v0")
    check_policy("baseline", "nmpc_gym/Crane-v0")
    check_policy("tests.realtime.test_realtime_hardening:_no_process", "nmpc_gym/Arm-v0")
    with pytest.raises(TypeError):
        check_policy(3, "nmpc_gym/Arm-v0")


def test_the_api_checks_the_policy_before_starting_processes(tmp_path):
    run = RealtimeRun(RunConfig(ENV, duration=1.0, policy="foo:bar",
                                log_path=tmp_path / "x.jsonl"))
    with pytest.raises(ValueError, match="cannot load the policy factory 'foo:bar'"):
        run.start()
    assert run.processes == {}


def test_command_line_with_a_bad_policy_exits_quickly():
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "nmpc_gym.realtime", "--policy", "foo:bar", "--duration", "1"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    elapsed = time.monotonic() - t0
    assert out.returncode == 2, out.stderr[-2000:]
    assert "cannot load the policy factory 'foo:bar'" in out.stderr
    assert "No module named 'foo'" in out.stderr
    assert elapsed < 30, elapsed  # interpreter and imports; was the 180 s start-up timeout


def test_every_option_has_help_and_shows_its_default():
    parser = build_parser()
    formatter = HelpFormatter("prog")
    shown = {}
    for action in parser._actions:
        if not action.option_strings or action.dest == "help":
            continue
        text = formatter._get_help_string(action) % {"default": action.default}
        assert text and text.strip(), action.option_strings
        if action.default not in (None, []) and action.nargs != 0:
            assert f"default: {action.default}" in text or \
                f"default {action.default}" in text, (action.option_strings, text)
        shown[action.option_strings[0]] = text
    assert shown["--duration"].endswith("(default: 10.0)")
    assert shown["--startup-timeout"].endswith("(default: 180.0)")
    assert shown["--safe-mode"].endswith("(default: hold)")
    assert "(default nmpc_gym/Arm-v0)" in shown["--env"]
    assert "--policy" in parser.format_help()


def test_short_env_names_are_accepted(monkeypatch):
    seen = {}

    def fake_run(config, timeout=None):
        seen["config"] = config
        raise SystemExit(0)

    import nmpc_gym.realtime.runner as runner

    monkeypatch.setattr(runner, "run", fake_run)
    with pytest.raises(SystemExit):
        main(["--env", "arm", "--policy", "baseline", "--duration", "1"])
    assert seen["config"].env_id == "nmpc_gym/Arm-v0"


def test_the_live_plot_skips_signals_of_the_wrong_length():
    import matplotlib

    matplotlib.use("Agg")
    from nmpc_gym.realtime.live_plot import LivePlot

    plot = LivePlot("nmpc_gym/Arm-v0", window=1.0)
    try:
        good = {"kind": "measurement", "seq": 0, "sim_time": 0.0, "obs": [0.1] * 68}
        assert plot.update(good)
        # the logger cannot check the env's lengths: these reach the plot
        assert not plot.update({**good, "obs": [0.1]})
        assert not plot.update({"kind": "step", "seq": 0, "input": [1.0] * 3,
                                "state": [0.0] * 4})
        assert plot.update({"kind": "step", "seq": 0, "input": [1.0, 2.0],
                            "state": [0.0] * 4})
        plot.draw()  # one length per signal: draws
    finally:
        plot.close()


def test_every_name_the_package_exports_resolves():
    import nmpc_gym.realtime as rt

    for name in rt.__all__:
        assert getattr(rt, name) is not None, name

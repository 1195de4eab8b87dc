"""Late commands: the plan a command carries, the plant's choice of input when a command
is late (the plan's rows in order, then the safe action), what the log records of it,
injected controller stalls, and what a 10-sample stall of the crane's controller costs."""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

zmq = pytest.importorskip("zmq", reason="the real-time runner needs the realtime extra")

import nmpc_gym  # noqa: E402, F401
from nmpc_gym.realtime import (  # noqa: E402
    ControllerSettings,
    Endpoints,
    LoggerSettings,
    MessageError,
    PlantSettings,
    RunConfig,
    RunReport,
    decode,
    encode,
    make_message,
    read_log,
    run,
    run_controller,
    run_logger,
    run_plant,
    safe_action,
)
from nmpc_gym.realtime.controller import DelayedPolicy, make_policy, plan_of, split_batch  # noqa: E402
from nmpc_gym.realtime.late import InputChoice  # noqa: E402
from nmpc_gym.realtime.lockstep import run_lockstep  # noqa: E402
from nmpc_gym.realtime.messages import COMMAND_HEADER, MAX_PLAN_ROWS  # noqa: E402
from nmpc_gym.realtime.settings import periodic_pauses  # noqa: E402

ROBOT = "nmpc_gym/MobileRobot-v0"  # 20 ms samples; 10 ms at rate_scale 2
CRANE = "nmpc_gym/Crane-v0"


def _command(seq=3, action=(0.5, -1.0), plan=None, **extra) -> dict:
    fields = dict(seq=seq, action=list(action), solve_time=1e-4, compute_time=2e-4,
                  status="converged", **extra)
    if plan is not None:
        fields["plan"] = plan
    return make_message("command", "controller", **fields)


# ---------------------------------------------------------------------- the message
PLAN = [[0.25, -0.5], [0.125, 1.0], [-1.0, 0.0]]


@pytest.mark.parametrize("binary", [True, False])
def test_a_plan_travels_with_its_command(binary):
    msg = _command(plan=PLAN)
    frames = encode(msg) if binary else [b"command", json.dumps(msg).encode()]
    assert (frames[1][:4] == b"NMB1") is binary
    assert decode(frames) == msg
    # the binary record: header (plan rows in it), then action, plan rows, status
    if binary:
        fields = COMMAND_HEADER.unpack_from(frames[1])
        assert fields[9] == 3 and fields[-1] == 2
        values = np.frombuffer(frames[1], "<f8", 8, COMMAND_HEADER.size)
        np.testing.assert_array_equal(values, [0.5, -1.0, *np.ravel(PLAN)])
        assert len(frames[1]) == COMMAND_HEADER.size + 8 * 8 + len(b"converged")


def test_a_command_without_a_plan_carries_none():
    msg = _command()
    for frames in (encode(msg), [b"command", json.dumps(msg).encode()]):
        assert "plan" not in decode(frames)


@pytest.mark.parametrize("plan, match", [
    ([], "plan"),
    ([[0.1, 0.2, 0.3]], "plan rows of length 3"),
    ([[0.1, 0.2], [0.1]], "all of one length"),
    ([[0.1, float("nan")]], "NaN|plan"),
    ([[0.1, 0.2]] * (MAX_PLAN_ROWS + 1), f"1 to {MAX_PLAN_ROWS} rows"),
    ([0.1, 0.2], "plan"),
    ("rows", "plan"),
    ([[True, 0.2]], "plan"),
])
def test_a_malformed_plan_is_rejected(plan, match):
    payload = json.dumps(_command(plan=plan)).encode()
    with pytest.raises(MessageError, match=match):
        decode([b"command", payload])


def test_a_malformed_binary_plan_is_rejected():
    topic, payload = encode(_command(plan=PLAN))
    rows_at = COMMAND_HEADER.size - 6  # the plan rows field (uint16) before n
    with pytest.raises(MessageError, match="header says"):
        decode([topic, payload[:rows_at] + struct.pack("<H", 4) + payload[rows_at + 2:]])
    with pytest.raises(MessageError, match="plan of 65 rows"):
        decode([topic, payload[:rows_at] + struct.pack("<H", 65) + payload[rows_at + 2:]])
    nan = struct.pack("<d", float("nan"))
    at = COMMAND_HEADER.size + 8 * 3  # inside the plan
    with pytest.raises(MessageError, match="non-finite"):
        decode([topic, payload[:at] + nan + payload[at + 8:]])
    with pytest.raises(ValueError, match="plan must be"):
        encode(_command(plan=[[0.1, 0.2, 0.3]]))


def test_a_step_says_which_input_was_applied():
    step = make_message("step", "plant", seq=3, command_seq=2, action=[0.1], input=[0.1],
                        state=[0.0], reference=[0.0], tracking_error=[0.0], reward=0.0,
                        deadline_met=False, held=False, safe=False, terminated=False,
                        truncated=False, termination=None, lateness=0.0, applied="plan",
                        plan_row=1)
    assert decode(encode(step)) == step
    for field, bad in (("applied", "late"), ("plan_row", -2), ("plan_row", 1.5)):
        with pytest.raises(MessageError, match=field):
            decode(encode({**step, field: bad}))


# ---------------------------------------------------------------------- the choice
def _rows(seq: int, n: int = 3) -> np.ndarray:
    """A plan whose row k - 1 encodes (seq, k): [seq / 100, k / 10]."""
    return np.array([[seq / 100, k / 10] for k in range(1, n + 1)])


def test_the_plan_rows_are_applied_in_order_then_its_last_row_held_then_safe():
    c = InputChoice(2, "plan", hold_timeout=2)
    assert c.choose(0).applied == "safe"  # before any command
    c.take(1, [0.01, 0.0], _rows(1))
    out = [c.choose(j) for j in range(1, 9)]
    assert [o.applied for o in out] == ["command", "plan", "plan", "plan", "hold", "hold",
                                        "safe", "safe"]
    assert [o.plan_row for o in out] == [0, 1, 2, 3, -1, -1, -1, -1]
    np.testing.assert_array_equal(out[0].action, [0.01, 0.0])
    for k in (1, 2, 3):
        np.testing.assert_array_equal(out[k].action, [0.01, k / 10])
    np.testing.assert_array_equal(out[4].action, _rows(1)[-1])  # the last row, held
    assert out[6].action is None and out[6].command_seq == -1
    c.take(9, [0.09, 0.0], _rows(9))  # commands again: back on command
    assert c.choose(9).applied == "command"


def test_without_hold_the_safe_action_follows_the_plan_at_once():
    c = InputChoice(2, "plan", hold_timeout=0)
    c.take(0, [0.0, 0.0], _rows(0, 2))
    assert [c.choose(j).applied for j in range(5)] == ["command", "plan", "plan", "safe",
                                                       "safe"]


def test_a_late_command_gives_its_plan_row_for_the_sample():
    """A command computed for sample 5 that arrives during sample 7: its row 2."""
    c = InputChoice(2, "plan", hold_timeout=1)
    c.take(4, [0.04, 0.0], _rows(4))
    assert c.choose(4).applied == "command"
    assert c.choose(5).plan_row == 1 and c.choose(6).plan_row == 2
    c.take(5, [0.05, 0.0], _rows(5))  # late
    got = c.choose(7)
    assert (got.applied, got.command_seq, got.plan_row) == ("plan", 5, 2)
    np.testing.assert_array_equal(got.action, [0.05, 0.2])
    c.take(6, [0.06, 0.0], _rows(6))  # so late that its plan is spent: hold its last row
    got = c.choose(10)
    assert (got.applied, got.command_seq) == ("hold", 6)
    np.testing.assert_array_equal(got.action, _rows(6)[-1])
    assert c.choose(11).applied == "safe"


def test_hold_mode_and_a_command_without_a_plan_hold_as_before():
    for late, plan in (("hold", _rows(0)), ("plan", None)):
        c = InputChoice(2, late, hold_timeout=2)
        c.take(0, [0.3, -0.3], plan)
        out = [c.choose(j) for j in range(5)]
        assert [o.applied for o in out] == ["command", "hold", "hold", "safe", "safe"]
        np.testing.assert_array_equal(out[2].action, [0.3, -0.3])
        c.take(3, [0.1, 0.1], plan)  # a late command: its action as it stands
        got = c.choose(5)
        assert got.applied == "command"
        np.testing.assert_array_equal(got.action, [0.1, 0.1])


@pytest.mark.parametrize("late", ["plan", "hold"])
def test_a_command_is_not_carried_into_the_next_episode(late):
    c = InputChoice(2, late, hold_timeout=5)
    c.take(0, [0.0, 0.0], _rows(0))
    assert c.choose(0).applied == "command" and c.choose(1).applied in ("plan", "hold")
    c.take(1, [0.0, 0.0], _rows(1))  # the old episode's last command, not applied yet
    c.new_episode(2)
    assert [c.choose(j).applied for j in (2, 3)] == ["safe", "safe"]
    c.take(3, [0.1, 0.1], _rows(3))  # the new episode's first (late) command
    assert c.choose(4).applied == ("plan" if late == "plan" else "command")


def test_the_choice_refuses_what_it_cannot_use():
    c = InputChoice(2)
    c.take(3, [0.0, 0.0])
    with pytest.raises(ValueError, match="not newer"):
        c.take(2, [0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        c.take(4, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="plan must have shape"):
        c.take(5, [0.0, 0.0], [[0.0]])
    with pytest.raises(ValueError, match="before the newest"):
        c.choose(2)
    with pytest.raises(ValueError, match="late must be"):
        InputChoice(2, "extrapolate")
    with pytest.raises(ValueError, match="nu"):
        InputChoice(0)


def test_the_settings_check_the_new_options():
    with pytest.raises(ValueError, match="late must be one of"):
        PlantSettings(ROBOT, 1.0, late="later")
    with pytest.raises(ValueError, match="plan_rows must be <= 64"):
        ControllerSettings(ROBOT, "zero", plan_rows=65)
    with pytest.raises(TypeError, match="plan_rows must be an int"):
        ControllerSettings(ROBOT, "zero", plan_rows=2.0)
    with pytest.raises(ValueError, match="increasing order"):
        ControllerSettings(ROBOT, "zero", pauses=((5, 2), (5, 3)))
    with pytest.raises(ValueError, match="samples >= 1"):
        ControllerSettings(ROBOT, "zero", pauses=((5, 0),))
    with pytest.raises(TypeError, match="pairs"):
        ControllerSettings(ROBOT, "zero", pauses=(5, 2))
    with pytest.raises(ValueError, match="catch_up_budget must be >= 0"):
        ControllerSettings(ROBOT, "zero", catch_up_budget=-1.0)
    assert ControllerSettings(ROBOT, "zero", pauses=[[5, 2]]).pauses == ((5, 2),)
    assert periodic_pauses(500, 10, 1600) == ((500, 10), (1000, 10), (1500, 10))
    with pytest.raises(ValueError, match="overlap"):
        periodic_pauses(10, 10, 100)
    with pytest.raises(ValueError, match="steps must be an int >= 1"):
        run_lockstep(CRANE, 0)
    with pytest.raises(ValueError, match="late must be one of"):
        run_lockstep(CRANE, 10, late="never")


def test_the_controller_splits_a_batch_as_documented():
    assert split_batch(1, 5) == (0, 0)
    assert split_batch(11, 20) == (0, 10)
    assert split_batch(11, 5) == (5, 5)
    assert split_batch(11, 0) == (10, 0)
    assert split_batch(11, 20, episode_start=True) == (10, 0)  # afresh at the newest


def test_the_plan_sent_is_the_policy_s_plan_after_its_action():
    env = gym.make(CRANE)
    policy = make_policy("nmpc", env)
    assert plan_of(policy, 32) is None  # no call yet
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, episode_start=np.array([True]))
    full = policy.planned_actions()
    np.testing.assert_allclose(full[0], np.ravel(action), atol=1e-6)
    plan = plan_of(policy, 32)
    assert len(plan) == full.shape[0] - 1 == 9  # horizon 10: 9 rows after the action
    np.testing.assert_allclose(plan, full[1:], atol=1e-6)
    assert plan_of(policy, 4) == plan[:4]
    assert plan_of(policy, 0) is None
    assert plan_of(DelayedPolicy(policy, 0.0), 2) == plan[:2]
    zero = make_policy("zero", env)
    zero.predict(obs)
    assert plan_of(zero, 32) is None  # no plan: no rows sent


# ---------------------------------------------------------------------- the plant process
class _Peers:
    """A scripted controller: binds the commands address, listens to the plant."""

    def __init__(self, endpoints: Endpoints) -> None:
        self.ctx = zmq.Context()
        self.pub = self.ctx.socket(zmq.PUB)
        self.pub.bind(endpoints.commands)
        self.sub = self.ctx.socket(zmq.SUB)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.connect(endpoints.measurements)

    def send(self, kind: str, **fields) -> None:
        self.pub.send_multipart(encode(make_message(kind, "controller", **fields)))

    def messages(self, seconds: float = 120.0):
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            if self.sub.poll(200):
                yield decode(self.sub.recv_multipart())

    def close(self) -> None:
        self.pub.close(0)
        self.sub.close(0)
        self.ctx.term()


def _thread(results: dict, name: str, fn) -> threading.Thread:
    def target() -> None:
        try:
            results[name] = fn()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            results[f"{name}_error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t


def _plan_row(seq: int, k: int) -> list[float]:
    """Row k of the scripted plan of the command for ``seq``: an action that names both."""
    return [round(seq / 100, 6), round(k / 10 - 0.5, 6)]


LAST, SKIPPED, ROWS, HOLD = 20, 15, 4, 2


def test_the_plant_applies_the_plan_rows_in_order_then_the_safe_action(tmp_path):
    """A scripted controller answers measurements 0..20 (not 15) with commands whose plan
    rows name their command and row, then the command for 15 (stale: older than 20), then
    nothing: the plant applies row 1 of 14's plan at 15, then 20's rows 1..4 in order,
    holds row 4 for ``hold_timeout`` samples, then the safe action; the log has it all."""
    endpoints = Endpoints.local("tcp")
    peers = _Peers(endpoints)
    results: dict = {}
    log_path = tmp_path / "late.jsonl"
    logger = _thread(results, "logger", lambda: run_logger(
        LoggerSettings(log_path, ROBOT, startup_timeout=60.0, idle_timeout=5.0), endpoints))
    plant = _thread(results, "plant", lambda: run_plant(
        PlantSettings(ROBOT, 0.6, rate_scale=2.0, hold_timeout=HOLD, startup_timeout=60.0),
        endpoints))
    try:
        for msg in peers.messages():
            if msg["kind"] == "hello":
                peers.send("ready", env_id=ROBOT)
            elif msg["kind"] == "measurement" and msg["seq"] <= LAST:
                seq = msg["seq"]
                if seq != SKIPPED:
                    peers.send("command", seq=seq, action=_plan_row(seq, 0),
                               solve_time=None, compute_time=1e-4, status=None,
                               plan=[_plan_row(seq, k) for k in range(1, ROWS + 1)])
                if seq == LAST:  # too late to be applied: older than 20
                    peers.send("command", seq=SKIPPED, action=[0.9, 0.9], solve_time=None,
                               compute_time=1e-4, status=None, plan=[[0.9, 0.9]])
            elif msg["kind"] == "end":
                break
        plant.join(10.0)
        logger.join(20.0)
    finally:
        peers.close()
    assert "plant_error" not in results and "logger_error" not in results, results
    p = results["plant"]
    assert p["steps"] == 60 and p["stale_commands"] == 1 and p["late"] == "plan"
    log = read_log(log_path)
    steps = {s["seq"]: s for s in log.of_kind("step")}
    assert sorted(steps) == list(range(60))
    base = gym.make(ROBOT).unwrapped
    for j, s in steps.items():
        if s["applied"] in ("command", "plan"):  # the action names its command and row
            assert s["action"] == _plan_row(s["command_seq"], s["plan_row"]), s
            assert s["command_seq"] + s["plan_row"] == j  # aligned to its sample
            assert s["command_seq"] != SKIPPED
    assert any(s["applied"] == "command" for s in steps.values())
    # no command for 15: row 1 of 14's plan (when 14's command came in time)
    if steps[14]["applied"] == "command":
        assert (steps[SKIPPED]["applied"], steps[SKIPPED]["plan_row"]) == ("plan", 1)
    # after the last command applied (20's, unless the machine delayed it past its
    # plan): its rows in order, its last row held, then safe
    last = max(s["command_seq"] for s in steps.values())
    assert LAST - ROWS <= last <= LAST
    first = min(j for j, s in steps.items() if s["command_seq"] == last)
    assert [steps[j]["plan_row"] for j in range(first, last + ROWS + 1)] == \
        list(range(first - last, ROWS + 1))
    for j in range(last + ROWS + 1, last + ROWS + 1 + HOLD):
        assert steps[j]["applied"] == "hold" and steps[j]["held"]
        assert steps[j]["action"] == _plan_row(last, ROWS)
    after = [steps[j] for j in range(last + ROWS + 1 + HOLD, 60)]
    assert len(after) >= 20
    assert all(s["applied"] == "safe" and s["safe"] and s["command_seq"] == -1
               for s in after)
    prev = steps[after[-1]["seq"] - 1]  # the robot's safe action is stop
    np.testing.assert_allclose(after[-1]["action"], safe_action(base, np.array(prev["state"])),
                               atol=1e-9)
    # the summary counts what the log records
    counted = {a: sum(s["applied"] == a for s in steps.values())
               for a in ("command", "plan", "hold", "safe")}
    assert p["applied_inputs"] == counted
    rows = {}
    for s in steps.values():
        if s["applied"] == "plan":
            rows[str(s["plan_row"])] = rows.get(str(s["plan_row"]), 0) + 1
    assert p["plan_rows_applied"] == rows
    samples = log.footer["samples"]
    assert samples["applied"] == counted and samples["plan_rows"] == rows
    assert samples["steps"] == 60
    assert samples["deadline_misses"] == p["deadline_misses"] == \
        sum(not s["deadline_met"] for s in steps.values())
    assert p["held_steps"] == counted["hold"] and p["safe_steps"] == counted["safe"]


def test_the_controller_pauses_as_injected_and_a_policy_without_plan_sends_none():
    """A scripted plant publishes 40 measurements every 10 ms; the controller (the
    robot's baseline: no plan) sleeps 5 samples at measurement 10 and then answers the
    newest; no command answers 10..13."""
    endpoints = Endpoints.local("tcp", with_logger=False)
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoints.measurements)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.commands)
    results: dict = {}
    ctrl = _thread(results, "controller", lambda: run_controller(
        ControllerSettings(ROBOT, "baseline", pauses=((10, 5),), startup_timeout=60.0,
                           idle_timeout=2.0), endpoints))
    env = gym.make(ROBOT)
    obs, _ = env.reset(seed=0)
    commands = []

    def send(kind, **fields):
        pub.send_multipart(encode(make_message(kind, "plant", **fields)))

    try:
        t_end = time.monotonic() + 90
        while time.monotonic() < t_end:  # the handshake
            send("hello", env_id=ROBOT, dt=0.02, wall_dt=0.01, obs_dim=int(obs.shape[0]),
                 nu=2)
            if sub.poll(50) and decode(sub.recv_multipart())["kind"] == "ready":
                break
        t0 = time.monotonic()
        for k in range(40):
            while time.monotonic() < t0 + 0.01 * k:
                while sub.poll(0):
                    commands.append(decode(sub.recv_multipart()))
                time.sleep(0.0005)
            send("measurement", seq=k, obs=[float(v) for v in obs], episode=0,
                 episode_start=k == 0, sim_time=0.02 * k, safe=False)
        t_stop = time.monotonic() + 0.5
        while time.monotonic() < t_stop:
            while sub.poll(10):
                commands.append(decode(sub.recv_multipart()))
        send("end", summary={})
        ctrl.join(10.0)
    finally:
        pub.close(0)
        sub.close(0)
        ctx.term()
    c = results["controller"]
    answered = [m["seq"] for m in commands if m["kind"] == "command"]
    assert not any(m for m in commands if m["kind"] == "command" and "plan" in m)
    assert c["injected_pauses"] == 1 and c["injected_pause_s"] == pytest.approx(0.05)
    assert c["commands_with_plan"] == 0
    assert not set(answered) & set(range(10, 14))  # asleep from 10 for 5 samples
    assert set(range(10)) <= set(answered) and max(answered) == 39
    assert c["caught_up_measurements"] >= 4  # 10..13 went to the policy after the sleep


def test_the_report_shows_which_inputs_were_applied():
    plant = {"env_id": CRANE, "dt": 0.002, "wall_dt": 0.002, "rate_scale": 1.0,
             "steps": 1000, "deadline_misses": 12, "deadline_miss_rate": 0.012,
             "episodes": 1, "late": "plan",
             "applied_inputs": {"command": 988, "plan": 10, "hold": 1, "safe": 1},
             "plan_rows_applied": {"1": 2, "9": 1}}
    report = RunReport(plant=plant, controller={"policy": "nmpc", "injected_pauses": 1},
                       logger={"path": "x.jsonl", "complete": True, "lost": {}},
                       log_path=Path("x.jsonl"), exit_codes={}, errors={})
    f = report.figures()
    assert f["applied_inputs"] == plant["applied_inputs"] and f["late"] == "plan"
    line = next(x for x in report.format().splitlines() if x.startswith("applied inputs"))
    assert "command 988, plan (rows 1-9) 10, hold 1, safe 1" in line
    assert "late: plan" in line and "1 injected pause(s)" in line


def test_the_command_line_takes_the_late_options(monkeypatch):
    import nmpc_gym.realtime.runner as runner
    from nmpc_gym.realtime.__main__ import build_parser, main

    args = build_parser().parse_args(["--late", "hold", "--plan-rows", "4", "--pause",
                                      "500:10", "--pause", "1500:10"])
    assert (args.late, args.plan_rows, args.pauses) == ("hold", 4, [(500, 10), (1500, 10)])
    for bad in (["--pause", "500"], ["--pause", "a:b"], ["--pause", "5:0"],
                ["--late", "never"], ["--plan-rows", "65"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(bad)
    seen = {}

    def fake_run(config, timeout=None):
        seen["config"] = config
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run", fake_run)
    with pytest.raises(KeyboardInterrupt):
        main(["--env", "mobile_robot", "--policy", "baseline", "--late", "hold",
              "--pause", "50:3"])
    config = seen["config"]
    assert config.late == "hold" and config.pauses == ((50, 3),)
    assert config.plant_settings().late == "hold"
    assert config.controller_settings().pauses == ((50, 3),)


# ---------------------------------------------------------------------- a real run
def test_a_paused_nmpc_controller_is_bridged_by_its_plan(tmp_path):
    """The three processes, crane NMPC at 8 ms per sample (rate 1/4, so the machine's own
    stalls rarely matter), controller paused 10 samples at measurement 150: its commands
    carry 9 plan rows, the plant applies them (the values the log's commands carry) and
    the run's counts agree with the log."""
    report = run(RunConfig(CRANE, duration=2.0, rate_scale=0.25, pauses=((150, 10),),
                           log_path=tmp_path / "pause.jsonl"))
    assert report.ok, report.errors
    p, c = report.plant, report.controller
    assert c["injected_pauses"] == 1 and c["commands_with_plan"] == c["commands_sent"]
    log = read_log(report.log_path)
    commands = {m["seq"]: m for m in log.of_kind("command")}
    assert all(len(m["plan"]) == 9 and len(m["plan"][0]) == 2 for m in commands.values())
    steps = log.of_kind("step")
    plan_steps = [s for s in steps if s["applied"] == "plan"]
    assert max(s["plan_row"] for s in plan_steps) >= 8  # the pause: deep into the plan
    for s in plan_steps:
        row = commands[s["command_seq"]]["plan"][s["plan_row"] - 1]
        np.testing.assert_allclose(s["action"], np.clip(row, -1, 1), atol=1e-12)
        assert s["command_seq"] + s["plan_row"] == s["seq"]
    # asleep from measurement 150 for 80 ms: nothing computed from 150 on is applied
    # before sample 160 (the plan of an earlier command bridges it)
    by_seq = {s["seq"]: s for s in steps}
    assert all(by_seq[j]["command_seq"] < 150 for j in range(150, 160))
    assert any(by_seq[j]["applied"] == "plan" for j in range(150, 160))
    assert log.footer["samples"]["applied"] == p["applied_inputs"]
    assert sum(p["applied_inputs"].values()) == p["steps"] == 250
    assert report.figures()["applied_inputs"] == p["applied_inputs"]


# ---------------------------------------------------------------------- the acceptance test
PAUSE_AT, PAUSE = 500, 10  # 1 s into the crane's default move (0.1 s to 2.1 s)


@pytest.fixture(scope="module")
def crane_runs():
    steps = 1500  # one episode: the whole move and its end
    return {"none": run_lockstep(CRANE, steps),
            "plan": run_lockstep(CRANE, steps, pauses=((PAUSE_AT, PAUSE),)),
            "hold": run_lockstep(CRANE, steps, pauses=((PAUSE_AT, PAUSE),), late="hold")}


def test_a_ten_sample_controller_pause_costs_the_crane_little_and_never_its_load(crane_runs):
    """Lock step (no clock: the result is the pause's, not the machine's): a controller
    that sleeps 10 samples in the middle of the move costs less than 2x the tracking RMSE
    of the same run without the pause, and the episode does not terminate (no slack or
    pushing rope, load in the workspace: the crane's terminations)."""
    none, plan = crane_runs["none"], crane_runs["plan"]
    assert none.terminations == {} and none.counts["command"] == 1500
    assert plan.terminations == {}, plan.terminations
    assert plan.episodes == none.episodes == 2  # truncated at 3 s, with the last sample
    assert plan.rms_tracking_error < 2.0 * none.rms_tracking_error, \
        (plan.rms_tracking_error, none.rms_tracking_error)
    # what bridged it: plan rows 1..9 of the command for 499, then its last row held
    bridge = slice(PAUSE_AT, PAUSE_AT + PAUSE)
    assert list(plan.plan_row[bridge]) == [*range(1, 10), -1]
    assert plan.applied[bridge] == ("plan",) * 9 + ("hold",)
    assert plan.applied[PAUSE_AT + PAUSE] == "command" and plan.unanswered == PAUSE
    assert plan.counts == {"command": 1490, "plan": 9, "hold": 1, "safe": 0}


def test_holding_the_command_instead_costs_more(crane_runs):
    """The comparison: late="hold" holds the command of 499 for 5 samples and applies the
    safe action for the other 5: the same pause costs more than with the plan."""
    none, plan, hold = crane_runs["none"], crane_runs["plan"], crane_runs["hold"]
    assert hold.counts == {"command": 1490, "plan": 0, "hold": 5, "safe": 5}
    assert hold.rms_tracking_error > plan.rms_tracking_error
    assert hold.rms_tracking_error > 2.0 * none.rms_tracking_error
    # the plan's rows are what the NMPC planned, not its last action repeated
    held = hold.actions[PAUSE_AT:PAUSE_AT + 5]
    assert np.allclose(held, held[0])
    assert not np.allclose(plan.actions[PAUSE_AT:PAUSE_AT + 9], plan.actions[PAUSE_AT])

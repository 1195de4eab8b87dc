"""The plant tells the controller which action really drove it (``applied_action`` in each
measurement), and the controller tells its policy's estimator where that was not the
policy's own answer (a plan row, a held or safe input): without it the NMPC's EKF predicts
with inputs that never reached the plant, its disturbance estimate absorbs the
difference and the NMPC fights it after every stall."""

from __future__ import annotations

import json
import os
import struct

import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import nmpc_gym  # noqa: E402, F401
from nmpc_gym.realtime import RunConfig, read_log, run  # noqa: E402
from nmpc_gym.realtime.controller import DelayedPolicy, tell_applied  # noqa: E402
from nmpc_gym.realtime.lockstep import run_lockstep  # noqa: E402
from nmpc_gym.realtime.messages import (  # noqa: E402
    MEASUREMENT_HEADER,
    MessageError,
    decode,
    encode,
    make_message,
)

CRANE = "nmpc_gym/Crane-v0"


def _measurement(**extra) -> dict:
    return make_message("measurement", "plant", seq=7, obs=[0.1, -0.2, 0.3], episode=0,
                        episode_start=False, sim_time=0.014, safe=False, **extra)


# ---------------------------------------------------------------------- the message
@pytest.mark.parametrize("binary", [True, False])
def test_the_applied_action_travels_with_the_measurement(binary):
    msg = _measurement(applied_action=[0.25, -1.0])
    frames = encode(msg) if binary else [b"measurement", json.dumps(msg).encode()]
    assert decode(frames) == msg
    if binary:  # header (its length in it), then the observation, then the action
        fields = MEASUREMENT_HEADER.unpack_from(frames[1])
        assert fields[10] == 2 and fields[11] == 3
        values = np.frombuffer(frames[1], "<f8", 5, MEASUREMENT_HEADER.size)
        np.testing.assert_array_equal(values, [0.1, -0.2, 0.3, 0.25, -1.0])
        assert len(frames[1]) == MEASUREMENT_HEADER.size + 8 * 5


def test_a_measurement_without_it_is_as_before():
    msg = _measurement()
    topic, payload = encode(msg)
    assert MEASUREMENT_HEADER.unpack_from(payload)[10] == 0  # the former padding: zero
    assert len(payload) == MEASUREMENT_HEADER.size + 8 * 3
    assert "applied_action" not in decode([topic, payload])


def test_a_malformed_applied_action_is_rejected():
    topic, payload = encode(_measurement(applied_action=[0.25, -1.0]))
    at = MEASUREMENT_HEADER.size - 6  # the applied action's length (uint16) before n
    with pytest.raises(MessageError, match="header says"):
        decode([topic, payload[:at] + struct.pack("<H", 3) + payload[at + 2:]])
    nan = struct.pack("<d", float("nan"))
    end = len(payload)
    with pytest.raises(MessageError, match="non-finite"):
        decode([topic, payload[:end - 8] + nan])
    for bad, match in (([], "applied_action"), (["x"], "applied_action"),
                       ([float("inf")], "non-finite"), (0.5, "applied_action")):
        with pytest.raises(MessageError, match=match):
            decode([b"measurement", json.dumps(_measurement(applied_action=bad)).encode()])


# ---------------------------------------------------------------------- telling the policy
class _Recorder:
    def __init__(self):
        self.told = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(2), None

    def set_applied_action(self, action):
        self.told.append(np.asarray(action))


def test_the_policy_is_told_only_another_action_than_its_answer():
    pol = _Recorder()
    assert not tell_applied(pol, (6, [0.5, -0.25]), 7, np.float32([0.5, -0.25]))
    # the same action as the env gets it (float32): not another one
    assert not tell_applied(pol, (6, [0.1, 0.2]), 7, np.float32([0.1, 0.2]).astype(np.float64))
    assert tell_applied(pol, (6, [0.5, -0.25]), 7, [0.5, 0.0])
    assert tell_applied(DelayedPolicy(pol, 0.0), (6, [0.5, -0.25]), 7, [0.4, -0.25])
    assert [t.tolist() for t in pol.told] == [[0.5, 0.0], [0.4, -0.25]]
    assert not tell_applied(object(), (6, [0.5]), 7, [0.0])  # a policy that cannot be told
    # no answer for the sample before (skipped, or predict raised), or nothing applied
    assert not tell_applied(pol, (5, [0.5, -0.25]), 7, [0.5, 0.0])
    assert not tell_applied(pol, None, 7, [0.5, 0.0])
    assert not tell_applied(pol, (6, [0.5, -0.25]), 7, None)
    assert len(pol.told) == 2


def test_the_nmpc_is_told_the_plan_rows_of_a_stall_in_lock_step():
    """Lock step, the crane's NMPC stalled 10 samples at 500 (plan rows 1-9 then one held):
    every catch-up answer and the newest were followed by another applied action than
    their own, and the policy was told each time; without stalls, never."""
    told = run_lockstep(CRANE, 600, pauses=((500, 10),))
    assert told.applied_told == 10
    assert run_lockstep(CRANE, 600).applied_told == 0
    untold = run_lockstep(CRANE, 600, pauses=((500, 10),), tell_applied=False)
    assert untold.applied_told == 0
    np.testing.assert_array_equal(told.actions[:510], untold.actions[:510])  # up to then


@pytest.fixture(scope="module")
def arm_runs():
    """The arm's NMPC + adaptive EKF, two 10-sample stalls (lock step: no clock)."""
    pauses = ((100, 10), (250, 10))
    return {"none": run_lockstep("arm", 400, policy="nmpc-adaptive"),
            **{(late, tell): run_lockstep("arm", 400, policy="nmpc-adaptive", pauses=pauses,
                                          late=late, tell_applied=tell)
               for late in ("plan", "hold") for tell in (True, False)}}


@pytest.mark.parametrize("late", ["plan", "hold"])
def test_a_stall_costs_the_arm_little_when_its_ekf_is_told(arm_runs, late):
    """Told the applied inputs, the two stalls cost the arm's tracking RMSE less than
    1.25x the run without stalls, with the plan or holding; not told, the EKF's
    disturbance estimate absorbs the plan rows (or the held and safe inputs) and the
    NMPC fights it: more than 1.4x the told run's error."""
    none = arm_runs["none"].rms_tracking_error
    told, untold = arm_runs[(late, True)], arm_runs[(late, False)]
    assert told.applied_told == 20 and told.terminations == {}
    assert told.rms_tracking_error < 1.25 * none, (told.rms_tracking_error, none)
    assert untold.rms_tracking_error > 1.4 * told.rms_tracking_error, \
        (untold.rms_tracking_error, told.rms_tracking_error)


# ---------------------------------------------------------------------- the processes
def test_the_processes_carry_the_applied_action_and_tell_the_nmpc(tmp_path):
    """The three processes, the crane's NMPC at rate 1/4 paused 10 samples at 150: the
    measurements in the log carry the action of the step before them, and the
    controller told its NMPC about the plan rows the plant applied in the stall."""
    report = run(RunConfig(CRANE, duration=2.0, rate_scale=0.25, pauses=((150, 10),),
                           log_path=tmp_path / "applied.jsonl"))
    assert report.ok, report.errors
    c = report.controller
    assert c["injected_pauses"] == 1
    # at least the stall's: each measurement caught up after it followed a plan row
    assert c["applied_inputs_told"] >= min(9, c["caught_up_measurements"]) >= 1
    assert report.figures()["applied_inputs_told"] == c["applied_inputs_told"]
    assert f"applied inputs told to the policy {c['applied_inputs_told']}" in report.format()
    log = read_log(report.log_path)
    steps = {s["seq"]: s for s in log.of_kind("step")}
    measurements = log.of_kind("measurement")
    assert len(measurements) > 200  # (the logger may miss some on a loaded machine)
    for m in measurements:
        if m["seq"] == 0 or m["episode_start"]:
            assert "applied_action" not in m
        elif m["seq"] - 1 in steps:
            np.testing.assert_array_equal(
                m["applied_action"], np.float32(steps[m["seq"] - 1]["action"]))

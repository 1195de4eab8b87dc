"""Property-based tests of the message checks: whatever the bytes, :func:`decode` returns a
valid message or raises :class:`MessageError`, never anything else."""

from __future__ import annotations

import json
import time

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from nmpc_gym.realtime.messages import (
    BINARY_KINDS,
    COMMAND_HEADER,
    FIELDS,
    KINDS,
    MAX_DEPTH,
    MAX_PAYLOAD_BYTES,
    MEASUREMENT_HEADER,
    SCHEMA_VERSION,
    MessageError,
    decode,
    encode,
    make_message,
    nesting_depth,
)

SETTINGS = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

json_scalars = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
                | st.text(max_size=20))
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=5),
    max_leaves=30,
)
#: Strings full of the characters the nesting scan must skip inside strings.
tricky_text = st.text(alphabet='[]{}"\\ a\n\u00e9', max_size=40)
tricky_values = st.recursive(
    st.none() | st.integers() | tricky_text,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(tricky_text, inner,
                                                                max_size=4),
    max_leaves=25,
)


def _valid(kind: str) -> dict:
    """A valid message of ``kind``."""
    vec = [0.5, -1.0]
    fields = {
        "hello": dict(env_id="nmpc_gym/Arm-v0", dt=0.025, wall_dt=0.025, obs_dim=4, nu=2),
        "ready": dict(env_id="nmpc_gym/Arm-v0"),
        "measurement": dict(seq=3, obs=vec, episode=0, episode_start=False, sim_time=0.1,
                            safe=False),
        "command": dict(seq=3, action=vec, solve_time=None, compute_time=1e-4,
                        status="converged"),
        "step": dict(seq=3, command_seq=-1, action=vec, input=vec, state=vec, reference=vec,
                     tracking_error=vec, reward=-0.1, deadline_met=True, held=False,
                     safe=False, terminated=False, truncated=False, termination=None,
                     lateness=1e-5),
        "end": dict(summary={"steps": 10, "latency_ms": {"p50": 0.1}}),
    }[kind]
    source = {"hello": "plant", "ready": "controller", "measurement": "plant",
              "command": "controller", "step": "plant", "end": "plant"}[kind]
    return make_message(kind, source, **fields)


def _decodes_or_rejects(frames) -> dict | None:
    """``decode(frames)``: the message, or None when rejected; anything else fails."""
    try:
        msg = decode(frames)
    except MessageError:
        return None
    assert isinstance(msg, dict)
    assert msg["schema"] == SCHEMA_VERSION and msg["kind"] in KINDS
    for name in FIELDS[msg["kind"]]:
        assert name in msg
    again = decode(encode(msg))  # a decoded message is valid as it stands
    if msg["kind"] in BINARY_KINDS:  # a binary record carries the schema's fields only
        msg = {k: msg[k] for k in again}
    assert again == msg
    return msg


def _depth(value) -> int:
    if isinstance(value, list):
        return 1 + max((_depth(v) for v in value), default=0)
    if isinstance(value, dict):
        return 1 + max((_depth(v) for v in value.values()), default=0)
    return 0


@pytest.mark.parametrize("kind", KINDS)
def test_every_valid_kind_decodes(kind):
    msg = _valid(kind)
    assert decode(encode(msg)) == msg


@SETTINGS
@given(st.lists(st.binary(max_size=300), max_size=4))
@example([b"command", b"[" * 200_000])
@example([b"command", b'{"a":' * 50_000])
@example([b"command", b"1" * 5000])
@example([b"command", b"1e999"])
@example([b"command", b'{"schema": 1, "kind": [], "source": {}}'])
@example([b"\xff", b"\xff\xfe"])
def test_arbitrary_bytes_are_decoded_or_rejected(frames):
    _decodes_or_rejects(frames)


@SETTINGS
@given(st.sampled_from(KINDS + ("bogus",)).map(str.encode), json_values)
def test_arbitrary_json_values_are_decoded_or_rejected(topic, value):
    payload = json.dumps(value, allow_nan=True).encode()
    assert _decodes_or_rejects([topic, payload]) is None or isinstance(value, dict)


@SETTINGS
@given(st.sampled_from(KINDS), st.data())
def test_a_message_with_one_field_replaced_is_decoded_or_rejected(kind, data):
    msg = _valid(kind)
    name = data.draw(st.sampled_from(sorted(msg) + ["extra"]))
    msg[name] = data.draw(json_values)
    topic = data.draw(st.sampled_from([kind.encode(), b"command", b""]))
    out = _decodes_or_rejects([topic, json.dumps(msg, allow_nan=True).encode()])
    if out is not None:
        expect = json.loads(json.dumps(msg))
        assert {k: out[k] for k in expect if k in out} == {k: expect[k] for k in out}


@SETTINGS
@given(st.integers(1, 5000), st.sampled_from(["[", '{"a":', '[{"k":']),
       st.booleans(), st.sampled_from(["summary", "action"]))
def test_deeply_nested_fields_are_rejected_beyond_the_limit(depth, opener, closed, field):
    """An ``end`` summary or a command action nested ``depth`` deep (closed or not)."""
    kind = "end" if field == "summary" else "command"
    msg = _valid(kind)
    msg[field] = "PLACEHOLDER"
    closer = {"[": "]", '{"a":': "}", '[{"k":': "}]"}[opener]
    nested = opener * depth + "1" + (closer * depth if closed else "")
    payload = json.dumps(msg).replace('"PLACEHOLDER"', nested).encode()
    assert len(payload) <= MAX_PAYLOAD_BYTES
    out = _decodes_or_rejects([kind.encode(), payload])
    per_level = 2 if opener == '[{"k":' else 1
    if 1 + per_level * depth > MAX_DEPTH:
        assert out is None
    if out is not None:  # a nested summary, or the one valid nesting of an action: [1]
        assert closed and ((field == "summary" and opener == '{"a":')
                           or (field == "action" and opener == "[" and depth == 1))
    elif field == "summary" and closed and opener == '{"a":':
        assert 1 + depth > MAX_DEPTH  # within the limit a nested summary is fine


@SETTINGS
@given(tricky_values)
def test_nesting_depth_is_the_json_depth_whatever_the_strings_hold(value):
    assert nesting_depth(json.dumps(value).encode()) == _depth(value)
    assert nesting_depth(json.dumps(value, ensure_ascii=False).encode()) == _depth(value)


def test_brackets_inside_strings_do_not_count():
    msg = _valid("command")
    msg["status"] = "[" * 150 + '\\"{' * 16  # a valid (if odd) status string
    out = decode(encode(msg))
    assert out["status"] == msg["status"]


@pytest.mark.parametrize("frames", [
    [1, 2], [None, b"{}"], ["command", "{}"], [b"command", 10**9], [b"command"] * 3,
    [b"command", bytearray(b"{}")], [memoryview(b"x"), b"[]"], [],
])
def test_frames_of_the_wrong_type_are_rejected(frames):
    with pytest.raises(MessageError):
        decode(frames)


def test_nesting_of_the_largest_payload_is_rejected_quickly():
    for payload in (b"[" * (MAX_PAYLOAD_BYTES - 1), b'{"a":' * (MAX_PAYLOAD_BYTES // 5),
                    b'"\\' * (MAX_PAYLOAD_BYTES // 2), b"[]" * (MAX_PAYLOAD_BYTES // 2)):
        t0 = time.perf_counter()
        with pytest.raises(MessageError):
            decode([b"command", payload])
        assert time.perf_counter() - t0 < 0.5
    with pytest.raises(MessageError, match="nested .* deep"):
        decode([b"command", b"[" * 200_000])


# ------------------------------------------------------------------ binary records
@pytest.mark.parametrize("kind", BINARY_KINDS)
def test_the_control_path_travels_as_binary_records_of_the_documented_layout(kind):
    msg = _valid(kind)
    topic, payload = encode(msg)
    assert topic == kind.encode() and payload[:4] == b"NMB1"
    header = MEASUREMENT_HEADER if kind == "measurement" else COMMAND_HEADER
    status = b"converged" if kind == "command" else b""
    assert len(payload) == header.size + 8 * 2 + len(status)
    fields = header.unpack_from(payload)
    assert fields[1] == SCHEMA_VERSION and fields[3] == msg["t_wall"]
    assert fields[5] == msg["seq"] and fields[-1] == 2
    import numpy as np

    np.testing.assert_array_equal(np.frombuffer(payload, "<f8", 2, header.size), [0.5, -1.0])
    assert decode([topic, payload]) == msg
    assert decode([topic, json.dumps(msg).encode()]) == msg  # JSON still accepted


def test_binary_command_with_null_solve_time_and_status_round_trips():
    msg = _valid("command")
    msg.update(solve_time=1.5e-4, status=None)
    assert decode(encode(msg)) == msg
    msg.update(solve_time=None, status="\u00e9" * 200)  # 400 bytes of UTF-8
    assert decode(encode(msg)) == msg


def _replace_bytes(payload: bytes, offset: int, new: bytes) -> bytes:
    return payload[:offset] + new + payload[offset + len(new):]


@pytest.mark.parametrize("case, match", [
    ("truncated", "header says|shorter than"),
    ("extra", "header says"),
    ("header_only", "shorter than"),
    ("schema", "schema version"),
    ("source", "source"),
    ("wrong_sender", "cannot come from"),
    ("nan", "non-finite"),
    ("flags", "flags"),
    ("empty", "empty vector"),
    ("topic", "binary payload under the topic"),
    ("status_utf8", "not UTF-8"),
    ("status_long", "status of"),
])
def test_malformed_binary_records_are_rejected(case, match):
    import struct

    kind = "command" if case.startswith("status") or case == "wrong_sender" else "measurement"
    topic, payload = encode(_valid(kind))
    header = MEASUREMENT_HEADER if kind == "measurement" else COMMAND_HEADER
    if case == "truncated":
        payload = payload[:-3]
    elif case == "extra":
        payload = payload + b"\0" * 8
    elif case == "header_only":
        payload = payload[: header.size - 1]
    elif case == "schema":
        payload = _replace_bytes(payload, 4, bytes([SCHEMA_VERSION + 1]))
    elif case == "source":
        payload = _replace_bytes(payload, 5, bytes([7]))
    elif case == "wrong_sender":  # a command "from the plant"
        payload = _replace_bytes(payload, 5, bytes([0]))
    elif case == "nan":
        payload = _replace_bytes(payload, header.size, struct.pack("<d", float("nan")))
    elif case == "flags":
        payload = _replace_bytes(payload, header.size - 8, bytes([2]))
    elif case == "empty":
        payload = _replace_bytes(payload, header.size - 4, struct.pack("<I", 0))
        payload = payload[: header.size]
    elif case == "topic":
        topic = b"step"
    elif case == "status_utf8":
        payload = payload[: -len(b"converged")] + b"\xff" * len(b"converged")
    elif case == "status_long":
        payload = _replace_bytes(payload, header.size - 8, struct.pack("<H", 900))
    with pytest.raises(MessageError, match=match):
        decode([topic, payload])


@SETTINGS
@given(st.sampled_from(BINARY_KINDS), st.binary(max_size=200), st.integers(0, 400))
def test_arbitrary_bytes_after_the_magic_are_decoded_or_rejected(kind, tail, cut):
    _, payload = encode(_valid(kind))
    mixed = (payload[:cut] + tail)[: max(cut, 4)] if cut < len(payload) else payload + tail
    _decodes_or_rejects([kind.encode(), b"NMB1" + mixed[4:]])

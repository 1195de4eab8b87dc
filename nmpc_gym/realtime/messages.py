"""The messages between the plant, controller and logger processes, and their checks.

Every message is a ZeroMQ multipart message of two frames::

    [kind (ASCII bytes), payload (UTF-8 JSON object, or binary on the control path)]

The per-sample messages of the control path, ``measurement`` and ``command``, travel as
fixed little-endian binary records (:data:`BINARY_KINDS`; encoding a crane measurement
this way costs a few microseconds instead of about 0.1 ms of JSON), the rest as JSON. A
binary payload is a header (:data:`MEASUREMENT_HEADER`, :data:`COMMAND_HEADER`: the magic
``b"NMB1"``, the schema version, the source, the common and the kind's scalar fields,
the array lengths) followed by the float64 values (a measurement's observation and its
applied action, a command's action and its plan's rows) and, for a command, the UTF-8
status. :func:`decode` checks its length exactly, the magic, the version, the source
and every value as it checks a JSON payload, and returns the same dict; a JSON payload of
these kinds is accepted too (the log and tests write them).

The first frame is the PUB/SUB topic (a subscriber filters on it, so the controller never
receives the plant's per-step records); the payload repeats it as ``"kind"``. Every
payload carries

- ``schema``: :data:`SCHEMA_VERSION` (a receiver rejects any other version);
- ``kind``: one of :data:`KINDS`;
- ``source``: ``"plant"``, ``"controller"`` or ``"logger"``;
- ``t_wall``: the sender's ``time.time()`` when it built the message [s];
- ``t_mono``: the sender's ``time.monotonic()`` at the same moment [s] (comparable only
  between processes of one machine);

and the fields of its kind (:data:`FIELDS`):

===============  ============  ==================================================
kind             sent by       fields
===============  ============  ==================================================
``hello``        plant         ``env_id``, ``dt``, ``wall_dt``, ``obs_dim``, ``nu``
                               (repeated until the controller and logger are ready)
``ready``        controller,   ``env_id`` (repeated until the first measurement)
                 logger
``measurement``  plant         ``seq``, ``obs``, ``episode``, ``episode_start``,
                               ``sim_time``, ``safe``; optional ``applied_action``
``command``      controller    ``seq`` (of the measurement it answers), ``action``,
                               ``solve_time`` (or null), ``compute_time``, ``status``;
                               optional ``plan``
``step``         plant         ``seq``, ``command_seq``, ``action``, ``input``,
                               ``state``, ``reference``, ``tracking_error``,
                               ``reward``, ``deadline_met``, ``held``, ``safe``,
                               ``terminated``, ``truncated``, ``termination``,
                               ``lateness``; optional ``applied``, ``plan_row``
``end``          plant,        ``summary`` (the sender's figures, a JSON object)
                 controller
===============  ============  ==================================================

Optional fields (:data:`OPTIONAL_FIELDS`) are checked where present. A command's
``plan`` is the rest of the controller's plan: row ``k - 1`` is the action (in [-1, 1]
units of the action space) it plans ``k`` samples after the measurement ``seq``, at most
:data:`MAX_PLAN_ROWS` rows, each as long as ``action`` (the plant applies them when the
next command is late, :mod:`~nmpc_gym.realtime.late`). A step's ``applied`` says which
input the plant applied in the interval (one of :data:`APPLIED`) and ``plan_row`` which
row of the plan (``0`` for the command itself, ``-1`` for a held or safe input). A
measurement's ``applied_action`` is the action the plant applied in the interval before
it (``seq - 1 -> seq``, in [-1, 1] units, as the env got it), absent in an episode's
first measurement: the controller tells a policy with memory what really drove the plant
when it was not the policy's own answer (a plan row, a held or safe input, a late
command; :func:`~nmpc_gym.realtime.controller.tell_applied`).

:func:`decode` checks all of this and raises :class:`MessageError` on any violation; the
receivers count such messages as rejected and carry on. Array lengths that depend on the
env (``obs``, ``action``) are checked by the receivers, which know the env.

Untrusted input: :func:`decode` raises :class:`MessageError` and nothing else, whatever
the frames hold. Before parsing it rejects payloads over :data:`MAX_PAYLOAD_BYTES`, bytes
that are not UTF-8, and JSON nested deeper than :data:`MAX_DEPTH` arrays / objects (a
linear scan outside the strings, so a payload of 200 000 ``[`` cannot exhaust the
parser's recursion); numbers that overflow a float (``1e999``) or ints of more digits
than Python converts are rejected like ``NaN``; any other failure of the parser
(``RecursionError``, ``MemoryError``, ...) becomes a :class:`MessageError` too.

Senders are known by the socket a message arrives on, not by its ``source`` field: every
receiver has one SUB socket per peer and passes that peer to :func:`decode` as
``sender``; a message claiming another sender (a faked plant ``end`` on the controller's
socket) is rejected. Frame sizes and queues are bounded by :mod:`~nmpc_gym.realtime.guards`
before a frame reaches :func:`decode`.
"""

from __future__ import annotations

import json
import math
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "APPLIED",
    "BINARY_KINDS",
    "COMMAND_HEADER",
    "FIELDS",
    "MEASUREMENT_HEADER",
    "KINDS",
    "MAX_DEPTH",
    "MAX_PAYLOAD_BYTES",
    "MAX_PLAN_ROWS",
    "OPTIONAL_FIELDS",
    "SCHEMA_VERSION",
    "SOURCES",
    "MessageError",
    "decode",
    "encode",
    "make_message",
    "nesting_depth",
]

#: Version of the message schema; bumped on any change that makes a message of an older
#: version unreadable. (A measurement's ``applied_action`` was added within version 1: a
#: record without it is the same bytes as before, one with it is refused by a decoder
#: older than it, so run the plant and the controller from the same version.)
SCHEMA_VERSION = 1
SOURCES = ("plant", "controller", "logger")
#: Largest payload accepted [bytes] (a crane measurement is about 2.5 kB).
MAX_PAYLOAD_BYTES = 1 << 20
#: Deepest nesting of JSON arrays and objects accepted (a message needs 3: the payload,
#: an ``end`` summary and its percentile objects).
MAX_DEPTH = 32
#: Most rows of a command's ``plan`` (samples after the command's own).
MAX_PLAN_ROWS = 64
#: Which input the plant applied in an interval (a step's ``applied``): the newest
#: command's action, a row of its plan, the last command held, or the safe action.
APPLIED = ("command", "plan", "hold", "safe")


class MessageError(ValueError):
    """A received message that does not follow the schema (the reason in the text)."""


# ---------------------------------------------------------------------- field checks
def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _seq(v: Any) -> bool:
    return _is_int(v) and 0 <= v < 1 << 63  # fits the binary records' uint64


def _signed_int(v: Any) -> bool:
    return _is_int(v) and v >= -1


def _positive(v: Any) -> bool:
    return _is_number(v) and v > 0


def _nonneg(v: Any) -> bool:
    return _is_number(v) and v >= 0


def _number_or_null(v: Any) -> bool:
    return v is None or _is_number(v)


def _vector(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(_is_number(x) for x in v)


def _bool(v: Any) -> bool:
    return isinstance(v, bool)


def _str(v: Any) -> bool:
    return isinstance(v, str) and 0 < len(v) <= 200


def _str_or_null(v: Any) -> bool:
    return v is None or _str(v)


def _object(v: Any) -> bool:
    return isinstance(v, dict)


def _plan(v: Any) -> bool:
    return (isinstance(v, list) and 0 < len(v) <= MAX_PLAN_ROWS and all(map(_vector, v))
            and len({len(row) for row in v}) == 1)


def _applied(v: Any) -> bool:
    return isinstance(v, str) and v in APPLIED


_CHECK_NAMES: dict[Callable[[Any], bool], str] = {
    _is_int: "an int",
    _seq: "an int in [0, 2**63)",
    _signed_int: "an int >= -1",
    _positive: "a finite number > 0",
    _nonneg: "a finite number >= 0",
    _is_number: "a finite number",
    _number_or_null: "a finite number or null",
    _vector: "a non-empty list of finite numbers",
    _bool: "true or false",
    _str: "a non-empty string",
    _str_or_null: "a string or null",
    _object: "a JSON object",
    _plan: f"a list of 1 to {MAX_PLAN_ROWS} rows of finite numbers, all of one length",
    _applied: f"one of {list(APPLIED)}",
}

_COMMON: dict[str, Callable[[Any], bool]] = {
    "schema": _is_int,
    "kind": _str,
    "source": _str,
    "t_wall": _is_number,
    "t_mono": _is_number,
}

#: The fields of each kind (beyond the common ones) and their checks.
FIELDS: dict[str, dict[str, Callable[[Any], bool]]] = {
    "hello": {"env_id": _str, "dt": _positive, "wall_dt": _positive, "obs_dim": _seq,
              "nu": _seq},
    "ready": {"env_id": _str},
    "measurement": {"seq": _seq, "obs": _vector, "episode": _seq, "episode_start": _bool,
                    "sim_time": _nonneg, "safe": _bool},
    "command": {"seq": _seq, "action": _vector, "solve_time": _number_or_null,
                "compute_time": _nonneg, "status": _str_or_null},
    "step": {"seq": _seq, "command_seq": _signed_int, "action": _vector, "input": _vector,
             "state": _vector, "reference": _vector, "tracking_error": _vector,
             "reward": _is_number, "deadline_met": _bool, "held": _bool, "safe": _bool,
             "terminated": _bool, "truncated": _bool, "termination": _str_or_null,
             "lateness": _is_number},
    "end": {"summary": _object},
}
#: Fields a message of a kind may carry (checked where present).
OPTIONAL_FIELDS: dict[str, dict[str, Callable[[Any], bool]]] = {
    "measurement": {"applied_action": _vector},
    "command": {"plan": _plan},
    "step": {"applied": _applied, "plan_row": _signed_int},
}
KINDS = tuple(FIELDS)
_SENDERS = {
    "hello": ("plant",), "ready": ("controller", "logger"), "measurement": ("plant",),
    "command": ("controller",), "step": ("plant",), "end": ("plant", "controller"),
}


def make_message(kind: str, source: str, **fields: Any) -> dict[str, Any]:
    """A message dict of ``kind`` from ``source`` with the common fields filled in.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    source : str
        One of :data:`SOURCES`.
    **fields
        The kind's fields (:data:`FIELDS`); numpy values must already be Python ones.

    Returns
    -------
    dict
        The message, ready for :func:`encode`.

    Raises
    ------
    ValueError
        If ``kind`` or ``source`` is unknown.
    """
    if kind not in FIELDS:
        raise ValueError(f"unknown message kind {kind!r}; known: {list(KINDS)}")
    if source not in SOURCES:
        raise ValueError(f"unknown message source {source!r}; known: {list(SOURCES)}")
    msg: dict[str, Any] = {"schema": SCHEMA_VERSION, "kind": kind, "source": source,
                           "t_wall": time.time(), "t_mono": time.monotonic()}
    msg.update(fields)
    return msg


#: Magic bytes that open a binary payload.
BINARY_MAGIC = b"NMB1"
#: The kinds sent as binary records.
BINARY_KINDS = ("measurement", "command")
#: magic, schema, source, t_wall, t_mono, seq, episode, sim_time, episode_start, safe,
#: m (the applied action's length, 0: none), n; then the observation's ``n`` values and
#: the applied action's ``m``
MEASUREMENT_HEADER = struct.Struct("<4sBB2xddQQdBBHI")
#: magic, schema, source, t_wall, t_mono, seq, solve_time (NaN: null), compute_time,
#: status length (0xFFFF: null), plan rows, n; then the action, the plan's rows (each of
#: ``n`` values) and the status
COMMAND_HEADER = struct.Struct("<4sBB2xddQddHHI")
_NULL_STATUS = 0xFFFF
_MAX_APPLIED = 0xFFFF  # the applied action's length field (an env checks its own nu)
_MAX_STATUS = 800  # bytes: 200 characters of up to 4 UTF-8 bytes


def _encode_binary(m: Mapping[str, Any]) -> bytes:
    src = SOURCES.index(m["source"])
    if m["kind"] == "measurement":
        values = np.ascontiguousarray(m["obs"], dtype="<f8")
        n = values.shape[0] if values.ndim == 1 else 0
        applied = m.get("applied_action")
        if applied is not None:
            applied = np.ascontiguousarray(applied, dtype="<f8")
            if applied.ndim != 1 or not 0 < applied.shape[0] <= _MAX_APPLIED:
                raise ValueError(f"measurement applied_action must be 1 to {_MAX_APPLIED} "
                                 f"numbers, got shape {applied.shape}")
            values = np.concatenate((values, applied))
        head = MEASUREMENT_HEADER.pack(
            BINARY_MAGIC, SCHEMA_VERSION, src, m["t_wall"], m["t_mono"], m["seq"],
            m["episode"], m["sim_time"], bool(m["episode_start"]), bool(m["safe"]),
            0 if applied is None else applied.shape[0], n)
        tail = b""
    else:
        action = np.ascontiguousarray(m["action"], dtype="<f8")
        plan = m.get("plan")
        rows = 0 if plan is None else len(plan)
        if rows:
            grid = np.asarray(plan, dtype="<f8")
            if grid.ndim != 2 or grid.shape[1:] != action.shape or rows > MAX_PLAN_ROWS:
                raise ValueError(f"command plan must be 1 to {MAX_PLAN_ROWS} rows as long as "
                                 f"the action ({action.shape[0]}), got shape {grid.shape}")
            values = np.concatenate((action, grid.ravel()))
        else:
            values = action
        status = m["status"]
        tail = b"" if status is None else str(status).encode("utf-8")
        if len(tail) > _MAX_STATUS:
            raise ValueError(f"command status longer than {_MAX_STATUS} bytes")
        solve = m["solve_time"]
        head = COMMAND_HEADER.pack(
            BINARY_MAGIC, SCHEMA_VERSION, src, m["t_wall"], m["t_mono"], m["seq"],
            math.nan if solve is None else float(solve), m["compute_time"],
            _NULL_STATUS if status is None else len(tail), rows, action.shape[0])
    if values.ndim != 1 or not np.all(np.isfinite(values)):
        raise ValueError(f"{m['kind']} values must be a finite vector")
    return head + values.tobytes() + tail


def _decode_binary(kind: str, payload: bytes) -> dict[str, Any]:
    header = MEASUREMENT_HEADER if kind == "measurement" else COMMAND_HEADER
    if len(payload) < header.size:
        raise MessageError(f"binary {kind} of {len(payload)} bytes is shorter than its "
                           f"{header.size}-byte header")
    fields = header.unpack_from(payload)
    magic, schema, src = fields[:3]
    if magic != BINARY_MAGIC:  # not reached through decode (which checks it); kept safe
        raise MessageError("binary payload without its magic bytes")
    if schema != SCHEMA_VERSION:
        raise MessageError(f"schema version {schema} is not {SCHEMA_VERSION}")
    if src >= len(SOURCES):
        raise MessageError(f"unknown source code {src}")
    n = fields[-1]
    status_len = fields[8] if kind == "command" else 0
    rows = fields[9] if kind == "command" else 0
    applied_len = fields[10] if kind == "measurement" else 0
    extra = 0 if status_len == _NULL_STATUS else status_len
    if kind == "command" and extra > _MAX_STATUS:
        raise MessageError(f"command status of {extra} bytes (at most {_MAX_STATUS})")
    if rows > MAX_PLAN_ROWS:
        raise MessageError(f"command plan of {rows} rows (at most {MAX_PLAN_ROWS})")
    if n == 0:
        raise MessageError(f"{kind} with an empty vector")
    expect = header.size + 8 * (n * (1 + rows) + applied_len) + extra
    if len(payload) != expect:
        raise MessageError(f"binary {kind} of {len(payload)} bytes, its header says "
                           f"{expect}")
    values = np.frombuffer(payload, dtype="<f8", count=n * (1 + rows) + applied_len,
                           offset=header.size)
    if not np.all(np.isfinite(values)):
        raise MessageError(f"{kind} holds non-finite numbers")
    msg: dict[str, Any] = {"schema": schema, "kind": kind, "source": SOURCES[src],
                           "t_wall": fields[3], "t_mono": fields[4], "seq": fields[5]}
    if kind == "measurement":
        episode, sim_time, start, safe = fields[6:10]
        if start > 1 or safe > 1:
            raise MessageError("measurement flags must be 0 or 1")
        msg.update(obs=values[:n].tolist(), episode=episode, episode_start=bool(start),
                   sim_time=sim_time, safe=bool(safe))
        if applied_len:
            msg["applied_action"] = values[n:].tolist()
    else:
        solve, compute = fields[6], fields[7]
        status = None
        if status_len != _NULL_STATUS:
            try:
                status = payload[expect - extra:].decode("utf-8")
            except UnicodeDecodeError:
                raise MessageError("command status is not UTF-8") from None
        msg.update(action=values[:n].tolist(),
                   solve_time=None if math.isnan(solve) else solve,
                   compute_time=compute, status=status)
        if rows:
            msg["plan"] = values[n:].reshape(rows, n).tolist()
    return msg


def encode(message: Mapping[str, Any]) -> list[bytes]:
    """The two frames ``[kind, payload]`` of ``message``: a binary record for the kinds
    of :data:`BINARY_KINDS`, JSON for the others (see the module docstring).

    Raises
    ------
    ValueError
        If the message has no known ``kind`` or holds non-finite numbers.
    TypeError
        If a value cannot be written as JSON.
    """
    kind = message.get("kind")
    if kind not in FIELDS:
        raise ValueError(f"message kind must be one of {list(KINDS)}, got {kind!r}")
    if kind in BINARY_KINDS:
        return [kind.encode("ascii"), _encode_binary(message)]
    payload = json.dumps(message, separators=(",", ":"), allow_nan=False)
    return [kind.encode("ascii"), payload.encode("utf-8")]


def decode(frames: Sequence[bytes], sender: str | None = None) -> dict[str, Any]:
    """The checked message of the received ``frames``.

    Parameters
    ----------
    frames : sequence of bytes
        The multipart message as received (``socket.recv_multipart()``); any
        bytes-like frames (``bytes``, ``bytearray``, ``memoryview``, ``zmq.Frame``).
    sender : str, optional
        Who sent it, known from the socket it arrived on (one of :data:`SOURCES`; every
        receiver has one socket per peer): a message whose ``source`` field claims
        another sender is rejected. ``None`` checks only that the claimed sender may send
        this kind.

    Returns
    -------
    dict
        The payload, with every field checked against the schema.

    Raises
    ------
    MessageError
        If the frames, the JSON, the schema version, the kind, the source or any field
        is wrong (the reason is in the message). Nothing else is raised, whatever the
        frames hold (see the module docstring).
    """
    if sender is not None and sender not in SOURCES:
        raise ValueError(f"sender must be one of {list(SOURCES)} or None, got {sender!r}")
    try:
        msg = _decode(frames)
    except MessageError:
        raise
    except Exception as exc:  # untrusted bytes: every failure is a rejected message
        raise MessageError(f"undecodable message ({type(exc).__name__}: "
                           f"{_short(str(exc), 80)})") from None
    if sender is not None and msg["source"] != sender:
        raise MessageError(f"{msg['kind']} claims to come from {msg['source']!r} but "
                           f"arrived on the {sender}'s socket")
    return msg


def _frame_bytes(frame: Any, what: str) -> bytes:
    try:
        view = memoryview(frame)
    except TypeError:
        raise MessageError(f"the {what} frame must be bytes, got {type(frame).__name__}"
                           ) from None
    if view.nbytes > MAX_PAYLOAD_BYTES:
        raise MessageError(f"{what} of {view.nbytes} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return view.tobytes()


def _decode(frames: Sequence[bytes]) -> dict[str, Any]:
    if len(frames) != 2:
        raise MessageError(f"expected 2 frames (kind, payload), got {len(frames)}")
    topic, payload = _frame_bytes(frames[0], "topic"), _frame_bytes(frames[1], "payload")
    if payload[:4] == BINARY_MAGIC:
        kind = topic.decode("ascii", errors="replace")
        if kind not in BINARY_KINDS:
            raise MessageError(f"binary payload under the topic {_short(topic)} (binary "
                               f"kinds: {list(BINARY_KINDS)})")
        msg = _decode_binary(kind, payload)
        if msg["source"] not in _SENDERS[kind]:
            raise MessageError(f"a {kind!r} message cannot come from {msg['source']!r}")
        for name, check in FIELDS[kind].items():  # the vector was checked as an array
            if check is not _vector and not check(msg[name]):
                raise MessageError(f"{kind} field {name!r} must be "
                                   f"{_CHECK_NAMES.get(check, 'valid')}, got "
                                   f"{_short(msg[name])}")
        return msg
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageError(f"payload is not UTF-8 JSON: {exc}") from None
    if payload.count(b"[") + payload.count(b"{") > MAX_DEPTH:  # else it cannot be deeper
        depth = nesting_depth(payload)
        if depth > MAX_DEPTH:
            raise MessageError(f"payload nested {depth} deep (at most {MAX_DEPTH})")
    try:
        msg = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float,
                         parse_int=_int)
    except json.JSONDecodeError as exc:
        raise MessageError(f"payload is not UTF-8 JSON: {exc}") from None
    except ValueError as exc:  # NaN / Infinity / 1e999 / too many digits
        raise MessageError(str(exc)) from None
    if not isinstance(msg, dict):
        raise MessageError(f"payload must be a JSON object, got {type(msg).__name__}")
    schema = msg.get("schema")
    if not _is_int(schema) or schema != SCHEMA_VERSION:
        raise MessageError(f"schema version {_short(schema)} is not {SCHEMA_VERSION}")
    kind = msg.get("kind")
    if not isinstance(kind, str) or kind not in FIELDS:
        raise MessageError(f"unknown kind {_short(kind)}")
    if topic != kind.encode("ascii"):
        raise MessageError(f"topic frame {_short(topic)} does not match kind {kind!r}")
    source = msg.get("source")
    if not isinstance(source, str) or source not in _SENDERS[kind]:
        raise MessageError(f"a {kind!r} message cannot come from {_short(source)}")
    for fields in (_COMMON, FIELDS[kind]):
        for name, check in fields.items():
            if name not in msg:
                raise MessageError(f"{kind} message lacks the field {name!r}")
            if not check(msg[name]):
                raise MessageError(
                    f"{kind} field {name!r} must be {_CHECK_NAMES.get(check, 'valid')}, "
                    f"got {_short(msg[name])}"
                )
    _check_optional(msg)
    return msg


def _check_optional(msg: dict[str, Any]) -> None:
    """Check the optional fields of ``msg`` that it carries (:data:`OPTIONAL_FIELDS`)."""
    kind = msg["kind"]
    for name, check in OPTIONAL_FIELDS.get(kind, {}).items():
        if name in msg and not check(msg[name]):
            raise MessageError(f"{kind} field {name!r} must be "
                               f"{_CHECK_NAMES.get(check, 'valid')}, got {_short(msg[name])}")
    if kind == "command" and "plan" in msg and len(msg["plan"][0]) != len(msg["action"]):
        raise MessageError(f"command plan rows of length {len(msg['plan'][0])}, the action's "
                           f"is {len(msg['action'])}")


def nesting_depth(payload: bytes) -> int:
    """The deepest nesting of JSON arrays and objects in ``payload``, outside its strings.

    Exact for valid JSON; for invalid JSON an upper bound of the depth a parser reaches
    before it fails. Vectorised (numpy) and linear in the payload's length, so it costs a
    few milliseconds on the largest payload accepted.
    """
    b = np.frombuffer(payload, dtype=np.uint8)
    if b.size == 0:
        return 0
    step = ((b == _OPEN_ARRAY).astype(np.int32) + (b == _OPEN_OBJECT)
            - (b == _CLOSE_ARRAY) - (b == _CLOSE_OBJECT))
    quotes = np.flatnonzero(b == _QUOTE)
    if quotes.size:
        # a quote delimits a string unless an odd run of backslashes precedes it (an
        # escape; outside a string a backslash is a syntax error, where a parser stops)
        index = np.arange(b.size)
        last_other = np.maximum.accumulate(np.where(b == _BACKSLASH, -1, index))
        before = quotes - 1
        run = np.where(before >= 0, before - last_other[np.maximum(before, 0)], 0)
        marks = np.zeros(b.size, dtype=np.int32)
        marks[quotes[run % 2 == 0]] = 1
        step[(np.cumsum(marks) & 1).astype(bool)] = 0  # inside a string
    return max(0, int(np.cumsum(step).max()))


_OPEN_ARRAY, _OPEN_OBJECT, _CLOSE_ARRAY, _CLOSE_OBJECT = b"[{]}"
_QUOTE, _BACKSLASH = b'"\\'


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} in payload")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {_short(text, 40)} overflows a float")
    return value


def _int(text: str) -> int:
    if len(text) > 400:  # far beyond any field; Python's own limit is 4300 digits
        raise ValueError(f"integer of {len(text)} digits in payload")
    return int(text)


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."

"""The messages between the plant, controller and logger processes, and their checks.

Every message is a ZeroMQ multipart message of two frames::

    [kind (ASCII bytes), payload (UTF-8 JSON object)]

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
                               ``sim_time``, ``safe``
``command``      controller    ``seq`` (of the measurement it answers), ``action``,
                               ``solve_time`` (or null), ``compute_time``, ``status``
``step``         plant         ``seq``, ``command_seq``, ``action``, ``input``,
                               ``state``, ``reference``, ``tracking_error``,
                               ``reward``, ``deadline_met``, ``held``, ``safe``,
                               ``terminated``, ``truncated``, ``termination``,
                               ``lateness``
``end``          plant,        ``summary`` (the sender's figures, a JSON object)
                 controller
===============  ============  ==================================================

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
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "FIELDS",
    "KINDS",
    "MAX_DEPTH",
    "MAX_PAYLOAD_BYTES",
    "SCHEMA_VERSION",
    "SOURCES",
    "MessageError",
    "decode",
    "encode",
    "make_message",
    "nesting_depth",
]

#: Version of the message schema; bumped on any incompatible change.
SCHEMA_VERSION = 1
SOURCES = ("plant", "controller", "logger")
#: Largest payload accepted [bytes] (a crane measurement is about 2.5 kB).
MAX_PAYLOAD_BYTES = 1 << 20
#: Deepest nesting of JSON arrays and objects accepted (a message needs 3: the payload,
#: an ``end`` summary and its percentile objects).
MAX_DEPTH = 32


class MessageError(ValueError):
    """A received message that does not follow the schema (the reason in the text)."""


# ---------------------------------------------------------------------- field checks
def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


def _seq(v: Any) -> bool:
    return _is_int(v) and v >= 0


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


_CHECK_NAMES: dict[Callable[[Any], bool], str] = {
    _is_int: "an int",
    _seq: "an int >= 0",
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


def encode(message: Mapping[str, Any]) -> list[bytes]:
    """The two frames ``[kind, JSON payload]`` of ``message`` (see the module docstring).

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
    payload = json.dumps(message, separators=(",", ":"), allow_nan=False)
    return [kind.encode("ascii"), payload.encode("utf-8")]


def decode(frames: Sequence[bytes]) -> dict[str, Any]:
    """The checked message of the received ``frames``.

    Parameters
    ----------
    frames : sequence of bytes
        The multipart message as received (``socket.recv_multipart()``); any
        bytes-like frames (``bytes``, ``bytearray``, ``memoryview``, ``zmq.Frame``).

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
    try:
        return _decode(frames)
    except MessageError:
        raise
    except Exception as exc:  # untrusted bytes: every failure is a rejected message
        raise MessageError(f"undecodable message ({type(exc).__name__}: "
                           f"{_short(str(exc), 80)})") from None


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
    return msg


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

"""What the real-time processes check before they believe a message: the socket it came
on, the size of its frames, and its sequence number.

**One socket per peer** (:class:`Inbox`): each receiving process has one SUB socket for
each peer it listens to (the plant: the controller and the logger; the controller: the
plant; the logger: the plant and the controller), so a message's sender is the socket it
arrived on; :func:`~nmpc_gym.realtime.messages.decode` rejects a message whose ``source``
field claims another one.

**Bounded frames and queues.** Every receiving socket has ``zmq.MAXMSGSIZE`` set to
:func:`frame_limit` (the largest legitimate frame of the env, from its observation, state
and action sizes, plus :data:`FRAME_MARGIN`) and a receive queue of :data:`QUEUE_LIMIT`
messages (``RCVHWM``; the publishers' ``SNDHWM`` is the same). ZeroMQ checks a frame's size
in its header, before reading it, and drops the *connection* that carried an oversized
frame. For a SUB socket, which connects to the peer's PUB, that is worse than it sounds:
libzmq treats the frame as a protocol error and does *not* reconnect (it does after an
ordinary disconnect), so one oversized frame would cut the subscriber off its peer for
the rest of the run. The :class:`Inbox` therefore watches its socket's monitor for
disconnects and re-makes the connection itself (``disconnect`` + ``connect``: one fresh
connection whatever libzmq was about to do; the subscriptions are sent again; what the
peer published meanwhile is lost, and the sequence numbers show it). The oversized frame
never reaches the process, so it cannot stall its loop. The drops are counted
(``dropped_connections`` in the summaries and the log's footer): each is an oversized
frame or a peer that went away.

**Plausible sequence numbers** (:class:`SeqWindow`): the plant starts its clock only after
the controller's and the logger's ``ready``, and publishes measurement (and step) ``k`` no
earlier than ``k * wall_dt`` after that, so a receiver that sent its first ``ready`` at
``t0`` cannot have been sent a ``k`` beyond ``(now - t0) / wall_dt`` (its own clock; plus
:data:`RATE_TOLERANCE` for clock rates and :data:`SEQ_SLACK` samples). Larger numbers are
rejected and counted instead of being taken as the newest (one ``10**15`` would make every
later measurement look out of order).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from nmpc_gym.realtime._deps import require_zmq
from nmpc_gym.realtime.messages import MAX_PAYLOAD_BYTES, MAX_PLAN_ROWS, SOURCES

__all__ = ["BYTES_PER_NUMBER", "FRAME_MARGIN", "QUEUE_LIMIT", "RATE_TOLERANCE",
           "RECONNECT_INTERVAL_MS", "SEQ_SLACK", "Inbox", "SeqWindow", "frame_limit",
           "open_publisher"]

#: Bytes per number in a JSON payload, with its separator (``repr`` of a float is at most
#: 24 characters).
BYTES_PER_NUMBER = 32
#: Room above the numbers of the largest message [bytes]: field names, the ``end``
#: summaries (a few kB, tracebacks included) and JSON text.
FRAME_MARGIN = 256 * 1024
#: Messages a socket queues (``RCVHWM`` / ``SNDHWM``); about 6 s of the crane's traffic.
QUEUE_LIMIT = 10_000
#: How soon a SUB socket reconnects after its connection was dropped [ms].
RECONNECT_INTERVAL_MS = 10
#: Samples a sequence number may run ahead of the receiver's clock.
SEQ_SLACK = 50
#: Relative difference of the clock rates of two machines allowed.
RATE_TOLERANCE = 0.05


def frame_limit(env: Any) -> int:
    """The largest frame a receiver of ``env``'s run accepts [bytes]: the numbers of its
    largest message (a ``step`` record: action and input, state, reference and tracking
    error, bounded by twice the observation's length; a ``command`` with a plan of
    :data:`~nmpc_gym.realtime.messages.MAX_PLAN_ROWS` rows) at :data:`BYTES_PER_NUMBER` each,
    plus :data:`FRAME_MARGIN`, at most :data:`~nmpc_gym.realtime.messages.MAX_PAYLOAD_BYTES`.

    :param env: the unwrapped tracking env (its ``observation_space`` and ``plant_spec``).
    :raises TypeError: if ``env`` is not a tracking env.
    """
    spec = getattr(env, "plant_spec", None)
    space = getattr(env, "observation_space", None)
    if spec is None or space is None or space.shape is None:
        raise TypeError(f"frame_limit needs an unwrapped tracking env, got {type(env).__name__}")
    numbers = (2 * int(math.prod(space.shape)) + (4 + MAX_PLAN_ROWS) * int(spec.nu)
               + 2 * int(spec.nx) + 16)
    return min(MAX_PAYLOAD_BYTES, FRAME_MARGIN + BYTES_PER_NUMBER * numbers)


def open_publisher(ctx: Any, address: str, linger_ms: int) -> Any:
    """A PUB socket bound at ``address`` with a send queue of :data:`QUEUE_LIMIT`."""
    zmq = require_zmq()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, QUEUE_LIMIT)
    pub.setsockopt(zmq.LINGER, linger_ms)
    pub.bind(address)
    return pub


class Inbox:
    """A SUB socket connected to one peer's PUB: whatever arrives on it is that peer's
    (see the module docstring), bounded in frame size and queue length, with a count of
    the connections ZeroMQ dropped.

    :param ctx: the process's ``zmq.Context``.
    :param address: the peer's PUB address.
    :param peer: who binds it (one of :data:`~nmpc_gym.realtime.messages.SOURCES`); the
        ``sender`` passed to :func:`~nmpc_gym.realtime.messages.decode`.
    :param topics: the topics subscribed to (``b""``: all).
    :param max_frame: ``zmq.MAXMSGSIZE`` [bytes] (:func:`frame_limit`).
    """

    def __init__(self, ctx: Any, address: str, peer: str, topics: Sequence[bytes],
                 max_frame: int) -> None:
        if peer not in SOURCES:
            raise ValueError(f"peer must be one of {list(SOURCES)}, got {peer!r}")
        if isinstance(max_frame, bool) or not isinstance(max_frame, int) or max_frame < 1:
            raise ValueError(f"max_frame must be an int >= 1, got {max_frame!r}")
        zmq = self.zmq = require_zmq()
        self.peer = peer
        self.address = address
        self.drops = 0
        sock = self.socket = ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.MAXMSGSIZE, max_frame)
        sock.setsockopt(zmq.RCVHWM, QUEUE_LIMIT)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RECONNECT_IVL, RECONNECT_INTERVAL_MS)
        for topic in topics:
            sock.setsockopt(zmq.SUBSCRIBE, topic)
        self.monitor = sock.get_monitor_socket(zmq.EVENT_DISCONNECTED)
        sock.connect(address)

    def register(self, poller: Any) -> None:
        """Let ``poller`` wake on a message or on a dropped connection."""
        poller.register(self.socket, self.zmq.POLLIN)
        poller.register(self.monitor, self.zmq.POLLIN)

    def recv(self) -> list[bytes] | None:
        """The next waiting message's frames, or ``None``."""
        try:
            return self.socket.recv_multipart(self.zmq.NOBLOCK)
        except self.zmq.Again:
            return None

    def new_drops(self) -> int:
        """How many connections were dropped since the last call (added to
        :attr:`drops`); after a drop the connection is made again (see the module
        docstring)."""
        n = 0
        while True:
            try:
                frames = self.monitor.recv_multipart(self.zmq.NOBLOCK)
            except self.zmq.Again:
                break
            if frames:  # an EVENT_DISCONNECTED record (the only event asked for)
                n += 1
        if n:
            self.reconnect()
        self.drops += n
        return n

    def reconnect(self) -> None:
        """Drop whatever connection (or reconnection attempt) there is and connect anew."""
        try:
            self.socket.disconnect(self.address)
        except self.zmq.ZMQError:  # libzmq already forgot the endpoint
            pass
        self.socket.connect(self.address)

    def close(self) -> None:
        """Close the socket and its monitor."""
        try:
            self.socket.disable_monitor()
        except self.zmq.ZMQError:  # already closed
            pass
        self.monitor.close(0)
        self.socket.close(0)


class SeqWindow:
    """The sequence numbers a receiver can plausibly have been sent (see the module
    docstring).

    :param slack: samples allowed beyond the clock's bound.
    :param rate_tolerance: relative clock-rate difference allowed.
    """

    def __init__(self, slack: int = SEQ_SLACK, rate_tolerance: float = RATE_TOLERANCE):
        if isinstance(slack, bool) or not isinstance(slack, int) or slack < 0:
            raise ValueError(f"slack must be an int >= 0, got {slack!r}")
        if not (isinstance(rate_tolerance, (int, float)) and 0 <= rate_tolerance < 1):
            raise ValueError(f"rate_tolerance must be in [0, 1), got {rate_tolerance!r}")
        self.slack = slack
        self.rate_tolerance = float(rate_tolerance)
        self.t0: float | None = None
        self.wall_dt: float | None = None

    @property
    def started(self) -> bool:
        """Whether :meth:`start` was called."""
        return self.t0 is not None

    def start(self, t0: float, wall_dt: float) -> None:
        """Open the window: ``t0`` the receiver's clock when it sent its first ``ready``,
        ``wall_dt`` the plant's wall time per sample (from its ``hello``)."""
        if not (math.isfinite(wall_dt) and wall_dt > 0):
            raise ValueError(f"wall_dt must be a finite number > 0, got {wall_dt!r}")
        self.t0, self.wall_dt = float(t0), float(wall_dt)

    def limit(self, now: float) -> int:
        """The largest plausible sequence number at ``now`` (the receiver's clock)."""
        if self.t0 is None or self.wall_dt is None:
            return -1
        elapsed = max(0.0, now - self.t0)
        return int(elapsed / self.wall_dt * (1.0 + self.rate_tolerance)) + self.slack

    def check(self, seq: int, now: float) -> str | None:
        """Why ``seq`` is implausible at ``now``, or ``None`` if it is plausible."""
        if self.t0 is None:
            return "measurement before the plant's hello"
        limit = self.limit(now)
        if seq > limit:
            return (f"implausible sequence number {seq} (at most {limit} "
                    f"{now - self.t0:.3f} s after the start)")
        return None

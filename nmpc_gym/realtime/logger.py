"""The logger process: records every message of a run to a JSON-lines file.

File format (one JSON object per line, like the evaluator's ``results.jsonl``):

- line 1, the header: ``{"kind": "header", "format": "nmpc_gym.realtime.log",
  "log_version": 1, "schema": <message schema>, "env_id", "endpoints", "created",
  "versions", "metadata"}``;
- one line per received message: the message itself (see
  :mod:`nmpc_gym.realtime.messages`) with ``logged_at`` (the logger's ``time.time()`` on
  receipt) added; of the ``hello`` and ``ready`` messages repeated during the start-up only
  the first of each sender is written (the others are counted);
- ``{"kind": "rejected", "logged_at", "reason", "topic"}`` for each malformed message
  (a message on one peer's socket that claims another sender, e.g. a plant ``end`` on
  the controller's socket; a measurement or step with an implausible sequence number,
  :class:`~nmpc_gym.realtime.guards.SeqWindow`);
- ``{"kind": "dropped", "logged_at", "peer", "count", "reason"}`` when ZeroMQ dropped the
  connection to a peer (a frame over :func:`~nmpc_gym.realtime.guards.frame_limit`, or the
  peer went away before its ``end``);
- the last line, the footer: ``{"kind": "footer", "complete", "reason", "messages"
  (count per kind), "samples" (of the ``step`` records logged: ``steps``,
  ``deadline_misses``, ``applied``: the samples on command / plan / hold / safe, and
  ``plan_rows``: how often each plan row was applied), "rejected", "lost" (sequence gaps
  the logger saw, per kind),
  "dropped_connections" (per peer), "plant_summary", "controller_summary", "closed"}``.
  ``complete`` is true when the plant's ``end`` message arrived on the plant's socket
  (the whole run is in the file).

The logger has one socket per peer (:class:`~nmpc_gym.realtime.guards.Inbox`): a message's
sender is the socket it arrived on, not its ``source`` field. The log is locked
(:class:`nmpc_gym.jobs.RunLock` on its resolved path, :func:`lock_log`) while it is written,
so a second run with the same path is refused before it writes anything.

The file is written as ``<path>.partial``, flushed after every batch of messages (what
was received survives if the logger is killed), fsync'ed every ``fsync_interval`` seconds;
on close the footer is written, the file fsync'ed and renamed to ``<path>`` (atomic on
POSIX and Windows). :func:`read_log` reads either, tolerating a cut-off last line.

The logger closes the file when the plant's and the controller's ``end`` messages arrived,
``end_grace`` seconds after the plant's ``end`` (the controller may be dead), after
``idle_timeout`` seconds without messages, or on SIGTERM / SIGINT.

With ``live_plot`` the control inputs, states and measured outputs of the last seconds are
drawn with matplotlib while the run goes on (:class:`LivePlot`); without a display (or an
interactive matplotlib backend) the plot is skipped and the footer says why.

The file itself (``.partial``, flushing, renaming, reading) is in
:mod:`~nmpc_gym.realtime.log_file`, the plot in :mod:`~nmpc_gym.realtime.live_plot`; their
public names are importable from here too.
"""

from __future__ import annotations

import json
import math
import platform
import signal
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.envs.registry import import_modules
from nmpc_gym.jobs import LockedError, RunLock
from nmpc_gym.realtime._deps import require_zmq
from nmpc_gym.realtime.guards import Inbox, SeqWindow, frame_limit, open_publisher
from nmpc_gym.realtime.live_plot import LivePlot, display_available
from nmpc_gym.realtime.log_file import LOG_FORMAT, LOG_VERSION, LogWriter, RunLog, read_log
from nmpc_gym.realtime.log_file import partial_path as partial_path
from nmpc_gym.realtime.messages import (
    APPLIED,
    SCHEMA_VERSION,
    MessageError,
    decode,
    encode,
    make_message,
)
from nmpc_gym.realtime.settings import Endpoints, LoggerSettings

__all__ = ["LOG_FORMAT", "LivePlot", "LogWriter", "RunLog", "display_available", "lock_log",
           "read_log", "run_logger"]

BEACON_INTERVAL = 0.05
#: Most messages written between two flushes.
BATCH = 2000


class _Stop:
    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.requested = True


def _versions() -> dict[str, str]:
    zmq = require_zmq()
    return {"python": platform.python_version(), "nmpc_gym": nmpc_gym.__version__,
            "numpy": np.__version__, "pyzmq": zmq.__version__, "libzmq": zmq.zmq_version()}


def _line(raw: bytes, msg: dict[str, Any], logged_at: float) -> bytes:
    """The log line of a checked message: its payload with ``logged_at`` in front."""
    body = raw.strip()
    if body.startswith(b"{") and b"\n" not in body and b"\r" not in body and body != b"{}":
        return b'{"logged_at":%.6f,%s' % (logged_at, body[1:])
    return json.dumps({"logged_at": logged_at, **msg}, separators=(",", ":")).encode()


def _check_arguments(settings: LoggerSettings, endpoints: Endpoints) -> None:
    if not isinstance(settings, LoggerSettings):
        raise TypeError(f"settings must be LoggerSettings, got {type(settings).__name__}")
    if not isinstance(endpoints, Endpoints):
        raise TypeError(f"endpoints must be Endpoints, got {type(endpoints).__name__}")
    if endpoints.logger is None:
        raise ValueError("the logger needs endpoints.logger (the address of its ready message)")


def _install_signal_handlers(stop: _Stop) -> dict[int, Any]:
    """Let SIGTERM and SIGINT set ``stop``; returns the handlers replaced (none outside
    the main thread, where the logger runs without signal handling)."""
    old = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            old[sig] = signal.signal(sig, stop)
        except ValueError:  # not the main thread: run without signal handling
            pass
    return old


def _restore_signal_handlers(old: dict[int, Any]) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)


def lock_log(path: str | Path) -> RunLock:
    """Lock the log ``path`` for this process (:class:`nmpc_gym.jobs.RunLock` on its
    resolved path; release it with ``.release()``).

    :raises nmpc_gym.jobs.LockedError: if another run writes this log.
    """
    lock = RunLock(path)
    try:
        return lock.acquire()
    except LockedError as exc:
        raise LockedError(f"the log {path} is in use by another run ({exc}); give another "
                          "log path (--log)", exc.lock_file, exc.holder) from None


def _open_sockets(zmq: Any, endpoints: Endpoints, max_frame: int
                  ) -> tuple[Any, list[Inbox], Any]:
    """The context, one SUB socket each on the plant's and the controller's address (all
    topics), and the PUB socket of the logger's ``ready`` message."""
    ctx = zmq.Context()
    inboxes = [Inbox(ctx, endpoints.measurements, "plant", (b"",), max_frame),
               Inbox(ctx, endpoints.commands, "controller", (b"",), max_frame)]
    pub = open_publisher(ctx, endpoints.logger, 500)
    return ctx, inboxes, pub


def _frame_limit(settings: LoggerSettings) -> int:
    """:func:`~nmpc_gym.realtime.guards.frame_limit` of the run's env."""
    env = gym.make(settings.env_id, **settings.env_kwargs)
    try:
        return frame_limit(env.unwrapped)
    finally:
        env.close()


def _header(settings: LoggerSettings, endpoints: Endpoints) -> dict[str, Any]:
    """The log's first line."""
    return {
        "kind": "header", "format": LOG_FORMAT, "log_version": LOG_VERSION,
        "schema": SCHEMA_VERSION, "env_id": settings.env_id,
        "endpoints": {"measurements": endpoints.measurements, "commands": endpoints.commands,
                      "logger": endpoints.logger},
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(), "metadata": settings.metadata,
    }


def _open_live_plot(settings: LoggerSettings) -> tuple[LivePlot | None, str]:
    """The live plot (if asked for and a display is there) and what the footer says of
    it: ``"on"``, ``"off"`` or ``"skipped: <why>"``."""
    if not settings.live_plot:
        return None, "off"
    ok, why = display_available()
    if not ok:
        return None, f"skipped: {why}"
    import matplotlib.pyplot as plt

    plt.ion()
    plot = LivePlot(settings.env_id)
    plt.show(block=False)
    return plot, "on"


class _SampleCounts:
    """What the ``step`` records logged say of the samples: how many, the deadline
    misses, which input was applied (``applied``: command / plan / hold / safe; a record
    without the field counts from its ``held`` / ``safe`` flags) and which plan rows."""

    def __init__(self) -> None:
        self.steps = self.misses = 0
        self.applied: Counter[str] = Counter({a: 0 for a in APPLIED})
        self.plan_rows: Counter[int] = Counter()

    def add(self, step: dict[str, Any]) -> None:
        self.steps += 1
        self.misses += not step["deadline_met"]
        applied = step.get("applied")
        if applied is None:
            applied = "safe" if step["safe"] else "hold" if step["held"] else "command"
        self.applied[applied] += 1
        if applied == "plan":
            self.plan_rows[int(step.get("plan_row", -1))] += 1

    def as_dict(self) -> dict[str, Any]:
        return {"steps": self.steps, "deadline_misses": self.misses,
                "applied": dict(self.applied),
                "plan_rows": {str(r): self.plan_rows[r] for r in sorted(self.plan_rows)}}


class _Logger:
    """One run of the logger process: its sockets, file and live plot, and its counts.

    :meth:`run` is the loop: stop when :meth:`stop_reason` says so, send the ``ready``
    beacon during the start-up handshake, redraw the live plot, and log each batch of
    received messages (:meth:`take` for one message); :meth:`close` writes the footer and
    closes everything.
    """

    def __init__(self, settings: LoggerSettings, endpoints: Endpoints, zmq: Any) -> None:
        self.settings = settings
        self.zmq = zmq
        self.max_frame = _frame_limit(settings)
        self.ctx, self.inboxes, self.pub = _open_sockets(zmq, endpoints, self.max_frame)
        self.poller = zmq.Poller()
        for inbox in self.inboxes:
            inbox.register(self.poller)
        self.window = SeqWindow()
        self.wall_dt = math.nan  # from the plant's hello
        self.writer = LogWriter(settings.path, _header(settings, endpoints),
                                settings.fsync_interval)
        self.plot, self.plot_state = _open_live_plot(settings)
        # what was received (the footer's figures)
        self.counts: Counter[str] = Counter()
        self.repeats: Counter[str] = Counter()  # hello / ready beacons not written
        self.seen_first: set[tuple[str, str]] = set()  # (kind, source) of written beacons
        self.last_seq: dict[str, int] = {}
        self.lost: Counter[str] = Counter()
        self.samples = _SampleCounts()
        self.rejected = 0
        self.summaries: dict[str, dict[str, Any]] = {}  # of the end messages, per source
        # the start-up handshake and the end of the run
        self.hello = self.controller_ready = self.started = False
        self.plant_end_at: float | None = None
        self.reason = ""
        # clocks (time.monotonic())
        self.t_start = time.monotonic()
        self.last_msg = self.t_start
        self.last_beacon = -np.inf
        self.last_draw = 0.0

    # ------------------------------------------------------------------------ the loop
    def run(self, stop: _Stop) -> None:
        """Log until it is time to stop; :attr:`reason` says why."""
        while True:
            now = time.monotonic()
            reason = self.stop_reason(now, stop)
            if reason:
                self.reason = reason
                return
            self.send_ready_beacon(now)
            self.redraw(now)
            if not self.poller.poll(int(BEACON_INTERVAL * 1000)):
                continue
            self.receive_batch()
            self.writer.flush()

    def stop_reason(self, now: float, stop: _Stop) -> str:
        """Why the logger stops now, or ``""`` to go on."""
        s = self.settings
        if stop.requested:
            return "stopped by a signal"
        if "controller" in self.summaries and self.plant_end_at is not None:
            return "plant and controller ended"
        if self.plant_end_at is not None and now - self.plant_end_at > s.end_grace:
            return "plant ended; no end message from the controller"
        if not self.started and now - self.t_start > s.startup_timeout:
            return "startup timeout"
        if self.started and now - self.last_msg > s.idle_timeout:
            return f"no message for {s.idle_timeout} s"
        return ""

    def send_ready_beacon(self, now: float) -> None:
        """Once the plant's ``hello`` and the controller's ``ready`` arrived and until the
        first sample: publish the logger's ``ready`` every :data:`BEACON_INTERVAL` s."""
        if self.hello and self.controller_ready and not self.started and \
                now - self.last_beacon >= BEACON_INTERVAL:
            if not self.window.started:  # the plant's clock starts after this
                self.window.start(now, self.wall_dt)
            self.pub.send_multipart(encode(make_message("ready", "logger",
                                                        env_id=self.settings.env_id)))
            self.last_beacon = now

    def redraw(self, now: float) -> None:
        """Redraw the live plot, at most four times a second."""
        if self.plot is not None and now - self.last_draw > 0.25:
            self.plot.draw()
            self.last_draw = now

    def receive_batch(self) -> None:
        """Log the messages waiting, at most :data:`BATCH` per peer; then note the
        connections dropped (once the peer's queue is empty, so that a peer's ``end``,
        sent before it closed, is in hand first)."""
        for inbox in self.inboxes:
            for _ in range(BATCH):
                frames = inbox.recv()
                if frames is None:
                    self.note_drops(inbox)
                    break
                self.take(frames, inbox.peer)

    def note_drops(self, inbox: Inbox) -> None:
        """Count and record the connections to ``inbox``'s peer that ZeroMQ dropped
        (not those after the peer's ``end``: it closed at the end of its run)."""
        n = inbox.new_drops()
        if not n:
            return
        if inbox.peer in self.summaries:
            inbox.drops -= n
            return
        self.writer.write({
            "kind": "dropped", "logged_at": time.time(), "peer": inbox.peer, "count": n,
            "reason": f"ZeroMQ dropped the connection to the {inbox.peer}: a frame over "
                      f"{self.max_frame} bytes, or the {inbox.peer} went away"})

    # ------------------------------------------------------------------------ messages
    def take(self, frames: list[bytes], peer: str) -> None:
        """Log one message received on ``peer``'s socket (a ``rejected`` record if it is
        malformed, claims another sender or has an implausible sequence number)."""
        logged_at = time.time()
        self.last_msg = time.monotonic()
        try:
            msg = decode(frames, sender=peer)
            if msg["kind"] in ("measurement", "step"):
                why = self.window.check(msg["seq"], self.last_msg)
                if why is not None:
                    raise MessageError(f"{msg['kind']}: {why}")
            elif msg["kind"] == "hello" and math.isnan(self.wall_dt):
                self.wall_dt = float(msg["wall_dt"])
        except MessageError as exc:  # whatever the frames hold (see decode)
            self.reject(frames, exc, logged_at)
            return
        kind, source = msg["kind"], msg["source"]
        if kind in ("hello", "ready") and self.is_repeated_beacon(kind, source):
            return
        self.counts[kind] += 1
        if kind in ("measurement", "step"):
            self.on_sample(kind, msg["seq"])
            if kind == "step":
                self.samples.add(msg)
        elif kind == "end":
            self.on_end(source, msg["summary"])
        self.writer.write_raw(_line(frames[1], msg, logged_at))
        if self.plot is not None:
            self.plot.update(msg)  # skips signals of the wrong length (a checked message)

    def reject(self, frames: list[bytes], exc: MessageError, logged_at: float) -> None:
        """Count a malformed message and write its ``rejected`` record."""
        self.rejected += 1
        topic = bytes(frames[0][:40]).decode("ascii", "replace") if frames else ""
        self.writer.write({"kind": "rejected", "logged_at": logged_at,
                           "reason": str(exc)[:200], "topic": topic})

    def is_repeated_beacon(self, kind: str, source: str) -> bool:
        """Note a ``hello`` or ``ready``; true (count it, do not write it) when its sender
        sent one of this kind before."""
        if kind == "hello":
            self.hello = True
        elif source == "controller":
            self.controller_ready = True
        if (kind, source) in self.seen_first:
            self.repeats[kind] += 1
            return True
        self.seen_first.add((kind, source))
        return False

    def on_sample(self, kind: str, seq: int) -> None:
        """A ``measurement`` or ``step``: the run started; count the sequence gap."""
        self.started = True
        prev = self.last_seq.get(kind, -1)
        if seq > prev + 1:
            self.lost[kind] += seq - prev - 1
        self.last_seq[kind] = max(prev, seq)

    def on_end(self, source: str, summary: dict[str, Any]) -> None:
        """An ``end`` message: keep its summary; the plant's starts the end grace."""
        self.summaries[source] = summary
        if source == "plant":
            self.plant_end_at = time.monotonic()

    # ------------------------------------------------------------------------ the end
    def close(self) -> tuple[Path, dict[str, Any]]:
        """Write the footer and close the file, the plot and the sockets; returns the
        log's path and the footer."""
        footer = {
            "kind": "footer", "complete": "plant" in self.summaries,
            "reason": self.reason if self.reason else "logger failed",
            "messages": dict(self.counts), "samples": self.samples.as_dict(),
            "repeated_beacons": dict(self.repeats), "rejected": self.rejected,
            "lost": dict(self.lost),
            "dropped_connections": {i.peer: i.drops for i in self.inboxes},
            "plant_summary": self.summaries.get("plant"),
            "controller_summary": self.summaries.get("controller"),
            "live_plot": self.plot_state,
            "closed": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        path = self.writer.close(footer)
        if self.plot is not None:
            self.plot.close()
        for inbox in self.inboxes:
            inbox.close()
        self.pub.close()
        self.ctx.term()
        return path, footer

    def summary(self, path: Path, footer: dict[str, Any]) -> dict[str, Any]:
        """What :func:`run_logger` returns."""
        return {
            "path": str(path), "complete": footer["complete"], "reason": footer["reason"],
            "lines": self.writer.lines, "messages": dict(self.counts),
            "samples": footer["samples"],
            "rejected": self.rejected, "lost": dict(self.lost),
            "dropped_connections": footer["dropped_connections"], "live_plot": self.plot_state,
        }


def run_logger(settings: LoggerSettings, endpoints: Endpoints) -> dict[str, Any]:
    """Run the logger process (see the module docstring) and return its figures.

    Parameters
    ----------
    settings : LoggerSettings
        The file, live plot and timeouts.
    endpoints : Endpoints
        The logger subscribes to ``endpoints.measurements`` and ``endpoints.commands`` and
        binds ``endpoints.logger`` (which must be set) for its ``ready`` message.

    Returns
    -------
    dict
        ``path``, ``complete``, ``reason``, ``messages`` (per kind), ``rejected``,
        ``lost``, ``live_plot`` (``"on"`` or why it was skipped), ... (also the footer).

    Raises
    ------
    TypeError, ValueError
        If the settings or endpoints are wrong.
    nmpc_gym.jobs.LockedError
        If another run writes the same log (with ``settings.lock``; :func:`lock_log`).
    """
    _check_arguments(settings, endpoints)
    zmq = require_zmq()
    import_modules(settings.imports)
    lock = lock_log(settings.path) if settings.lock else None
    try:
        stop = _Stop()
        old_handlers = _install_signal_handlers(stop)
        try:
            log = _Logger(settings, endpoints, zmq)
            try:
                log.run(stop)
            finally:
                path, footer = log.close()
        finally:
            _restore_signal_handlers(old_handlers)
    finally:
        if lock is not None:
            lock.release()
    return log.summary(path, footer)

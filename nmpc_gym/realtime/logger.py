"""The logger process: records every message of a run to a JSON-lines file.

File format (one JSON object per line, like the evaluator's ``results.jsonl``):

- line 1, the header: ``{"kind": "header", "format": "nmpc_gym.realtime.log",
  "log_version": 1, "schema": <message schema>, "env_id", "endpoints", "created",
  "versions", "metadata"}``;
- one line per received message: the message itself (see
  :mod:`nmpc_gym.realtime.messages`) with ``logged_at`` (the logger's ``time.time()`` on
  receipt) added; of the ``hello`` and ``ready`` messages repeated during the start-up only
  the first of each sender is written (the others are counted);
- ``{"kind": "rejected", "logged_at", "reason", "topic"}`` for each malformed message;
- the last line, the footer: ``{"kind": "footer", "complete", "reason", "messages"
  (count per kind), "rejected", "lost" (sequence gaps the logger saw, per kind),
  "plant_summary", "controller_summary", "closed"}``. ``complete`` is true when the
  plant's ``end`` message arrived (the whole run is in the file).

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
"""

from __future__ import annotations

import json
import os
import platform
import signal
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import zmq

import nmpc_gym
from nmpc_gym.realtime.messages import SCHEMA_VERSION, MessageError, decode, encode, make_message
from nmpc_gym.realtime.settings import Endpoints, LoggerSettings

__all__ = ["LOG_FORMAT", "LivePlot", "LogWriter", "RunLog", "display_available", "read_log",
           "run_logger"]

LOG_FORMAT = "nmpc_gym.realtime.log"
LOG_VERSION = 1
BEACON_INTERVAL = 0.05
#: Most messages written between two flushes.
BATCH = 2000
_PARTIAL = ".partial"


def partial_path(path: str | os.PathLike) -> Path:
    """Where the log is written until it is closed (``<path>.partial``)."""
    p = Path(path)
    return p.with_name(p.name + _PARTIAL)


class LogWriter:
    """A JSON-lines file written as ``<path>.partial`` and renamed to ``path`` on close.

    Parameters
    ----------
    path : path-like
        The final file.
    header : dict
        The first line (JSON values).
    fsync_interval : float
        :meth:`flush` also fsyncs when this many seconds passed since the last fsync.
    """

    def __init__(self, path: str | os.PathLike, header: dict[str, Any],
                 fsync_interval: float = 1.0):
        self.path = Path(path)
        self.partial = partial_path(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.partial, "wb")  # noqa: SIM115 (closed in close())
        self.fsync_interval = float(fsync_interval)
        self._last_sync = time.monotonic()
        self.lines = 0
        self.closed = False
        self.write(header)
        self.flush()

    def write(self, record: dict[str, Any]) -> None:
        """Append one JSON object as a line."""
        self.write_raw(json.dumps(record, separators=(",", ":"), allow_nan=False).encode())

    def write_raw(self, line: bytes) -> None:
        """Append one line that already is a JSON object without line breaks."""
        self._fh.write(line)
        self._fh.write(b"\n")
        self.lines += 1

    def flush(self, force_sync: bool = False) -> None:
        """Hand the buffered lines to the OS; fsync when due (or ``force_sync``)."""
        self._fh.flush()
        now = time.monotonic()
        if force_sync or now - self._last_sync >= self.fsync_interval:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def close(self, footer: dict[str, Any]) -> Path:
        """Write ``footer``, fsync and rename the file to its final path; return it."""
        if self.closed:
            return self.path
        self.write(footer)
        self.flush(force_sync=True)
        self._fh.close()
        os.replace(self.partial, self.path)
        if os.name == "posix":
            fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        self.closed = True
        return self.path


@dataclass(frozen=True)
class RunLog:
    """A log read by :func:`read_log`.

    Attributes
    ----------
    path : Path
        The file read (``<path>.partial`` for an unfinished log).
    header : dict
        The first line.
    records : list of dict
        Every line between header and footer (messages and ``rejected`` records).
    footer : dict or None
        The last line, ``None`` for an unfinished log.
    partial : bool
        Whether the file read was the ``.partial`` one.
    bad_lines : int
        Lines that were not JSON objects (a cut-off last line of a killed logger).
    """

    path: Path
    header: dict[str, Any]
    records: list[dict[str, Any]]
    footer: dict[str, Any] | None
    partial: bool
    bad_lines: int

    @property
    def complete(self) -> bool:
        """True when the log was closed and the plant's ``end`` message is in it."""
        return self.footer is not None and bool(self.footer.get("complete"))

    def of_kind(self, kind: str) -> list[dict[str, Any]]:
        """The records of one kind (``"measurement"``, ``"command"``, ``"step"``, ...)."""
        return [r for r in self.records if r.get("kind") == kind]


def read_log(path: str | os.PathLike) -> RunLog:
    """Read a run's log (or, if it was not closed, its ``.partial`` file).

    Parameters
    ----------
    path : path-like
        The log's final path (or the ``.partial`` path itself).

    Returns
    -------
    RunLog

    Raises
    ------
    FileNotFoundError
        If neither ``path`` nor ``<path>.partial`` exists.
    ValueError
        If the first line is not a header of this format.
    """
    p = Path(path)
    if not p.exists():
        if partial_path(p).exists():
            p = partial_path(p)
        else:
            raise FileNotFoundError(f"no log at {p} (nor {partial_path(p)})")
    header: dict[str, Any] | None = None
    records: list[dict[str, Any]] = []
    footer: dict[str, Any] | None = None
    bad = 0
    with open(p, "rb") as fh:
        for raw in fh:
            try:
                rec = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                bad += 1
                continue
            if not isinstance(rec, dict):
                bad += 1
                continue
            if header is None:
                if rec.get("kind") != "header" or rec.get("format") != LOG_FORMAT:
                    raise ValueError(f"{p} does not start with a {LOG_FORMAT} header")
                header = rec
            elif rec.get("kind") == "footer":
                footer = rec
            else:
                records.append(rec)
    if header is None:
        raise ValueError(f"{p} is empty (no header)")
    return RunLog(p, header, records, footer, p.name.endswith(_PARTIAL), bad)


def display_available() -> tuple[bool, str]:
    """Whether a live matplotlib window can be opened here, and if not, why."""
    try:
        import matplotlib
    except ImportError:
        return False, "matplotlib is not installed"
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return False, "no display (DISPLAY / WAYLAND_DISPLAY unset)"
    backend = str(matplotlib.get_backend()).lower()
    if backend in ("agg", "pdf", "ps", "svg", "cairo", "template") or "inline" in backend:
        return False, f"matplotlib backend {backend!r} is not interactive"
    return True, ""


class LivePlot:
    """The control inputs, states and measured outputs of the last ``window`` seconds.

    Feed it messages with :meth:`update`; :meth:`draw` redraws (cheap enough for a few
    times a second). Works with any matplotlib backend (``Agg`` for tests).

    Parameters
    ----------
    env_id : str
        The env (for the signal names).
    window : float
        Seconds of simulated time shown.
    """

    def __init__(self, env_id: str, window: float = 5.0):
        import gymnasium as gym
        import matplotlib.pyplot as plt

        env = gym.make(env_id)
        base = env.unwrapped
        self.dt = float(base.dt)
        self.ny = int(base.model.ny)
        self.window = float(window)
        names = getattr(base.model, "state_names", None)
        self._state_names = list(names) if names else [f"x{i}" for i in range(base.model.nx)]
        env.close()
        n = int(np.ceil(self.window / self.dt)) + 1
        self._u: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self._x: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self._y: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self.fig, self.axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
        titles = ("control input u", "state x", "measured output y")
        for ax, title in zip(self.axes, titles):
            ax.set_title(title, fontsize=9)
            ax.grid(True, alpha=0.3)
        self.axes[-1].set_xlabel("simulated time [s]")
        self.fig.suptitle(f"{env_id} (real time)")
        self._lines: list[list[Any]] = [[], [], []]
        self._plt = plt

    def update(self, message: dict[str, Any]) -> None:
        """Take one (checked) message; only ``step`` and ``measurement`` are drawn."""
        kind = message.get("kind")
        if kind == "step":
            t = (message["seq"] + 1) * self.dt
            self._u.append((t, message["input"]))
            self._x.append((t, message["state"]))
        elif kind == "measurement":
            self._y.append((message["sim_time"], message["obs"][: self.ny]))

    def draw(self) -> None:
        """Redraw with the data received so far."""
        for i, (ax, data) in enumerate(zip(self.axes, (self._u, self._x, self._y))):
            if not data:
                continue
            t = np.fromiter((d[0] for d in data), dtype=np.float64, count=len(data))
            v = np.asarray([d[1] for d in data], dtype=np.float64)
            lines = self._lines[i]
            if len(lines) != v.shape[1]:
                for line in lines:
                    line.remove()
                labels = self._state_names if i == 1 else [f"{'uxy'[i]}{j + 1}"
                                                           for j in range(v.shape[1])]
                lines[:] = [ax.plot([], [], lw=1, label=labels[j] if j < len(labels) else None)[0]
                            for j in range(v.shape[1])]
                ax.legend(loc="upper left", fontsize=7, ncol=min(6, v.shape[1]))
            for j, line in enumerate(lines):
                line.set_data(t, v[:, j])
            ax.relim()
            ax.autoscale_view()
        self.fig.canvas.draw_idle()
        self.fig.canvas.flush_events()

    def close(self) -> None:
        """Close the figure."""
        self._plt.close(self.fig)


class _Stop:
    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: Any) -> None:
        self.requested = True


def _versions() -> dict[str, str]:
    return {"python": platform.python_version(), "nmpc_gym": nmpc_gym.__version__,
            "numpy": np.__version__, "pyzmq": zmq.__version__, "libzmq": zmq.zmq_version()}


def _line(raw: bytes, msg: dict[str, Any], logged_at: float) -> bytes:
    """The log line of a checked message: its payload with ``logged_at`` in front."""
    body = raw.strip()
    if body.startswith(b"{") and b"\n" not in body and b"\r" not in body and body != b"{}":
        return b'{"logged_at":%.6f,%s' % (logged_at, body[1:])
    return json.dumps({"logged_at": logged_at, **msg}, separators=(",", ":")).encode()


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
    """
    if not isinstance(settings, LoggerSettings):
        raise TypeError(f"settings must be LoggerSettings, got {type(settings).__name__}")
    if not isinstance(endpoints, Endpoints):
        raise TypeError(f"endpoints must be Endpoints, got {type(endpoints).__name__}")
    if endpoints.logger is None:
        raise ValueError("the logger needs endpoints.logger (the address of its ready message)")
    stop = _Stop()
    old = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            old[sig] = signal.signal(sig, stop)
        except ValueError:  # not the main thread: run without signal handling
            pass
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVHWM, 0)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoints.measurements)
    sub.connect(endpoints.commands)
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 500)
    pub.bind(endpoints.logger)
    header = {
        "kind": "header", "format": LOG_FORMAT, "log_version": LOG_VERSION,
        "schema": SCHEMA_VERSION, "env_id": settings.env_id,
        "endpoints": {"measurements": endpoints.measurements, "commands": endpoints.commands,
                      "logger": endpoints.logger},
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": _versions(), "metadata": settings.metadata,
    }
    writer = LogWriter(settings.path, header, settings.fsync_interval)
    plot: LivePlot | None = None
    plot_state = "off"
    if settings.live_plot:
        ok, why = display_available()
        if ok:
            import matplotlib.pyplot as plt

            plt.ion()
            plot = LivePlot(settings.env_id)
            plt.show(block=False)
            plot_state = "on"
        else:
            plot_state = f"skipped: {why}"
    counts: Counter[str] = Counter()
    repeats: Counter[str] = Counter()
    seen_first: set[tuple[str, str]] = set()
    last_seq: dict[str, int] = {}
    lost: Counter[str] = Counter()
    rejected = 0
    summaries: dict[str, dict[str, Any]] = {}
    hello = controller_ready = started = False
    t_start = time.monotonic()
    last_msg = t_start
    last_beacon = -np.inf
    last_draw = 0.0
    plant_end_at: float | None = None
    reason = ""
    try:
        while True:
            now = time.monotonic()
            if stop.requested:
                reason = "stopped by a signal"
                break
            if "controller" in summaries and plant_end_at is not None:
                reason = "plant and controller ended"
                break
            if plant_end_at is not None and now - plant_end_at > settings.end_grace:
                reason = "plant ended; no end message from the controller"
                break
            if not started and now - t_start > settings.startup_timeout:
                reason = "startup timeout"
                break
            if started and now - last_msg > settings.idle_timeout:
                reason = f"no message for {settings.idle_timeout} s"
                break
            if hello and controller_ready and not started and \
                    now - last_beacon >= BEACON_INTERVAL:
                pub.send_multipart(encode(make_message("ready", "logger",
                                                       env_id=settings.env_id)))
                last_beacon = now
            if plot is not None and now - last_draw > 0.25:
                plot.draw()
                last_draw = now
            if not sub.poll(int(BEACON_INTERVAL * 1000)):
                continue
            n = 0
            while n < BATCH:
                try:
                    frames = sub.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                n += 1
                logged_at = time.time()
                last_msg = time.monotonic()
                try:
                    msg = decode(frames)
                except MessageError as exc:
                    rejected += 1
                    topic = bytes(frames[0][:40]).decode("ascii", "replace") if frames else ""
                    writer.write({"kind": "rejected", "logged_at": logged_at,
                                  "reason": str(exc)[:200], "topic": topic})
                    continue
                kind, source = msg["kind"], msg["source"]
                if kind in ("hello", "ready"):
                    if kind == "hello":
                        hello = True
                    elif source == "controller":
                        controller_ready = True
                    if (kind, source) in seen_first:
                        repeats[kind] += 1
                        continue
                    seen_first.add((kind, source))
                counts[kind] += 1
                if kind in ("measurement", "step"):
                    started = True
                    seq = msg["seq"]
                    prev = last_seq.get(kind, -1)
                    if seq > prev + 1:
                        lost[kind] += seq - prev - 1
                    last_seq[kind] = max(prev, seq)
                elif kind == "end":
                    summaries[source] = msg["summary"]
                    if source == "plant":
                        plant_end_at = time.monotonic()
                writer.write_raw(_line(frames[1], msg, logged_at))
                if plot is not None:
                    plot.update(msg)
            writer.flush()
    finally:
        footer = {
            "kind": "footer", "complete": "plant" in summaries,
            "reason": reason or "logger failed", "messages": dict(counts),
            "repeated_beacons": dict(repeats), "rejected": rejected, "lost": dict(lost),
            "plant_summary": summaries.get("plant"),
            "controller_summary": summaries.get("controller"),
            "live_plot": plot_state,
            "closed": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        path = writer.close(footer)
        if plot is not None:
            plot.close()
        sub.close()
        pub.close()
        ctx.term()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return {
        "path": str(path), "complete": footer["complete"], "reason": footer["reason"],
        "lines": writer.lines, "messages": dict(counts), "rejected": rejected,
        "lost": dict(lost), "live_plot": plot_state,
    }

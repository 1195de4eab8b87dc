"""The run log's file: written as ``<path>.partial``, renamed to ``<path>`` when closed.

:class:`LogWriter` writes the JSON lines (flushed per batch, fsync'ed every
``fsync_interval`` seconds, atomically renamed on close) and :func:`read_log` reads a log,
finished or not, into a :class:`RunLog`. What the lines hold (header, messages,
``rejected`` records, footer) is described in :mod:`nmpc_gym.realtime.logger`, whose
process writes them.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["LOG_FORMAT", "LOG_VERSION", "LogWriter", "RunLog", "partial_path", "read_log"]

LOG_FORMAT = "nmpc_gym.realtime.log"
LOG_VERSION = 1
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

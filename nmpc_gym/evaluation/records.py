"""The results of ``nmpc-gym evaluate``: one JSON object per episode, one per line.

:class:`ResultsFile` reads such a file tolerantly (a line that is not a valid record is
reported and skipped, so its episode is run again; a run removes such lines, keeping a
backup) and appends a record at a time, flushed to disk, which is what makes an
interrupted run resumable; a run holds the file's lock (:class:`nmpc_gym.jobs.RunLock`),
so two runs cannot write one file. :func:`record_key` is the identity of a record's episode (the
:attr:`nmpc_gym.evaluation.episodes.EpisodeTask.key` of its task) and :func:`jsonable` turns a
record's numpy values into JSON ones.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.jobs import LockedError, RunLock, atomic_write_bytes

__all__ = ["TIMING_FIELDS", "ResultsFile", "ResultsLockedError", "jsonable", "record_key"]

#: Record fields that depend on the machine's speed, not on the seeds.
TIMING_FIELDS = ("wall_time_s", "solver")


def _print_stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def record_key(record: dict[str, Any]
               ) -> tuple[str, str, str, int, int | None, int | None, str | None]:
    """The :attr:`nmpc_gym.evaluation.episodes.EpisodeTask.key` of a results record: env, scenario,
    agent, episode seed, episode cut, and for a learned policy its training seed and the
    fingerprint of its model file (``model``), so that an episode of a retrained agent
    is never taken for one of the agent it replaced."""
    seed = record.get("train_seed")
    return (record["env_id"], record["scenario"], record["agent"], int(record["seed"]),
            record.get("max_episode_steps"), None if seed is None else int(seed),
            record.get("model"))


def jsonable(value: Any) -> Any:
    """``value`` with numpy types turned into Python ones and non-finite floats into None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


class ResultsLockedError(LockedError):
    """Another run holds the results file (the message names the file and its holder)."""


class ResultsFile:
    """The JSON-lines results of a run, read tolerantly and appended to line by line.

    Locking: :meth:`locked` holds an exclusive, non-blocking lock (``flock`` on
    ``<results>.lock``, which holds the owner's pid) for as long as a run writes the file
    (:func:`nmpc_gym.evaluation.run.run_tasks` takes it), so a second run on the same file fails at
    once with :class:`ResultsLockedError` instead of running the same episodes again. The
    operating system releases the lock when its process ends, however it ends; the lock
    file is removed on release.

    Repair: ``load(repair=True)`` (under the lock) removes the lines that are not valid
    records (e.g. the last line of a run killed while writing it) from the file, keeping
    the original as ``<results>.corrupt-<YYYYmmdd-HHMMSS>``, so they are reported once,
    not on every resume.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.corrupted: list[tuple[int, str]] = []
        self.backup: Path | None = None  # of the last repair
        self._lock: RunLock | None = None

    @property
    def lock_path(self) -> Path:
        """``<results>.lock`` (beside the results file's resolved path)."""
        return RunLock(self.path).path

    @contextlib.contextmanager
    def locked(self) -> Iterator[ResultsFile]:
        """Hold the exclusive lock of the file (:class:`nmpc_gym.jobs.RunLock`;
        reentrant for this object).

        Raises
        ------
        ResultsLockedError
            If another run (any process, or another :class:`ResultsFile` of this one)
            holds it.
        """
        if self._lock is not None:
            yield self
            return
        lock = RunLock(self.path)
        try:
            lock.acquire()
        except LockedError as exc:
            raise ResultsLockedError(
                f"the results file {self.path} is in use by another run ({exc}): two runs "
                "writing one file would run its episodes twice. Wait for that run to end or "
                "give this one another results file.", exc.lock_file, exc.holder) from None
        self._lock = lock
        try:
            yield self
        finally:
            self._lock = None
            lock.release()

    def load(self, report: Callable[[str], None] | None = None,
             repair: bool = False) -> list[dict[str, Any]]:
        """The valid records; lines that are not a JSON object with the key fields are
        skipped and reported in one message (``report``, default stderr); with
        ``repair`` they are also removed from the file (under the lock; the original is
        kept as :attr:`backup`, ``<results>.corrupt-<time>``)."""
        if report is None:
            report = _print_stderr
        self.corrupted = []
        self.backup = None
        if not self.path.is_file():
            return []
        data = self.path.read_bytes()
        records, kept, reasons = [], [], []
        for i, raw in enumerate(data.split(b"\n"), 1):
            if not raw.strip():
                continue
            try:
                rec = json.loads(raw.decode("utf-8"))
                if not isinstance(rec, dict):
                    raise TypeError("not a JSON object")
                record_key(rec)
            except (KeyError, TypeError, ValueError, RecursionError) as exc:
                self.corrupted.append((i, raw.decode("utf-8", "replace")))
                reasons.append(f"line {i} ({type(exc).__name__}: {str(exc)[:80]})")
                continue
            records.append(rec)
            kept.append(raw)
        if not self.corrupted:
            return records
        what = (f"{self.path}: {len(self.corrupted)} corrupted results line(s) skipped: "
                f"{'; '.join(reasons)}")
        if repair:
            with self.locked():
                self.backup = self._rewrite(kept)
            what += (f"; removed from the file (the original is kept as {self.backup}), "
                     "so they are not reported again")
        report(what + "; their episodes are run again")
        return records

    def _rewrite(self, lines: list[bytes]) -> Path:
        """Replace the file by ``lines`` (atomically), keeping the original as the
        returned backup."""
        stamp = time.strftime("%Y%m%d-%H%M%S")
        backup = self.path.with_name(f"{self.path.name}.corrupt-{stamp}")
        n = 1
        while backup.exists():
            backup = self.path.with_name(f"{self.path.name}.corrupt-{stamp}-{n}")
            n += 1
        try:
            os.link(self.path, backup)  # the original's data, not a copy
        except OSError:
            shutil.copy2(self.path, backup)
        atomic_write_bytes(self.path, b"".join(line + b"\n" for line in lines))
        return backup
    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a line (after a newline if the file ends without one),
        flushed to disk."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        needs_newline = False
        if self.path.is_file() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                needs_newline = f.read(1) != b"\n"
        with open(self.path, "a", encoding="utf-8") as f:
            if needs_newline:
                f.write("\n")
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())

"""The results of ``nmpc-gym evaluate``: one JSON object per episode, one per line.

:class:`ResultsFile` reads such a file tolerantly (a line that is not a valid record is
reported and skipped, so its episode is run again; a run removes such lines, keeping a
backup) and appends a record at a time, flushed to disk, which is what makes an
interrupted run resumable; a run holds the file's lock (:class:`nmpc_gym.jobs.RunLock`),
so two runs cannot write one file. :func:`record_key` is the identity of a record's episode (the
:attr:`nmpc_gym.evaluation.episodes.EpisodeTask.key` of its task) and :func:`jsonable` turns a
record's numpy values into JSON ones.

A valid record is one that :func:`validate_record` accepts: exactly the fields
:func:`nmpc_gym.evaluation.episodes.execute_task` writes (:data:`RECORD_FIELDS`), each of
its JSON type and range (integers are integers, not ``7.9`` or ``"8"``; numbers are
finite; counts, errors and times are not negative; a non-finite metric is ``null``, as
:func:`jsonable` writes it). A record of another version (a field missing or unknown), a
mistyped or out-of-range value, a line that is not a JSON object: all are set aside like
a truncated line, so their episodes are run again and never reused.
"""

from __future__ import annotations

import contextlib
import errno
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

from nmpc_gym.evaluation.metrics import SOLVE_TIME_BINS
from nmpc_gym.jobs import LockedError, RunLock, atomic_write_bytes

__all__ = ["RECORD_FIELDS", "TIMING_FIELDS", "ResultsFile", "ResultsLockedError",
           "RECORD_INT_MAX", "ResultsWriteError", "jsonable", "record_key", "validate_record"]

#: Record fields that depend on the machine's speed, not on the seeds.
TIMING_FIELDS = ("wall_time_s", "solver")


def _print_stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- the schema
#: A check of one value: raises ``TypeError``/``ValueError`` naming ``where`` when bad.
Check = Callable[[Any, str], None]
#: The largest integer a record holds (seeds, counts): numpy's seeds and counts are 64-bit.
RECORD_INT_MAX = 2**63 - 1
_INT_MAX = RECORD_INT_MAX


def _bad(where: str, what: str, value: Any, kind: type[Exception] = ValueError) -> Exception:
    return kind(f"{where}: must be {what}, got {repr(value)[:60]}")


def _int(low: int = 0, nullable: bool = False) -> Check:
    what = f"an integer in [{low}, 2**63)" + (" or null" if nullable else "")

    def check(value: Any, where: str) -> None:
        if value is None and nullable:
            return
        if isinstance(value, bool) or not isinstance(value, int):
            raise _bad(where, what, value, TypeError)
        if not low <= value <= _INT_MAX:
            raise _bad(where, what, value)
    return check


def _number(low: float | None = 0.0, low_open: bool = False, nullable: bool = True) -> Check:
    """A finite number (``null``: a non-finite one, as :func:`jsonable` writes it)."""
    bound = "" if low is None else f" {'>' if low_open else '>='} {low:g}"
    what = f"a finite number{bound}" + (" or null" if nullable else "")

    def check(value: Any, where: str) -> None:
        if value is None and nullable:
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _bad(where, what, value, TypeError)
        if not math.isfinite(value) or (low is not None and (
                value < low or (low_open and value == low))):
            raise _bad(where, what, value)
    return check


def _str(nullable: bool = False, empty: bool = True) -> Check:
    what = ("a string" if empty else "a non-empty string") + (" or null" if nullable else "")

    def check(value: Any, where: str) -> None:
        if value is None and nullable:
            return
        if not isinstance(value, str):
            raise _bad(where, what, value, TypeError)
        if not empty and not value:
            raise _bad(where, what, value)
    return check


def _bool(value: Any, where: str) -> None:
    if not isinstance(value, bool):
        raise _bad(where, "true or false", value, TypeError)


def _object(fields: dict[str, Check], nullable: bool = False) -> Check:
    """A JSON object with exactly ``fields`` (none missing, none unknown)."""
    what = f"an object with the fields {', '.join(fields)}" + (" or null" if nullable else "")

    def check(value: Any, where: str) -> None:
        if value is None and nullable:
            return
        if not isinstance(value, dict):
            raise _bad(where, what, value, TypeError)
        missing = [k for k in fields if k not in value]
        unknown = [k for k in value if k not in fields]
        if missing or unknown:
            raise ValueError(f"{where or 'record'}: not a record of this version"
                             + (f"; missing {', '.join(missing)}" if missing else "")
                             + (f"; unknown {', '.join(map(repr, unknown))[:80]}"
                                if unknown else ""))
        for k, field_check in fields.items():
            field_check(value[k], f"{where}.{k}" if where else k)
    return check


def _mapping(values: Check) -> Check:
    """A JSON object of names to values (any names)."""
    def check(value: Any, where: str) -> None:
        if not isinstance(value, dict):
            raise _bad(where, "an object", value, TypeError)
        for k, v in value.items():
            values(v, f"{where}.{k}")
    return check


def _list(items: Check, length: int) -> Check:
    def check(value: Any, where: str) -> None:
        if not isinstance(value, list) or len(value) != length:
            raise _bad(where, f"a list of {length} values", value, TypeError)
        for i, v in enumerate(value):
            items(v, f"{where}[{i}]")
    return check


def _scalar(value: Any, where: str) -> None:
    if value is not None and not isinstance(value, (str, int, float, bool)):
        raise _bad(where, "a string, number, true/false or null", value, TypeError)
    if isinstance(value, float) and not math.isfinite(value):
        raise _bad(where, "finite", value)


def _violations(extra: dict[str, Check]) -> Check:
    return _object({**extra, "steps": _int(), "duration_s": _number(nullable=False),
                    "max_excess": _number()})


#: The fields of an episode record and their checks (what
#: :func:`nmpc_gym.evaluation.episodes.execute_task` writes: the task's identity, the
#: plant, then :func:`nmpc_gym.evaluation.metrics.episode_metrics` and the episode's
#: step counts and wall time).
RECORD_FIELDS: dict[str, Check] = {
    "env_id": _str(empty=False),
    "scenario": _str(empty=False),
    "agent": _str(empty=False),
    "label": _str(),
    "seed": _int(),
    "max_episode_steps": _int(1, nullable=True),
    "train_seed": _int(nullable=True),
    "model": _str(nullable=True),
    "env_kwargs": _mapping(_scalar),
    "plant": _str(),
    "error_unit": _str(),
    "steps": _int(1),
    "sim_time_s": _number(nullable=False),
    "return": _number(low=None),
    "cost_mean": _number(),
    "terminated": _bool,
    "truncated": _bool,
    "termination": _str(nullable=True),
    "rms_error": _number(),
    "max_error": _number(),
    "final_error": _number(),
    "rms_error_components": _mapping(_number()),
    "effort_rms": _mapping(_number()),
    "action_rms": _number(),
    "constraints": _object({
        "input_saturation": _violations({}),
        "state": _violations({"name": _str(nullable=True), "unit": _str(), "limit": _str()}),
    }),
    "solver": _object({
        "p50": _number(), "p99": _number(), "max": _number(), "mean": _number(),
        "deadline_s": _number(low_open=True, nullable=False),
        "deadline_misses": _int(), "failed": _int(),
        "histogram": _list(_int(), len(SOLVE_TIME_BINS) - 1),
    }, nullable=True),
    "env_steps": _int(1),
    "control_steps": _int(1),
    "wall_time_s": _number(nullable=False),
}
_check_record = _object(RECORD_FIELDS)


def validate_record(record: Any) -> None:
    """Check that ``record`` is an episode record of this version: a dict with exactly the
    fields of :data:`RECORD_FIELDS`, each of its type and range.

    :raises TypeError: a value (or the record) of the wrong JSON type.
    :raises ValueError: a field missing or unknown, a value out of range; the message
        names the field (``constraints.state.steps``) and what it must be.
    """
    if not isinstance(record, dict):
        raise TypeError(f"a record must be a JSON object, got {type(record).__name__}")
    _check_record(record, "")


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


class ResultsWriteError(RuntimeError):
    """The results file cannot be written (a directory or device given as the file, no
    space left, no permission); the message names the file and the cause."""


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
        """The valid records (:func:`validate_record`); lines that are not are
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
                validate_record(rec)
            except (TypeError, ValueError, RecursionError) as exc:
                self.corrupted.append((i, raw.decode("utf-8", "replace")))
                reasons.append(f"line {i} ({type(exc).__name__}: {str(exc)[:120]})")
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
    def check_writable(self) -> None:
        """Check, before any episode runs, that the results file can be written: a
        regular file (or none yet) in a folder that exists or can be made and is writable.

        :raises ResultsWriteError: naming the file and what is wrong with it.
        """
        path = self.path
        if path.is_dir():
            raise ResultsWriteError(f"the results file {path} is a directory: give a file "
                                    f"name (e.g. {path / 'results.jsonl'})")
        if path.exists() and not path.is_file():
            raise ResultsWriteError(f"the results file {path} is not a regular file (a "
                                    "device such as /dev/null cannot hold resumable "
                                    "results): give a file name")
        folder = path.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            raise ResultsWriteError(f"the results file {path} cannot be made: {folder} is "
                                    "not a folder")
        if not os.access(folder, os.W_OK | os.X_OK) or (
                path.exists() and not os.access(path, os.W_OK)):
            raise ResultsWriteError(f"the results file {path} is not writable (no "
                                    f"permission in {folder} or on the file)")

    def append(self, record: dict[str, Any]) -> None:
        """Append one record as a line (after a newline if the file ends without one),
        flushed to disk. A write that fails (e.g. no space left on the device) leaves
        the file as it was, without a partial line.

        :raises ResultsWriteError: naming the file and the cause (the ``OSError`` is its
            ``__cause__``).
        """
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            needs_newline = False
            if self.path.is_file() and self.path.stat().st_size > 0:
                with open(self.path, "rb") as f:
                    f.seek(-1, os.SEEK_END)
                    needs_newline = f.read(1) != b"\n"
            data = (("\n" if needs_newline else "") + json.dumps(record) + "\n").encode()
            with open(self.path, "ab", buffering=0) as f:
                start = f.seek(0, os.SEEK_END)
                try:
                    view = memoryview(data)
                    while view:
                        written = f.write(view)
                        if not written:
                            raise OSError(errno.EIO, "the write wrote nothing")
                        view = view[written:]
                    os.fsync(f.fileno())
                except OSError:
                    with contextlib.suppress(OSError):  # no partial line left behind
                        f.truncate(start)
                    raise
        except OSError as exc:
            name = errno.errorcode.get(exc.errno or 0, "")
            raise ResultsWriteError(
                f"could not write the results file {self.path}: {exc.strerror or exc}"
                f"{f' ({name})' if name else ''}; this episode's record was not written "
                "and the file keeps the records written before it. Fix the cause (e.g. free "
                "disk space) and run the same command again: it resumes from the file."
            ) from exc

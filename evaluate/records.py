"""The results of ``python -m evaluate.run``: one JSON object per episode, one per line.

:class:`ResultsFile` reads such a file tolerantly (a line that is not a valid record is
reported and skipped, so its episode is run again) and appends a record at a time, flushed
to disk, which is what makes an interrupted run resumable; :func:`record_key` is the
identity of a record's episode (the :attr:`evaluate.episodes.EpisodeTask.key` of its task)
and :func:`jsonable` turns a record's numpy values into JSON ones.
"""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["TIMING_FIELDS", "ResultsFile", "jsonable", "record_key"]

#: Record fields that depend on the machine's speed, not on the seeds.
TIMING_FIELDS = ("wall_time_s", "solver")


def record_key(record: dict[str, Any]) -> tuple[str, str, str, int, int | None]:
    """The :attr:`evaluate.episodes.EpisodeTask.key` of a results record."""
    return (record["env_id"], record["scenario"], record["agent"], int(record["seed"]),
            record.get("max_episode_steps"))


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


class ResultsFile:
    """The JSON-lines results of a run, read tolerantly and appended to line by line."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.corrupted: list[tuple[int, str]] = []

    def load(self, report: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
        """The valid records; lines that are not a JSON object with the key fields are
        reported (``report``, default stderr) and skipped."""
        report = report or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.corrupted = []
        if not self.path.is_file():
            return []
        records = []
        with open(self.path, encoding="utf-8", errors="replace") as f:
            for i, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                    if not isinstance(rec, dict):
                        raise TypeError("not a JSON object")
                    record_key(rec)
                except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                    self.corrupted.append((i, line.rstrip("\n")))
                    report(f"{self.path}:{i}: corrupted results line skipped ({exc})")
                    continue
                records.append(rec)
        return records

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

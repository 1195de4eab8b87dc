"""The plant's deadline accounting, as data: publication and arrival times in, counts out.

Sample ``k`` is published at ``t_k``; the command that answers it *meets its deadline*
when it is the newest command in hand at ``t_{k+1}`` (when the plant integrates the next
interval). A command for ``k`` received later is *late*; a measurement for which no
command ever arrives is *unanswered*; ``deadline_misses = late + unanswered``. A second
command for the same measurement is a *duplicate* (ignored), an older one received after
a newer one is *stale* (received, so it counts as late, but not applied), and one for a
measurement not yet published is *unsent* (rejected).

:class:`DeadlineBook` keeps these records; the plant (:mod:`~nmpc_gym.realtime.plant`)
feeds it from its loop, and :func:`replay` feeds it from a script of arrival times (the
deterministic tests), so both count the same way.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

__all__ = ["DeadlineBook", "replay"]


class DeadlineBook:
    """The records of ``n`` samples (see the module docstring).

    :param n: samples of the run (>= 1).
    """

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an int >= 1, got {n!r}")
        self.n = n
        self.pub_time = np.full(n, np.nan)
        self.recv_time = np.full(n, np.nan)
        self.applied_on_time = np.zeros(n, dtype=bool)
        self.published = -1  # seq of the newest measurement sent
        self.latest_seq = -1  # seq of the newest command received
        self.duplicates = 0
        self.stale = 0
        self.unsent = 0

    def publish(self, seq: int, t: float) -> None:
        """Measurement ``seq`` was published at ``t``."""
        self.pub_time[seq] = t
        self.published = seq

    def receive(self, seq: int, t: float) -> str:
        """A command for measurement ``seq`` arrived at ``t``; returns what it is:
        ``"newest"`` (the one to apply), ``"stale"``, ``"duplicate"`` or ``"unsent"``."""
        if seq > self.published:
            self.unsent += 1
            return "unsent"
        if not math.isnan(self.recv_time[seq]):
            self.duplicates += 1
            return "duplicate"
        self.recv_time[seq] = t
        if seq < self.latest_seq:
            self.stale += 1
            return "stale"
        self.latest_seq = seq
        return "newest"

    def close(self, seq: int) -> bool:
        """The deadline of measurement ``seq`` (``t_{seq+1}``) has come: whether its
        command is the newest in hand (it met its deadline)."""
        on_time = self.latest_seq == seq
        self.applied_on_time[seq] = on_time
        return on_time

    def received(self) -> np.ndarray:
        """Which measurements got a command (a boolean array)."""
        return ~np.isnan(self.recv_time)

    def latency(self) -> np.ndarray:
        """Publication to receipt of each command received [s], in sample order."""
        received = self.received()
        return (self.recv_time - self.pub_time)[received]

    def counts(self) -> dict[str, int]:
        """``on_time``, ``deadline_misses``, ``late_commands``, ``unanswered``,
        ``commands_received``, ``stale_commands``, ``duplicate_commands`` and
        ``unsent_commands``."""
        received = int(self.received().sum())
        on_time = int(self.applied_on_time.sum())
        return {"on_time": on_time, "deadline_misses": self.n - on_time,
                "late_commands": received - on_time, "unanswered": self.n - received,
                "commands_received": received, "stale_commands": self.stale,
                "duplicate_commands": self.duplicates, "unsent_commands": self.unsent}

    def longest_silence(self, t_start: float, t_end: float) -> float:
        """The longest time between ``t_start`` and ``t_end`` in which no command arrived
        [s] (the whole span when none did)."""
        times = self.recv_time[~np.isnan(self.recv_time)]
        times = np.sort(times[(times >= t_start) & (times <= t_end)])
        edges = np.concatenate(([t_start], times, [t_end]))
        return float(np.max(np.diff(edges)))


def replay(t0: float, wall_dt: float, n: int, arrivals: Iterable[tuple[float, int]]
           ) -> DeadlineBook:
    """The book of a scripted run: sample ``k`` published at ``t0 + k * wall_dt`` and
    closed at ``t0 + (k + 1) * wall_dt``; ``arrivals`` are ``(time, seq)`` of the commands
    (any order; one arriving at a deadline is after it, as in the plant, which closes a
    sample before it reads on). Arrivals after the last deadline count as late.

    :raises ValueError: if ``wall_dt`` is not a finite number > 0.
    """
    if not (math.isfinite(wall_dt) and wall_dt > 0):
        raise ValueError(f"wall_dt must be a finite number > 0, got {wall_dt!r}")
    book = DeadlineBook(n)
    events = sorted((float(t), int(seq)) for t, seq in arrivals)
    i = 0
    for k in range(n):
        book.publish(k, t0 + k * wall_dt)
        deadline = t0 + (k + 1) * wall_dt
        while i < len(events) and events[i][0] < deadline:
            book.receive(events[i][1], events[i][0])
            i += 1
        book.close(k)
    for t, seq in events[i:]:
        book.receive(seq, t)
    return book

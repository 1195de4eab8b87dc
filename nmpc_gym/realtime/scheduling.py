"""CPU affinity and real-time scheduling of the real-time processes, where the OS grants them.

A process of the real-time runner (plant, controller) may ask to run on given CPUs
(``sched_setaffinity``) and under the ``SCHED_FIFO`` real-time policy at a priority
(``sched_setscheduler``); on Linux the latter needs ``CAP_SYS_NICE`` (root, or an
``rtprio`` limit), elsewhere neither call exists. :func:`apply_scheduling` tries what is
asked, never fails because of a refusal, and reports what was granted; the run's summary
carries that report, so a figure measured without real-time scheduling says so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

__all__ = ["Scheduling", "apply_scheduling"]


@dataclass(frozen=True)
class Scheduling:
    """What a process asks for.

    :param cpus: the CPUs to run on (``None``: as inherited).
    :param priority: ``SCHED_FIFO`` priority, 1-99 (0: the normal policy).
    """

    cpus: tuple[int, ...] | None = None
    priority: int = 0

    def __post_init__(self) -> None:
        if self.cpus is not None:
            cpus = tuple(self.cpus)
            if not cpus or any(isinstance(c, bool) or not isinstance(c, int) or c < 0
                               for c in cpus):
                raise ValueError(f"Scheduling.cpus must be None or a non-empty tuple of "
                                 f"CPU numbers >= 0, got {self.cpus!r}")
            object.__setattr__(self, "cpus", tuple(sorted(set(cpus))))
        p = self.priority
        if isinstance(p, bool) or not isinstance(p, int) or not 0 <= p <= 99:
            raise ValueError(f"Scheduling.priority must be an int in [0, 99] (0: the normal "
                             f"policy), got {p!r}")


def apply_scheduling(request: Scheduling) -> dict[str, Any]:
    """Apply ``request`` to the calling process; returns what was asked and granted:
    ``cpus_requested``, ``cpus`` (the affinity now, ``None`` where the OS cannot tell),
    ``affinity_granted`` (``None``: not asked), ``priority_requested``, ``policy``
    (``"SCHED_FIFO"``, ``"SCHED_OTHER"``, ...), ``realtime_granted`` (``None``: not
    asked) and ``errors`` (the OS's refusals, as text)."""
    errors: list[str] = []
    affinity_granted = realtime_granted = None
    if request.cpus is not None:
        try:
            os.sched_setaffinity(0, request.cpus)
            affinity_granted = True
        except (AttributeError, OSError, ValueError) as exc:
            affinity_granted = False
            errors.append(f"affinity {list(request.cpus)}: {exc}")
    if request.priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(request.priority))
            realtime_granted = True
        except (AttributeError, OSError) as exc:
            realtime_granted = False
            errors.append(f"SCHED_FIFO priority {request.priority}: {exc}")
    try:
        cpus: list[int] | None = sorted(os.sched_getaffinity(0))
    except AttributeError:
        cpus = None
    try:
        code = os.sched_getscheduler(0)
        names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR",
                                              "SCHED_BATCH", "SCHED_IDLE") if hasattr(os, n)}
        policy = names.get(code, str(code))
    except AttributeError:
        policy = "unknown"
    return {"cpus_requested": None if request.cpus is None else list(request.cpus),
            "cpus": cpus, "affinity_granted": affinity_granted,
            "priority_requested": request.priority, "policy": policy,
            "realtime_granted": realtime_granted, "errors": errors}

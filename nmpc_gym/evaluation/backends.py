"""Where the episodes of ``nmpc-gym evaluate`` run: the ``--backend`` choices.

A backend takes the episode function (:func:`nmpc_gym.evaluation.episodes.execute_task`) and the
tasks and yields the results records as the episodes finish, in any order:
:class:`SerialBackend` (in this process), :class:`LocalBackend` (a pool of spawned
processes) and :class:`RayBackend` (Ray tasks); :func:`make_backend` picks one from the
command line's ``--backend`` and ``--workers``.

Orphans: the pool's workers end when the process that started them ends, even by
``SIGKILL`` (:func:`die_with_parent`: the Linux parent-death signal and, for other POSIX
systems, a watchdog thread on ``os.getppid()``), so a killed ``nmpc-gym evaluate``
leaves neither workers nor the multiprocessing resource tracker running.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

from nmpc_gym.evaluation.episodes import EpisodeTask

__all__ = ["Backend", "LocalBackend", "RayBackend", "SerialBackend", "die_with_parent",
           "make_backend"]

#: ``prctl`` option: the signal the kernel sends a process when its parent dies (Linux).
_PR_SET_PDEATHSIG = 1
#: Seconds between two checks of the parent by a worker's watchdog thread.
WATCHDOG_INTERVAL = 0.5


def _set_parent_death_signal(sig: int) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, interval: float) -> None:
    """Exit this process once its parent is gone (it is then re-parented, so
    ``os.getppid()`` changes)."""
    while True:
        time.sleep(interval)
        if os.getppid() != parent_pid:
            os._exit(1)


def die_with_parent(parent_pid: int, interval: float = WATCHDOG_INTERVAL) -> None:
    """Make this (worker) process end when the process ``parent_pid`` ends, however it
    ends (``SIGKILL`` included), so that no worker outlives the run as an orphan.

    Two mechanisms: on Linux the kernel's parent-death signal
    (``prctl(PR_SET_PDEATHSIG, SIGTERM)``, immediate); everywhere a daemon watchdog
    thread that calls ``os._exit(1)`` within ``interval`` seconds of ``os.getppid()``
    changing (POSIX re-parents an orphan; on Windows the parent id does not change, so
    there neither applies). A parent that died before this call is caught by the check
    that follows the ``prctl``.
    """
    _set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:  # the parent died before the signal was set up
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid, interval), daemon=True,
                     name="evaluate-parent-watchdog").start()


def _init_worker(parent_pid: int | None = None) -> None:
    """Worker set-up: end with the parent (:func:`die_with_parent`, when ``parent_pid``
    is given), one thread per process for torch and BLAS."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


class Backend(Protocol):
    """Runs tasks and yields their results as they finish (any order)."""

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        """Yield ``fn(task)`` for every task."""
        ...


class SerialBackend:
    """Runs the tasks one after the other in this process."""

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield fn(task)


class LocalBackend:
    """A pool of ``workers`` processes (spawned, one torch thread each).

    The workers die with this process, even when it is killed with ``SIGKILL``
    (:func:`die_with_parent`); the multiprocessing resource tracker then sees its last
    client go and exits too, so a killed run leaves no process behind.
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(os.getpid(),)) as pool:
            pending = {pool.submit(fn, t) for t in tasks}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in done:
                        yield future.result()
            finally:
                for future in pending:
                    future.cancel()


class RayBackend:
    """Ray tasks, one per episode. Connects to the cluster at ``address`` (or the
    ``RAY_ADDRESS`` environment variable); otherwise starts a local Ray bound to
    127.0.0.1. Needs the ``ray`` package (``pip install -e .[ray]``)."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError(
                "--backend ray needs the ray package (pip install 'ray[default]')"
            ) from None
        self.ray = ray
        if not ray.is_initialized():
            if address is None:
                address = os.environ.get("RAY_ADDRESS")
            if not address:  # a private local instance on the loopback interface
                ray.init(num_cpus=num_cpus, include_dashboard=False, ignore_reinit_error=True,
                         _node_ip_address="127.0.0.1")
            else:
                ray.init(address=address, include_dashboard=False, ignore_reinit_error=True)

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        ray = self.ray

        def remote_task(task: EpisodeTask) -> dict[str, Any]:
            _init_worker()
            return fn(task)

        remote = ray.remote(num_cpus=1)(remote_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)


def make_backend(name: str, workers: int) -> Backend:
    """``local`` (``workers`` processes; 0 or 1: serial in this process) or ``ray``."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an int >= 0, got {workers!r}")
    if name == "local":
        return SerialBackend() if workers <= 1 else LocalBackend(workers)
    if name == "ray":
        return RayBackend(num_cpus=workers if workers > 0 else None)
    raise ValueError(f"unknown backend {name!r}; known: local, ray")

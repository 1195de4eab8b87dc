"""Where the episodes of ``python -m evaluate.run`` run: the ``--backend`` choices.

A backend takes the episode function (:func:`evaluate.episodes.execute_task`) and the
tasks and yields the results records as the episodes finish, in any order:
:class:`SerialBackend` (in this process), :class:`LocalBackend` (a pool of spawned
processes) and :class:`RayBackend` (Ray tasks); :func:`make_backend` picks one from the
command line's ``--backend`` and ``--workers``.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Protocol

from evaluate.episodes import EpisodeTask

__all__ = ["Backend", "LocalBackend", "RayBackend", "SerialBackend", "make_backend"]


def _init_worker() -> None:
    """Worker set-up: one thread per process for torch and BLAS."""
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
    """A pool of ``workers`` processes (spawned, one torch thread each)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers

    def run(self, fn: Callable[[EpisodeTask], dict[str, Any]],
            tasks: Sequence[EpisodeTask]) -> Iterator[dict[str, Any]]:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(self.workers, mp_context=ctx,
                                 initializer=_init_worker) as pool:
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
            address = address or os.environ.get("RAY_ADDRESS") or None
            if address is None:  # a private local instance on the loopback interface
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
    if name == "local":
        return SerialBackend() if workers <= 1 else LocalBackend(workers)
    if name == "ray":
        return RayBackend(num_cpus=workers if workers > 0 else None)
    raise ValueError(f"unknown backend {name!r}; known: local, ray")

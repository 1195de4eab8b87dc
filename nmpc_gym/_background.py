"""Compiling in a second process while this one goes on (numba's on-disk cache shared).

A plant's first NMPC step from an empty cache compiles two large specialisations: the
solver (:func:`~nmpc_gym.agents.solver.solve_ocp`, on the episode's first sample) and the
per-sample set-up with the EKF step (:func:`~nmpc_gym.agents.control_step.control_setup`,
on the second). Numba compiles in one thread, holding a process-wide lock; a second
process is the way to use a second core. :class:`BackgroundCompile` runs a picklable
callable in a child Python process (same interpreter, same ``sys.path``, same numba cache
folder); the callable compiles what it needs (``bind``), numba writes the machine code
into its cache, and this process, when it gets there, loads it from the cache instead of
compiling it (or waits for the child first, :meth:`BackgroundCompile.wait`).

Nothing depends on the child: when it fails (a plant defined in ``__main__`` that the
child cannot import, a killed process) this process compiles as it would have. Child
processes still running when this one exits are stopped.

``NMPC_GYM_COMPILE_JOBS``: ``0`` or ``1`` turns background compiles off (everything
compiles in this process, as before); the default starts them when the machine has more
than one CPU.
"""

from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
import tempfile
import time

__all__ = ["JOBS_ENV_VAR", "BackgroundCompile", "background_enabled"]

#: ``0``/``1``: compile in this process only; unset or ``>= 2``: background compiles on.
JOBS_ENV_VAR = "NMPC_GYM_COMPILE_JOBS"

_running: list[BackgroundCompile] = []

_CHILD = (
    "import pickle, sys\n"
    "fn, args = pickle.load(sys.stdin.buffer)\n"
    "fn(*args)\n"
)


def background_enabled() -> bool:
    """Whether background compiles may start (:data:`JOBS_ENV_VAR`, the CPU count)."""
    raw = os.environ.get(JOBS_ENV_VAR, "").strip()
    if raw:
        try:
            return int(raw) >= 2
        except ValueError:
            raise ValueError(f"{JOBS_ENV_VAR} must be an integer (0 or 1: no background "
                             f"compiles, >= 2: allowed), got {raw!r}") from None
    return (os.cpu_count() or 1) >= 2


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    env["NMPC_GYM_COMPILE_NOTICES"] = "0"  # this process tells what happens
    env[JOBS_ENV_VAR] = "1"  # no grandchildren
    try:  # a cache folder set in this process (numba.config) goes to the child too
        from numba.core import config

        if config.CACHE_DIR:
            env["NUMBA_CACHE_DIR"] = str(config.CACHE_DIR)
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    return env


class BackgroundCompile:
    """``fn(*args)`` in a child Python process (``fn`` a module-level function, ``args``
    picklable), started at construction; ``label`` names it in the notices
    (e.g. ``"arm control_setup"``). Raises ``TypeError`` when ``fn, args`` cannot be
    pickled."""

    def __init__(self, fn, *args, label: str):
        if not callable(fn):
            raise TypeError(f"fn must be callable, got {fn!r}")
        try:
            payload = pickle.dumps((fn, args), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:
            raise TypeError(f"the background compile of {label} needs picklable "
                            f"arguments: {type(exc).__name__}: {exc}") from exc
        self.label = label
        self.started = time.perf_counter()
        self.seconds: float | None = None
        #: the child's last line on stderr where it failed (None: it did not, or runs)
        self.error: str | None = None
        self._err = tempfile.TemporaryFile()  # (a pipe could fill up and block the child)
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD], stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL, stderr=self._err, env=_child_env())
        try:
            self._proc.stdin.write(payload)
            self._proc.stdin.close()
        except OSError:  # the child died at once; wait() reports it
            pass
        _running.append(self)

    @property
    def running(self) -> bool:
        return self._proc.poll() is None

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the child (at most ``timeout`` s; None: until it ends); True when it
        finished without error (its code is then in numba's cache), False when it failed
        or is still running after ``timeout``."""
        try:
            rc = self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return False
        if self.seconds is None:
            self.seconds = time.perf_counter() - self.started
            self._err.seek(0)
            err = self._err.read().decode(errors="replace")
            self._err.close()
            if rc != 0:
                self.error = (err.strip().splitlines() or [f"exit status {rc}"])[-1]
        if self in _running:
            _running.remove(self)
        return self.error is None

    def cancel(self) -> None:
        """Stop the child if it still runs."""
        if self.running:
            self._proc.kill()
        self.wait()


@atexit.register
def _stop_children() -> None:
    for job in list(_running):
        job.cancel()

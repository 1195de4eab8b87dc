"""Start the plant, controller and logger as three processes and collect their figures.

:class:`RealtimeRun` starts them with ``multiprocessing`` (``spawn``: fresh interpreters,
as on separate machines) in the order logger, controller, plant; the plant waits until
the other two report ready, runs for the configured wall time and ends the run.
:func:`run` does all of it and returns a :class:`RunReport`.

Before it starts any process, :meth:`RealtimeRun.start` prints a warning (stderr) for each
address that binds every network interface (:meth:`Endpoints.exposed`; also in the
report's ``warnings``), checks the policy, and locks the log
(:func:`~nmpc_gym.realtime.logger.lock_log`: a log another run writes is refused with
:class:`~nmpc_gym.jobs.LockedError`); the lock is held until :meth:`RealtimeRun.join`.
:attr:`RunReport.stalled` says whether the controller went silent for longer than the
plant's ``stall_timeout``.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import shutil
import sys
import time
import traceback
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from nmpc_gym.envs.registry import env_slug
from nmpc_gym.realtime.controller import check_policy, realtime_env_kwargs, run_controller
from nmpc_gym.realtime.logger import lock_log, run_logger
from nmpc_gym.realtime.plant import run_plant
from nmpc_gym.realtime.run_report import RunReport
from nmpc_gym.realtime.scheduling import Scheduling
from nmpc_gym.realtime.settings import (
    ControllerSettings,
    Endpoints,
    LoggerSettings,
    PlantSettings,
)

__all__ = ["RealtimeRun", "RunConfig", "default_log_path", "run"]

ROLES = ("logger", "controller", "plant")


def default_log_path(env_id: str, directory: str | os.PathLike = "reports/realtime") -> Path:
    """``<directory>/<env>_<local time>_<pid>.jsonl`` (``<env>``: e.g. ``arm`` for
    ``nmpc_gym/Arm-v0``)."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(directory) / f"{env_slug(env_id)}_{stamp}_{os.getpid()}.jsonl"


@dataclass(frozen=True)
class RunConfig:
    """One real-time run (what ``python -m nmpc_gym.realtime`` takes).

    Attributes
    ----------
    env_id : str
        A registered id of a tracking env (``nmpc_gym.ENV_IDS``, or a user plant's id
        registered by one of ``imports``) or a short name of a shipped env (``"arm"``);
        stored as the id.
    duration : float
        Wall-clock length of the run [s].
    rate_scale : float
        Samples run ``rate_scale`` times faster than real time.
    policy : str
        A spec of the policy registry: ``"nmpc"``, ``"baseline"``, ``"ppo"``,
        ``"ALGO:PATH"``, ``"module:factory"``, ... (see
        :class:`~nmpc_gym.realtime.settings.ControllerSettings`); a learned agent's env
        kwargs (:func:`~nmpc_gym.realtime.controller.realtime_env_kwargs`) make the
        plant's and the controller's env.
    log_path : Path or None
        The log; ``None``: :func:`default_log_path`.
    endpoints : Endpoints or None
        The addresses; ``None``: :meth:`Endpoints.local` with ``transport``.
    transport : {"ipc", "tcp"}
        For the default endpoints.
    hold_timeout, safe_mode, seed :
        As in :class:`~nmpc_gym.realtime.settings.PlantSettings`.
    extra_delay : float
        Seconds added to each ``predict`` (a deliberately slow controller).
    catch_up : int
        As in :class:`~nmpc_gym.realtime.settings.ControllerSettings`.
    live_plot : bool
        The logger's live plot.
    startup_timeout : float
        For all three processes [s].
    imports : tuple of str
        Modules every process imports before it makes the env (a user plant's module).
    plant_scheduling, controller_scheduling : Scheduling
        CPU affinity and real-time priority asked for per process.
    spin : float
        The plant's busy wait before each deadline [s] (``spin`` of
        :class:`~nmpc_gym.realtime.settings.PlantSettings`).
    zoo : Path or None
        The store of the shipped agents (``None``: the store's default).
    stall_timeout : float
        As in :class:`~nmpc_gym.realtime.settings.PlantSettings` [s].
    late : {"plan", "hold"}
        As in :class:`~nmpc_gym.realtime.settings.PlantSettings`: a late command is
        replaced by the newest command's plan, or the last command is held.
    plan_rows, pauses :
        As in :class:`~nmpc_gym.realtime.settings.ControllerSettings`: the plan rows sent
        with each command, and injected controller stalls ``(seq, samples)``.
    """

    env_id: str
    duration: float = 10.0
    rate_scale: float = 1.0
    policy: str = "nmpc"
    log_path: Path | None = None
    endpoints: Endpoints | None = None
    transport: str = "ipc"
    hold_timeout: int = 5
    safe_mode: str = "hold"
    seed: int = 0
    extra_delay: float = 0.0
    catch_up: int = ControllerSettings.catch_up
    live_plot: bool = False
    startup_timeout: float = 180.0
    imports: tuple[str, ...] = ()
    plant_scheduling: Scheduling = Scheduling()
    controller_scheduling: Scheduling = Scheduling()
    spin: float = PlantSettings.spin
    zoo: Path | None = None
    stall_timeout: float = PlantSettings.stall_timeout
    late: str = PlantSettings.late
    plan_rows: int = ControllerSettings.plan_rows
    pauses: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        if self.log_path is not None:
            if not isinstance(self.log_path, (str, os.PathLike)):
                raise TypeError(f"RunConfig.log_path must be a path, got {self.log_path!r}")
            path = Path(self.log_path)
            if path.is_dir():
                raise ValueError(f"RunConfig.log_path {path} is a folder: give a file name "
                                 f"(e.g. {path / 'realtime.jsonl'})")
            if path.exists() and not path.is_file():  # a device is replaced at the end
                raise ValueError(f"RunConfig.log_path {path} is not a regular file (a device "
                                 "or pipe cannot hold the log): give a file name")
            if path.parent.exists() and not path.parent.is_dir():
                raise ValueError(f"RunConfig.log_path {path}: {path.parent} is not a folder")
            object.__setattr__(self, "log_path", path)
        if self.endpoints is not None and not isinstance(self.endpoints, Endpoints):
            raise TypeError(f"RunConfig.endpoints must be Endpoints, got {self.endpoints!r}")
        if self.transport not in ("ipc", "tcp"):
            raise ValueError(f"RunConfig.transport must be 'ipc' or 'tcp', "
                             f"got {self.transport!r}")
        # the per-process settings check everything else (the env id is resolved first:
        # a learned policy's env kwargs are those of its runs for that id)
        plant = PlantSettings(self.env_id, self.duration, imports=self.imports)
        object.__setattr__(self, "imports", plant.imports)
        object.__setattr__(self, "env_id", plant.env_id)
        if self.zoo is not None and not isinstance(self.zoo, (str, os.PathLike)):
            raise TypeError(f"RunConfig.zoo must be a path, got {self.zoo!r}")
        object.__setattr__(self, "pauses", self.controller_settings().pauses)
        self.plant_settings()

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` keyword arguments of the plant's and the controller's env: the
        policy's (:func:`~nmpc_gym.realtime.controller.realtime_env_kwargs`; ``ValueError``
        for one the runner cannot run)."""
        zoo = None if self.zoo is None else str(self.zoo)
        return realtime_env_kwargs(self.policy, self.env_id, zoo)

    def plant_settings(self) -> PlantSettings:
        """The plant's settings."""
        return PlantSettings(self.env_id, self.duration, self.rate_scale, self.hold_timeout,
                             self.safe_mode, self.seed, self.startup_timeout,
                             spin=self.spin, imports=self.imports,
                             scheduling=self.plant_scheduling, env_kwargs=self.env_kwargs(),
                             stall_timeout=self.stall_timeout, late=self.late)

    def controller_settings(self) -> ControllerSettings:
        """The controller's settings."""
        return ControllerSettings(self.env_id, self.policy, self.extra_delay, self.catch_up,
                                  startup_timeout=self.startup_timeout, imports=self.imports,
                                  scheduling=self.controller_scheduling,
                                  env_kwargs=self.env_kwargs(),
                                  zoo=None if self.zoo is None else str(self.zoo),
                                  plan_rows=self.plan_rows, pauses=self.pauses)

    def logger_settings(self, path: Path) -> LoggerSettings:
        """The logger's settings (writing to ``path``), with the run in the header."""
        meta = {"duration": self.duration, "rate_scale": self.rate_scale,
                "policy": self.policy, "hold_timeout": self.hold_timeout,
                "safe_mode": self.safe_mode, "seed": self.seed,
                "extra_delay": self.extra_delay, "catch_up": self.catch_up,
                "late": self.late, "plan_rows": self.plan_rows,
                "pauses": [list(p) for p in self.pauses],
                "imports": list(self.imports)}
        return LoggerSettings(path, self.env_id, self.live_plot,
                              startup_timeout=self.startup_timeout, metadata=meta,
                              imports=self.imports, env_kwargs=self.env_kwargs(), lock=False)


def _child(role: str, settings: Any, endpoints: Endpoints, results: Any, started: Any) -> None:
    """Entry point of each spawned process: run its role, put its figures on ``results``."""
    try:
        if role == "plant":
            out = run_plant(settings, endpoints, started)
        elif role == "controller":
            out = run_controller(settings, endpoints)
        else:
            out = run_logger(settings, endpoints)
        results.put((role, out, None))
    except BaseException:  # report every failure to the parent
        results.put((role, None, traceback.format_exc()))
        raise SystemExit(1) from None


class RealtimeRun:
    """The three processes of one run.

    Use :meth:`start`, optionally :meth:`wait_started` (e.g. to kill the controller in a
    test with ``processes["controller"].kill()``), then :meth:`join`.

    Parameters
    ----------
    config : RunConfig
        The run.
    """

    def __init__(self, config: RunConfig):
        if not isinstance(config, RunConfig):
            raise TypeError(f"config must be RunConfig, got {type(config).__name__}")
        self.config = config
        self._own_endpoints = config.endpoints is None
        self.endpoints = (config.endpoints if config.endpoints is not None
                          else Endpoints.local(config.transport))
        self.log_path = (config.log_path if config.log_path is not None
                         else default_log_path(config.env_id))
        self._ctx = mp.get_context("spawn")
        self._results = self._ctx.Queue()
        self.started = self._ctx.Event()
        self.processes: dict[str, Any] = {}
        self._collected: dict[str, tuple[Any, str | None]] = {}
        self.warnings: tuple[str, ...] = ()
        self._lock: Any = None

    def start(self) -> None:
        """Start logger, controller and plant (returns at once).

        Raises
        ------
        ValueError
            If the policy cannot be made for the env
            (:func:`~nmpc_gym.realtime.controller.check_policy`); no process is started.
        nmpc_gym.jobs.LockedError
            If another run writes the same log (the lock is on its resolved path); no
            process is started.
        """
        if self.processes:
            raise RuntimeError("the run was already started")
        c = self.config
        self.warnings = tuple(self.endpoints.exposed())
        for warning in self.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        # a bad policy or a log in use fails here, before any process
        check_policy(c.policy, c.env_id, None if c.zoo is None else str(c.zoo))
        settings = {"logger": c.logger_settings(self.log_path),
                    "controller": c.controller_settings(), "plant": c.plant_settings()}
        self._lock = lock_log(self.log_path)
        try:
            for role in ROLES:
                p = self._ctx.Process(
                    target=_child, name=f"nmpc_gym-realtime-{role}",
                    args=(role, settings[role], self.endpoints, self._results, self.started),
                    daemon=True,
                )
                p.start()
                self.processes[role] = p
        except BaseException:
            for p in self.processes.values():
                p.kill()
            self.release_log()
            raise

    def release_log(self) -> None:
        """Give up the log's lock (done by :meth:`join`)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def wait_started(self, timeout: float | None = None) -> bool:
        """Block until the plant's real-time loop runs (or ``timeout`` s); True if it does."""
        return self.started.wait(timeout)

    def _collect(self, timeout: float) -> None:
        try:
            role, out, err = self._results.get(timeout=timeout)
        except queue.Empty:
            return
        self._collected[role] = (out, err)

    def _wait(self, role: str, deadline: float) -> None:
        p = self.processes[role]
        while p.is_alive() and time.monotonic() < deadline:
            self._collect(0.05)
        # the result may still be in the queue after the process exited
        t_end = time.monotonic() + 0.5
        while role not in self._collected and p.exitcode == 0 and time.monotonic() < t_end:
            self._collect(0.05)

    def join(self, timeout: float | None = None) -> RunReport:
        """Wait for the processes to end (stopping any that hang) and return the report.

        Parameters
        ----------
        timeout : float, optional
            Longest wait for the plant [s]; default ``startup_timeout + 2 duration + 30``.
        """
        if not self.processes:
            raise RuntimeError("start() the run first")
        c = self.config
        if timeout is None:
            timeout = c.startup_timeout + 2 * c.duration + 30.0
        self._wait("plant", time.monotonic() + timeout)
        self._wait("controller", time.monotonic() + 10.0)
        self._wait("logger", time.monotonic() + 15.0)
        for role in ROLES:
            p = self.processes[role]
            if p.is_alive():
                p.terminate()
                p.join(5.0)
                if p.is_alive():
                    p.kill()
                    p.join(5.0)
            self._wait(role, time.monotonic())
        while True:  # anything still queued
            try:
                role, out, err = self._results.get_nowait()
            except (queue.Empty, OSError, ValueError):
                break
            self._collected[role] = (out, err)
        self._results.close()
        self._cleanup()
        self.release_log()
        errors = {r: e for r, (_, e) in self._collected.items() if e}
        for role in ROLES:
            code = self.processes[role].exitcode
            if role not in self._collected and role not in errors:
                errors[role] = (f"the {role} process ended with exit code {code} and no result"
                                if code is not None else f"the {role} process did not end")
        outputs = {r: self._collected.get(r, (None, None))[0] for r in ROLES}
        logger = outputs["logger"]
        return RunReport(
            plant=outputs["plant"],
            controller=outputs["controller"],
            logger=logger,
            log_path=Path(logger["path"]) if logger else self.log_path,
            exit_codes={r: self.processes[r].exitcode for r in ROLES},
            errors=errors,
            warnings=self.warnings,
        )

    def _cleanup(self) -> None:
        if not self._own_endpoints:
            return
        paths = self.endpoints.ipc_paths()
        for path in paths:
            with contextlib.suppress(OSError):
                path.unlink()
        dirs = {p.parent for p in paths}
        for d in dirs:
            if d.name.startswith("nmpc_gym_rt_"):
                shutil.rmtree(d, ignore_errors=True)


def run(config: RunConfig, timeout: float | None = None) -> RunReport:
    """Run the three processes of ``config`` to the end; see :class:`RealtimeRun`."""
    r = RealtimeRun(config)
    r.start()
    try:
        return r.join(timeout)
    except BaseException:
        for p in r.processes.values():
            if p.is_alive():
                p.kill()
        r.release_log()
        raise

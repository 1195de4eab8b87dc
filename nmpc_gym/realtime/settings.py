"""Settings of the real-time runner's processes (frozen, checked on construction)."""

from __future__ import annotations

import math
import os
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nmpc_gym.agents.learned import AGENT_ENV_KWARGS
from nmpc_gym.agents.policy_specs import policy_kinds
from nmpc_gym.agents.registry import parse_policy
from nmpc_gym.realtime.late import LATE_MODES
from nmpc_gym.realtime.messages import MAX_PLAN_ROWS
from nmpc_gym.realtime.scheduling import Scheduling

__all__ = [
    "LATE_MODES",
    "POLICIES",
    "SAFE_MODES",
    "ControllerSettings",
    "Endpoints",
    "LoggerSettings",
    "PlantSettings",
    "check_env_kwargs",
    "periodic_pauses",
]

#: The named ``--policy`` kinds of the policy registry (:mod:`nmpc_gym.agents.registry`;
#: besides them ``ALGO:PATH`` and ``module:factory``).
POLICIES = tuple(policy_kinds())
#: What the plant applies once the commands stop (see :mod:`nmpc_gym.realtime.safety`).
SAFE_MODES = ("hold", "zero")
_SCHEMES = ("tcp://", "ipc://")
#: Hosts of a tcp address that bind every interface.
WILDCARD_HOSTS = ("*", "0.0.0.0", "::", "[::]", "[*]", "[0.0.0.0]", "[::0]", "::0")


def _number(owner: str, name: str, value: Any, *, minimum: float = 0.0,
            strict: bool = True, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{owner}.{name} must be a number, got {value!r}")
    value = float(value)
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{owner}.{name} must be finite, got {value}")
    if value < minimum or (strict and value == minimum):
        op = ">" if strict else ">="
        raise ValueError(f"{owner}.{name} must be {op} {minimum}, got {value}")
    return value


def _int(owner: str, name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{owner}.{name} must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"{owner}.{name} must be >= {minimum}, got {value}")
    return value


def _pauses(owner: str, value: Any) -> tuple[tuple[int, int], ...]:
    """``value`` as a tuple of ``(seq, samples)`` pairs, checked: ints, ``seq >= 0``,
    ``samples >= 1``, in increasing order of ``seq``."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"{owner}.pauses must be a sequence of (seq, samples) pairs, "
                        f"got {value!r}")
    out = []
    for item in value:
        if (not isinstance(item, (tuple, list)) or len(item) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in item)):
            raise TypeError(f"{owner}.pauses must hold (seq, samples) pairs of ints, "
                            f"got {item!r}")
        seq, samples = item
        if seq < 0 or samples < 1:
            raise ValueError(f"{owner}.pauses: a pause needs seq >= 0 and samples >= 1, "
                             f"got {tuple(item)}")
        if out and seq <= out[-1][0]:
            raise ValueError(f"{owner}.pauses must be in increasing order of seq, got "
                             f"{out[-1][0]} before {seq}")
        out.append((seq, samples))
    return tuple(out)


def periodic_pauses(every: int, samples: int, steps: int, first: int | None = None
                    ) -> tuple[tuple[int, int], ...]:
    """The :attr:`ControllerSettings.pauses` of a controller that sleeps ``samples``
    samples every ``every`` samples of a run of ``steps`` samples (the first at ``first``,
    default ``every``).

    :raises ValueError: if ``samples >= every`` (the pauses would overlap) or a count
        is < 1.
    """
    for name, v in (("every", every), ("samples", samples), ("steps", steps)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")
    if samples >= every:
        raise ValueError(f"samples ({samples}) must be < every ({every}): the pauses "
                         "would overlap")
    start = every if first is None else first
    return tuple((seq, samples) for seq in range(start, steps, every))


def _imports(owner: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str) or not all(isinstance(v, str) and v for v in value):
        raise TypeError(f"{owner}.imports must be a sequence of module names, got {value!r}")
    return tuple(value)


def _env_id(owner: str, value: Any, imports: tuple[str, ...] = ()) -> str:
    """The registered id of a tracking env for ``value`` (an id or a short name), after
    importing ``imports`` (see :mod:`nmpc_gym.envs.registry`)."""
    from nmpc_gym.envs.registry import resolve_env_id

    if not isinstance(value, str):
        raise TypeError(f"{owner}.env_id must be a string, got {value!r}")
    try:
        return resolve_env_id(value, imports)
    except ValueError as exc:
        raise ValueError(f"{owner}.env_id: {exc}") from None


def _check_env(obj: Any, owner: str) -> None:
    """Check and normalise ``obj.imports`` and ``obj.env_id`` of a frozen settings object."""
    object.__setattr__(obj, "imports", _imports(owner, obj.imports))
    object.__setattr__(obj, "env_id", _env_id(owner, obj.env_id, obj.imports))


def check_env_kwargs(owner: str, value: Any) -> dict[str, Any]:
    """The ``gym.make`` keyword arguments of the env a learned policy needs
    (:data:`~nmpc_gym.agents.learned.AGENT_ENV_KWARGS`: observation, action, preview, ...),
    checked: the plant process sends one measurement and applies one command per sample
    of ``dt``, so an agent that holds each action for ``control_steps`` > 1 samples is
    refused (``ValueError``) rather than run at the wrong rate."""
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise TypeError(f"{owner}.env_kwargs must be a dict of gym.make keyword arguments, "
                        f"got {value!r}")
    unknown = sorted(set(value) - set(AGENT_ENV_KWARGS))
    if unknown:
        raise ValueError(f"{owner}.env_kwargs takes the agent's interface kwargs "
                         f"{list(AGENT_ENV_KWARGS)}, got {unknown} (the plant is the env's own)")
    steps = value.get("control_steps", 1)
    if steps != 1:
        raise ValueError(
            f"{owner}.env_kwargs has control_steps={steps!r}: the policy acts once every "
            f"{steps} samples of dt, but the real-time plant sends a measurement and applies "
            "a command every sample, with observations of control_steps=1; it cannot hold "
            f"one action for {steps} samples. Run this agent with `nmpc-gym evaluate`, or "
            "train one with control_steps=1 for the real-time runner")
    return dict(value)


def _address(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"Endpoints.{name} must be a string, got {value!r}")
    if not value.startswith(_SCHEMES) or len(value) <= 6:
        raise ValueError(
            f"Endpoints.{name} must be a ZeroMQ address 'tcp://host:port' or "
            f"'ipc:///path', got {value!r}"
        )
    if value.startswith("tcp://"):
        host, sep, port = value[6:].rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"Endpoints.{name} must name a host and a port 1..65535, "
                             f"got {value!r}")
    return value


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _check_scheduling(obj: Any, owner: str) -> None:
    if not isinstance(obj.scheduling, Scheduling):
        raise TypeError(f"{owner}.scheduling must be a Scheduling, got {obj.scheduling!r}")


@dataclass(frozen=True)
class Endpoints:
    """The three ZeroMQ addresses of a run.

    Each address is bound by the process that owns it and connected to by the others, so
    it must name an interface of the owner's machine (``tcp://192.168.1.10:5556`` on a
    network, ``tcp://127.0.0.1:...`` or ``ipc://...`` on one machine).

    Attributes
    ----------
    measurements : str
        The plant's PUB socket: ``hello``, ``measurement``, ``step`` and ``end`` messages.
    commands : str
        The controller's PUB socket: ``ready``, ``command`` and ``end`` messages.
    logger : str or None
        The logger's PUB socket (its ``ready`` message, which the plant waits for);
        ``None`` runs the plant without waiting for a logger.
    """

    measurements: str
    commands: str
    logger: str | None

    def __post_init__(self) -> None:
        _address("measurements", self.measurements)
        _address("commands", self.commands)
        if self.logger is not None:
            _address("logger", self.logger)
        used = [a for a in (self.measurements, self.commands, self.logger) if a is not None]
        if len(set(used)) != len(used):
            raise ValueError(f"the endpoints must be distinct, got {used}")

    @classmethod
    def local(cls, transport: str = "ipc", directory: str | os.PathLike | None = None,
              with_logger: bool = True) -> Endpoints:
        """Fresh addresses on this machine.

        Parameters
        ----------
        transport : {"ipc", "tcp"}
            ``"ipc"``: Unix domain sockets in ``directory`` (a new temporary directory by
            default; not available on Windows, where ``"tcp"`` is used instead).
            ``"tcp"``: free ports on 127.0.0.1.
        directory : path-like, optional
            Where the ipc sockets go.
        with_logger : bool
            Whether the run has a logger address.
        """
        if transport not in ("ipc", "tcp"):
            raise ValueError(f"transport must be 'ipc' or 'tcp', got {transport!r}")
        if transport == "ipc" and sys.platform == "win32":
            transport = "tcp"
        if transport == "tcp":
            ports = []
            while len(ports) < 3:
                port = free_tcp_port()
                if port not in ports:
                    ports.append(port)
            m, c, lg = (f"tcp://127.0.0.1:{p}" for p in ports)
        else:
            base = Path(directory) if directory is not None else Path(
                tempfile.mkdtemp(prefix="nmpc_gym_rt_"))
            m, c, lg = (f"ipc://{base / name}" for name in ("meas", "cmd", "log"))
        return cls(m, c, lg if with_logger else None)

    def exposed(self) -> list[str]:
        """A warning for each tcp address that binds every network interface
        (``tcp://*:port``, ``tcp://0.0.0.0:port``, ``tcp://[::]:port``): its owner then
        accepts peers from any network the machine is on, and the messages carry no
        authentication. The runner prints them and puts them in its report."""
        out = []
        for name, address in (("measurements", self.measurements),
                              ("commands", self.commands), ("logger", self.logger)):
            if address is None or not address.startswith("tcp://"):
                continue
            host = address[6:].rpartition(":")[0]
            if host in WILDCARD_HOSTS:
                out.append(f"the {name} address {address} binds every network interface: "
                           "any host that reaches this machine can connect and send "
                           "messages (they are not authenticated); give the address of "
                           "one interface (e.g. tcp://127.0.0.1:PORT) unless that is meant")
        return out

    def ipc_paths(self) -> list[Path]:
        """The socket files of the ipc addresses (to remove after a run)."""
        return [Path(a[6:]) for a in (self.measurements, self.commands, self.logger)
                if a is not None and a.startswith("ipc://")]


@dataclass(frozen=True)
class PlantSettings:
    """The plant process (:func:`nmpc_gym.realtime.plant.run_plant`).

    Attributes
    ----------
    env_id : str
        A registered id of a tracking env or a short name of a shipped one (``"arm"``);
        stored as the id.
    duration : float
        Wall-clock length of the real-time loop [s]; it takes
        ``round(duration / wall_dt)`` samples (at least one).
    rate_scale : float
        Wall time per sample is ``wall_dt = env.dt / rate_scale`` (2: twice as fast as
        real time); the simulation always advances by the env's ``dt``.
    hold_timeout : int
        Samples the plant holds the last command when no new one arrives and it has no
        plan (or ``late="hold"``); the next sample without a new command applies the
        safe action (as does every sample before the first command arrives).
    late : {"plan", "hold"}
        What replaces a late or missing command (:mod:`nmpc_gym.realtime.late`):
        ``"plan"`` applies the row of the newest command's plan for the sample (aligned
        to the command's own sample) and the safe action once the plan ran out;
        ``"hold"`` holds the last command as if it had no plan.
    safe_mode : {"hold", "zero"}
        The safe action (:func:`nmpc_gym.realtime.safety.safe_input`).
    seed : int
        Episode ``i`` of the run starts with ``env.reset(seed=seed + i)``.
    startup_timeout : float
        How long the plant waits for the controller (and logger) to be ready [s]
        (covers a cold compile cache of the NMPC).
    lead_time : float
        Time between the last ready message and the first sample [s].
    spin : float
        The last part of each wait before a deadline is a busy wait instead of a blocking
        poll [s] (the poll's timeout has a resolution of 1 ms, and a process woken from
        sleep starts late); the busy wait begins between ``spin`` and ``spin`` + 1 ms
        before the deadline.
    linger : float
        After the last sample the plant still counts commands as late (not lost) for
        this long [s].
    imports : tuple of str
        Modules imported before the env is made (e.g. a user plant that registers its
        env id on import); also in the spawned process.
    scheduling : Scheduling
        CPU affinity and real-time priority asked for (:mod:`nmpc_gym.realtime.scheduling`;
        what the OS granted is in the summary).
    env_kwargs : dict
        ``gym.make`` keyword arguments of the env: the interface a learned policy was
        trained with (observation, action, preview; :func:`check_env_kwargs`), the same
        in the controller's env.
    stall_timeout : float
        The controller is reported *stalled* (``controller_stalled`` in the summary; the
        command line then exits with status 3) when no command arrives for longer than
        this during the run [s].
    """

    env_id: str
    duration: float
    rate_scale: float = 1.0
    hold_timeout: int = 5
    safe_mode: str = "hold"
    seed: int = 0
    startup_timeout: float = 180.0
    lead_time: float = 0.05
    spin: float = 0.0005
    linger: float = 0.1
    imports: tuple[str, ...] = ()
    scheduling: Scheduling = Scheduling()
    env_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    stall_timeout: float = 1.0
    late: str = "plan"

    def __post_init__(self) -> None:
        o = "PlantSettings"
        if self.late not in LATE_MODES:
            raise ValueError(f"{o}.late must be one of {list(LATE_MODES)}, got {self.late!r}")
        _check_env(self, o)
        object.__setattr__(self, "env_kwargs", check_env_kwargs(o, self.env_kwargs))
        _number(o, "duration", self.duration)
        _number(o, "rate_scale", self.rate_scale)
        _int(o, "hold_timeout", self.hold_timeout, 0)
        if self.safe_mode not in SAFE_MODES:
            raise ValueError(f"{o}.safe_mode must be one of {list(SAFE_MODES)}, "
                             f"got {self.safe_mode!r}")
        _int(o, "seed", self.seed, 0)
        _number(o, "startup_timeout", self.startup_timeout)
        _number(o, "lead_time", self.lead_time, strict=False)
        _number(o, "spin", self.spin, strict=False)
        _number(o, "linger", self.linger, strict=False)
        _number(o, "stall_timeout", self.stall_timeout)
        _check_scheduling(self, o)


@dataclass(frozen=True)
class ControllerSettings:
    """The controller process (:func:`nmpc_gym.realtime.controller.run_controller`).

    Attributes
    ----------
    env_id : str
        The env the plant runs (the policy is built for it); an id or a short name.
    policy : str
        A spec of the policy registry (:mod:`nmpc_gym.agents.registry`): ``"nmpc"``
        (NMPC + EKF, the default) and its variants, ``"baseline"`` (the classical
        controller of the env's plant), ``"zero"``, ``"random"``, a shipped agent
        (``"ppo"``, ...), ``"ALGO:PATH"`` (a trained model) or ``"module:factory"``, a
        factory called with the env that returns an object with ``predict``.
    extra_delay : float
        Seconds added to every ``predict`` (a deliberately slow controller, for tests).
    catch_up : int
        When several measurements wait, at most this many of the older ones are passed to
        ``predict`` (without sending their commands) before the newest one; the rest are
        skipped (see :mod:`nmpc_gym.realtime.controller`). The default, 20, lets the
        NMPC's EKF see every sample of a stall of up to 20 samples (after a 10-sample
        stall of the crane's controller 5 gave 1.7-4x the tracking RMSE of the run
        without it, 10 and more 1.0x, :mod:`nmpc_gym.realtime.lockstep`).
    catch_up_budget : float
        Samples of wall time the catch-up may take; the older measurements left when it
        is spent are skipped (so that on an overloaded machine the answer to the newest
        still comes within the plan's horizon).
    warmup_steps : int
        ``predict`` calls on a private env before the controller reports ready (compiles
        and loads the numba code, so the first real sample is not slow).
    startup_timeout : float
        How long to wait for the plant's ``hello`` [s].
    idle_timeout : float
        The controller stops when no measurement arrives for this long after the first
        one [s].
    imports : tuple of str
        Modules imported before the env is made (as in :class:`PlantSettings`).
    scheduling : Scheduling
        As in :class:`PlantSettings`.
    env_kwargs : dict
        As in :class:`PlantSettings` (the controller's env is the plant's).
    zoo : str or None
        The store of the shipped agents (``None``: the store's default).
    plan_rows : int
        Rows of the policy's plan sent with each command, after its action (the actions
        it planned for the next samples; at most
        :data:`~nmpc_gym.realtime.messages.MAX_PLAN_ROWS`, fewer where the plan is
        shorter: the crane's NMPC horizon of 10 gives 9). 0 sends none. A policy without
        ``planned_actions`` (e.g. an RL agent) sends none.
    pauses : tuple of (int, int)
        Injected stalls, for tests and benchmarks: ``(seq, samples)`` makes the
        controller sleep ``samples * wall_dt`` when measurement ``seq`` (or the first one
        after it) arrives, before it answers; in increasing order of ``seq``
        (:func:`periodic_pauses` builds a regular schedule).
    """

    env_id: str
    policy: str = "nmpc"
    extra_delay: float = 0.0
    catch_up: int = 20
    catch_up_budget: float = 4.0
    warmup_steps: int = 5
    startup_timeout: float = 180.0
    idle_timeout: float = 5.0
    imports: tuple[str, ...] = ()
    scheduling: Scheduling = Scheduling()
    env_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    zoo: str | None = None
    plan_rows: int = 32
    pauses: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        o = "ControllerSettings"
        _int(o, "plan_rows", self.plan_rows, 0)
        if self.plan_rows > MAX_PLAN_ROWS:
            raise ValueError(f"{o}.plan_rows must be <= {MAX_PLAN_ROWS}, got {self.plan_rows}")
        object.__setattr__(self, "pauses", _pauses(o, self.pauses))
        _check_env(self, o)
        if not isinstance(self.policy, str):
            raise TypeError(f"{o}.policy must be a string, got {self.policy!r}")
        try:
            parse_policy(self.policy)
        except ValueError as exc:
            raise ValueError(f"{o}.policy: {exc}") from None
        object.__setattr__(self, "env_kwargs", check_env_kwargs(o, self.env_kwargs))
        if self.zoo is not None:
            if not isinstance(self.zoo, (str, os.PathLike)):
                raise TypeError(f"{o}.zoo must be a path, got {self.zoo!r}")
            object.__setattr__(self, "zoo", str(self.zoo))
        _number(o, "extra_delay", self.extra_delay, strict=False)
        _int(o, "catch_up", self.catch_up, 0)
        _number(o, "catch_up_budget", self.catch_up_budget, strict=False)
        _int(o, "warmup_steps", self.warmup_steps, 0)
        _number(o, "startup_timeout", self.startup_timeout)
        _number(o, "idle_timeout", self.idle_timeout)
        _check_scheduling(self, o)


@dataclass(frozen=True)
class LoggerSettings:
    """The logger process (:func:`nmpc_gym.realtime.logger.run_logger`).

    Attributes
    ----------
    path : Path
        The log (JSON lines); written as ``<path>.partial`` and renamed on close.
    env_id : str
        Expected in the plant's ``hello`` (written to the header).
    live_plot : bool
        Draw control, output and tracking error live with matplotlib (skipped without
        a display).
    fsync_interval : float
        The file is flushed after every batch of messages and fsync'ed at most this
        often [s] (and on close).
    end_grace : float
        After the plant's ``end`` the logger waits this long for the controller's [s].
    startup_timeout : float
        How long to wait for the plant and controller [s].
    idle_timeout : float
        The logger closes the file (marked incomplete) when nothing arrives for this long
        after the first measurement [s].
    metadata : dict
        Extra header fields (JSON values).
    imports : tuple of str
        Modules imported before the env is made (as in :class:`PlantSettings`).
    env_kwargs : dict
        As in :class:`PlantSettings` (the sizes of the env's messages bound the frames
        the logger accepts).
    lock : bool
        Lock the log (:class:`nmpc_gym.jobs.RunLock` on its resolved path) while writing
        it, so a second run cannot write the same file; the runner takes the lock itself,
        before it starts any process, and passes False.
    """

    path: Path
    env_id: str
    live_plot: bool = False
    fsync_interval: float = 1.0
    end_grace: float = 1.0
    startup_timeout: float = 180.0
    idle_timeout: float = 10.0
    metadata: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)
    imports: tuple[str, ...] = ()
    env_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    lock: bool = True

    def __post_init__(self) -> None:
        o = "LoggerSettings"
        if not isinstance(self.path, (str, os.PathLike)):
            raise TypeError(f"{o}.path must be a path, got {self.path!r}")
        object.__setattr__(self, "path", Path(self.path))
        if self.path.name in ("", ".", ".."):
            raise ValueError(f"{o}.path must name a file, got {str(self.path)!r}")
        _check_env(self, o)
        if not isinstance(self.live_plot, bool):
            raise TypeError(f"{o}.live_plot must be True or False, got {self.live_plot!r}")
        _number(o, "fsync_interval", self.fsync_interval, strict=False)
        _number(o, "end_grace", self.end_grace, strict=False)
        _number(o, "startup_timeout", self.startup_timeout)
        _number(o, "idle_timeout", self.idle_timeout)
        if not isinstance(self.metadata, dict):
            raise TypeError(f"{o}.metadata must be a dict, got {self.metadata!r}")
        object.__setattr__(self, "env_kwargs", check_env_kwargs(o, self.env_kwargs))
        if not isinstance(self.lock, bool):
            raise TypeError(f"{o}.lock must be True or False, got {self.lock!r}")

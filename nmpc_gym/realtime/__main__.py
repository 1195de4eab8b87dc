"""Command line of the real-time runner; see ``python -m nmpc_gym.realtime --help``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from nmpc_gym.agents.policy_specs import policy_kinds_help
from nmpc_gym.cli import HelpFormatter, float_range, int_range
from nmpc_gym.envs.registry import add_env_arguments, resolve_env_id
from nmpc_gym.jobs import LockedError
from nmpc_gym.realtime.controller import check_policy
from nmpc_gym.realtime.settings import (
    LATE_MODES,
    SAFE_MODES,
    ControllerSettings,
    Endpoints,
    PlantSettings,
)

if TYPE_CHECKING:
    from nmpc_gym.realtime.runner import RunConfig

ROLES = ("all", "plant", "controller", "logger")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m nmpc_gym.realtime`` (every value is checked
    here, before any process starts)."""
    p = argparse.ArgumentParser(
        prog="nmpc-gym realtime",
        description="Run an nmpc_gym env in real time: plant, controller and logger as "
                    "separate processes exchanging ZeroMQ messages.",
        epilog="With --role plant|controller|logger only that process runs (e.g. on "
               "separate machines); give all of them the same --measurements, --commands "
               "and --logger-address, each an address of its owner's machine (an address "
               "such as tcp://*:PORT binds every interface: a warning says so). Exit "
               "status: 0 the run completed; 1 a process failed; 2 bad arguments or a log "
               "in use by another run; 3 the run completed but the controller stalled "
               "(no command for longer than --stall-timeout).",
        formatter_class=HelpFormatter,
    )
    add_env_arguments(p, many=False, default="nmpc_gym/Arm-v0")
    p.add_argument("--policy", default="nmpc",
                   help=f"policy spec: {policy_kinds_help()}; nmpc: NMPC + EKF (an agent "
                        "trained with control_steps > 1 is refused: the plant applies a "
                        "command every sample)")
    p.add_argument("--zoo", type=Path, default=None,
                   help="folder of the shipped agents (rl-baselines3-zoo layout), the "
                        "tuned and learned-friction files too (default: the store's)")
    p.add_argument("--duration", type=float_range(0.0, low_open=True), default=10.0,
                   help="wall-clock seconds of the run")
    p.add_argument("--rate-scale", type=float_range(0.0, low_open=True), default=1.0,
                   help="run samples this many times faster than real time")
    p.add_argument("--log", type=Path, default=None,
                   help="log file (JSON lines; default reports/realtime/<env>_<time>.jsonl)")
    p.add_argument("--json", action="store_true",
                   help="print the figures as one JSON object on the last line")
    p.add_argument("--live-plot", action="store_true",
                   help="the logger draws the signals live (needs a display)")
    p.add_argument("--hold-timeout", type=int_range(0), default=5,
                   help="samples the plant holds the last command before its safe action")
    p.add_argument("--safe-mode", choices=SAFE_MODES, default="hold",
                   help="safe action: hold (hold the load / brake / stop) or zero")
    p.add_argument("--late", choices=LATE_MODES, default=PlantSettings.late,
                   help="what replaces a late command: plan (the row of the newest "
                        "command's plan for the sample, then the safe action when it runs "
                        "out) or hold (hold the last command for --hold-timeout samples)")
    p.add_argument("--plan-rows", type=int_range(0, 64), default=ControllerSettings.plan_rows,
                   help="rows of the policy's plan sent with each command (fewer where "
                        "the horizon is shorter; 0: none)")
    p.add_argument("--pause", dest="pauses", type=_pause, action="append", default=None,
                   metavar="SEQ:SAMPLES",
                   help="inject a controller stall: sleep SAMPLES samples when measurement "
                        "SEQ arrives (repeatable, increasing SEQ; for tests)")
    p.add_argument("--seed", type=int_range(0), default=0,
                   help="episode i of the run starts with env.reset(seed=seed + i)")
    p.add_argument("--extra-delay", type=float_range(0.0), default=0.0,
                   help="seconds added to every predict (a deliberately slow controller)")
    p.add_argument("--catch-up", type=int_range(0), default=ControllerSettings.catch_up,
                   help="late measurements the controller still passes to the policy")
    p.add_argument("--transport", choices=("ipc", "tcp"), default="ipc",
                   help="transport of the local addresses used when none are given")
    p.add_argument("--measurements", default=None,
                   help="the plant's PUB address (default: a local one)")
    p.add_argument("--commands", default=None,
                   help="the controller's PUB address (default: a local one)")
    p.add_argument("--logger-address", default=None,
                   help="the logger's PUB address (default: a local one)")
    p.add_argument("--no-logger", action="store_true",
                   help="with --role plant: do not wait for a logger")
    p.add_argument("--startup-timeout", type=float_range(0.0, low_open=True), default=180.0,
                   help="seconds to wait for the other processes")
    p.add_argument("--plant-cpus", type=_cpus, default=None,
                   help="CPUs the plant process runs on, e.g. 0 or 0,1 (default: as inherited)")
    p.add_argument("--controller-cpus", type=_cpus, default=None,
                   help="CPUs the controller process runs on (default: as inherited)")
    p.add_argument("--realtime-priority", type=int_range(0, 99), default=0,
                   help="SCHED_FIFO priority of the plant and the controller, 1-99, where "
                        "the OS grants it (0: the normal policy); the summary says what "
                        "was granted")
    p.add_argument("--spin", type=float, default=PlantSettings.spin,
                   help="seconds of busy wait of the plant before each deadline "
                        f"(default {PlantSettings.spin:g}; it begins up to 1 ms earlier, "
                        "the resolution of the blocking poll)")
    p.add_argument("--stall-timeout", type=float_range(0.0, low_open=True),
                   default=PlantSettings.stall_timeout,
                   help="seconds without any command after which the controller is "
                        "reported stalled (exit status 3)")
    p.add_argument("--role", choices=ROLES, default="all",
                   help="run all three processes or only one")
    return p


def _pause(text: str) -> tuple[int, int]:
    """An ``argparse`` type: ``SEQ:SAMPLES`` of an injected controller stall."""
    seq, sep, samples = text.partition(":")
    try:
        pair = (int(seq), int(samples))
    except ValueError:
        pair = None
    if not sep or pair is None or pair[0] < 0 or pair[1] < 1:
        raise argparse.ArgumentTypeError(
            f"must be SEQ:SAMPLES with SEQ >= 0 and SAMPLES >= 1 (e.g. 500:10), got {text!r}")
    return pair


def _cpus(text: str) -> tuple[int, ...]:
    """An ``argparse`` type: a comma-separated list of CPU numbers."""
    try:
        cpus = tuple(int(c) for c in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be CPU numbers like 0 or 0,1, got {text!r}"
                                         ) from None
    if any(c < 0 for c in cpus):
        raise argparse.ArgumentTypeError(f"CPU numbers are >= 0, got {text!r}")
    return cpus


def _endpoints(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Endpoints | None:
    given = [args.measurements, args.commands, args.logger_address]
    if args.role == "all" and not any(given):
        return None
    if args.measurements is None or args.commands is None:
        parser.error("--measurements and --commands are needed with explicit addresses "
                     "or a single --role")
    if args.logger_address is None and not (args.role == "plant" and args.no_logger):
        if args.role in ("all", "logger", "plant"):
            parser.error("--logger-address is needed (or, with --role plant, --no-logger)")
    try:
        return Endpoints(args.measurements, args.commands,
                         None if args.no_logger else args.logger_address)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    return None  # unreachable


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0: the run completed; 1: a process
    failed; 3: the controller stalled; bad arguments and a log in use exit with 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.env = resolve_env_id(args.env, args.imports)
        if args.role in ("all", "controller"):  # the policy fails here, not in a process
            check_policy(args.policy, args.env, None if args.zoo is None else str(args.zoo))
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    endpoints = _endpoints(args, parser)
    from nmpc_gym.realtime.runner import RunConfig, run
    from nmpc_gym.realtime.scheduling import Scheduling

    try:
        config = RunConfig(
            env_id=args.env, duration=args.duration, rate_scale=args.rate_scale,
            policy=args.policy, log_path=args.log, endpoints=endpoints,
            transport=args.transport, hold_timeout=args.hold_timeout,
            safe_mode=args.safe_mode, seed=args.seed, extra_delay=args.extra_delay,
            catch_up=args.catch_up,
            live_plot=args.live_plot, startup_timeout=args.startup_timeout,
            imports=tuple(args.imports),
            plant_scheduling=Scheduling(args.plant_cpus, args.realtime_priority),
            controller_scheduling=Scheduling(args.controller_cpus, args.realtime_priority),
            spin=args.spin, zoo=args.zoo, stall_timeout=args.stall_timeout,
            late=args.late, plan_rows=args.plan_rows, pauses=tuple(args.pauses or ()),
        )
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))
    try:
        if args.role != "all":
            return _single_role(args.role, config, endpoints, args.json)
        report = run(config)
    except LockedError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    print(report.format())
    if args.json:
        print(json.dumps(report.figures()))
    if not report.ok:
        return 1
    if report.stalled:
        print(f"warning: {report.all_warnings()[-1]}", file=sys.stderr)
        return 3
    return 0


def _single_role(role: str, config: RunConfig, endpoints: Endpoints | None,
                 as_json: bool) -> int:
    from nmpc_gym.realtime.controller import run_controller
    from nmpc_gym.realtime.logger import run_logger
    from nmpc_gym.realtime.plant import run_plant
    from nmpc_gym.realtime.runner import default_log_path

    assert endpoints is not None
    for warning in endpoints.exposed():
        print(f"warning: {warning}", file=sys.stderr)
    if role == "plant":
        out = run_plant(config.plant_settings(), endpoints)
    elif role == "controller":
        out = run_controller(config.controller_settings(), endpoints)
    else:
        path = config.log_path if config.log_path is not None else \
            default_log_path(config.env_id)
        out = run_logger(config.logger_settings(path), endpoints)
    for key, value in out.items():
        print(f"{key:24s} {value}")
    if as_json:
        print(json.dumps(out))
    return 3 if out.get("controller_stalled") else 0


if __name__ == "__main__":
    sys.exit(main())

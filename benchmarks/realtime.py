"""Deadline misses and latency of the real-time runner per env and sample rate.

    python benchmarks/realtime.py [--duration 3] [--rates 1 2 4] [--policy nmpc]
                                  [--env ENV ...] [--import MODULE ...] [--logs DIR]
                                  [--pin] [--spin SECONDS]

For each env and each rate scale, one run of ``--duration`` wall seconds of ``python -m
nmpc_gym.realtime`` (plant, controller and logger as three processes, ipc transport, NMPC
+ EKF by default) on the shipped envs or the ``--env`` ones (ids or short names; any
registered nmpc_gym tracking env, a user plant after ``--import MODULE``): rate 1 is the
env's sample time (arm 25 ms, crane 2 ms, robot 20 ms), rate 2 and 4 run the samples 2x
and 4x faster (the simulation still advances by the env's dt). Per run the table gives the
wall time per sample, the samples, the deadline misses (command not at the plant when it
takes the next step) split into late commands and unanswered measurements, the latency
from the plant's measurement to the command's receipt at the plant (p50 / p99 / max), the
NMPC solve time (p50 / p99), the plant's own overruns (woken more than one sample late),
the safe-action samples and the env terminations. The figures depend on the machine and
its load; the header line says how many CPUs it has. Logs go to a temporary directory
unless ``--logs`` is given.
The last line printed is all figures as one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import nmpc_gym
from nmpc_gym.agents.policy_specs import policy_kinds_help
from nmpc_gym.envs.registry import env_slug, resolve_env_id
from nmpc_gym.realtime import RunConfig, run
from nmpc_gym.realtime.scheduling import Scheduling


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python benchmarks/realtime.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=3.0, help="wall seconds per run (3)")
    p.add_argument("--rates", type=float, nargs="+", default=[1.0, 2.0, 4.0],
                   help="rate scales (1 2 4)")
    p.add_argument("--policy", default="nmpc", help=f"policy spec: {policy_kinds_help()}")
    p.add_argument("--env", dest="envs", nargs="+", default=list(nmpc_gym.ENV_IDS),
                   help="env ids or short names (default: the shipped envs)")
    p.add_argument("--import", dest="imports", action="append", default=[],
                   metavar="MODULE", help="import MODULE first in every process (repeatable)")
    p.add_argument("--logs", type=Path, default=None, help="keep the logs in this directory")
    p.add_argument("--pin", action="store_true",
                   help="pin the plant to CPU 0 and the controller to CPU 1 (the logger "
                        "stays free); the JSON says what the OS granted")
    p.add_argument("--spin", type=float, default=None,
                   help="the plant's busy wait before each deadline [s] (default: the "
                        "runner's)")
    args = p.parse_args(argv)
    if args.duration <= 0 or any(r <= 0 for r in args.rates):
        p.error("--duration and --rates must be > 0")
    if args.pin and (os.cpu_count() or 1) < 2:
        p.error("--pin needs at least 2 CPUs")
    try:
        args.envs = [resolve_env_id(e, args.imports) for e in args.envs]
    except ValueError as exc:
        p.error(str(exc))
    return args


def _ms(d: dict[str, Any] | None, key: str) -> str:
    if not d or d.get(key) is None:
        return "n/a"
    return f"{d[key]:.2f}"


def row(env_id: str, figures: dict[str, Any]) -> str:
    """One markdown table row of a run's figures."""
    f = figures
    lat, sol = f["latency_ms"], f["solve_time_ms"]
    terms = sum((f["terminations"] or {}).values())
    return (
        f"| {env_slug(env_id)} | x{f['rate_scale']:g} | {f['wall_dt_ms']:.2f} | {f['steps']} "
        f"| {f['deadline_misses']} ({100 * f['deadline_miss_rate']:.1f} %) "
        f"| {f['late_commands']} / {f['unanswered_measurements']} "
        f"| {_ms(lat, 'p50')} / {_ms(lat, 'p99')} / {_ms(lat, 'max')} "
        f"| {_ms(sol, 'p50')} / {_ms(sol, 'p99')} | {f['plant_overruns']} "
        f"| {f['safe_steps']} | {terms} |"
    )


HEADER = (
    "| env | rate | wall dt [ms] | samples | deadline misses | late / unanswered "
    "| latency p50 / p99 / max [ms] | solve p50 / p99 [ms] | plant overruns | safe samples "
    "| terminations |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="nmpc_gym_rt_bench_"))
    print(f"real-time runner, policy {args.policy}, {args.duration:g} s per run, "
          f"{os.cpu_count()} CPUs, {platform.platform()}, "
          f"{datetime.now(UTC).isoformat(timespec='seconds')}"
          + (", plant pinned to CPU 0, controller to CPU 1" if args.pin else ""))
    print(HEADER, flush=True)
    results = []
    for env_id in args.envs:
        for rate in args.rates:
            path = log_dir / f"{env_slug(env_id)}_x{rate:g}.jsonl"
            extra: dict[str, Any] = {}
            if args.pin:
                extra["plant_scheduling"] = Scheduling(cpus=(0,))
                extra["controller_scheduling"] = Scheduling(cpus=(1,))
            if args.spin is not None:
                extra["spin"] = args.spin
            report = run(RunConfig(env_id, duration=args.duration, rate_scale=rate,
                                   policy=args.policy, log_path=path,
                                   imports=tuple(args.imports), **extra))
            figures = report.figures()
            results.append(figures)
            if report.plant is None:
                print(f"| {env_slug(env_id)} | x{rate:g} | FAILED: {figures['errors']} |",
                      flush=True)
            else:
                print(row(env_id, figures), flush=True)
    print(json.dumps({"benchmark": "realtime", "policy": args.policy,
                      "duration_s": args.duration, "cpus": os.cpu_count(),
                      "platform": platform.platform(), "python": sys.version.split()[0],
                      "pinned": args.pin,
                      "runs": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

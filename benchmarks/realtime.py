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

Late commands (``--late-table``): the crane (or the ``--env`` ones) at each rate, with
and without the plan (``late="plan"``: the plant applies the newest command's plan when a
command is late; ``late="hold"``: it holds the last command), under the machine's own
stalls, under injected stalls (``--pause-samples`` samples of controller sleep every
``--pause-every`` seconds) and beside ``--busy`` competing busy processes: deadline misses,
the samples on command / plan / hold / safe, the tracking RMSE and the terminations::

    python benchmarks/realtime.py --late-table --env crane --rates 1 2 --duration 10

With ``--lockstep`` the same stalls are (also) run in lock step (plant and controller in one
process, no clock, :mod:`nmpc_gym.realtime.lockstep`): the cost of the stalls alone,
independent of the machine, each stalled run with the policy told the applied inputs (as
the controller process does) and not told (``tell_applied=False``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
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
from nmpc_gym.realtime.settings import periodic_pauses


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
    p.add_argument("--late-table", action="store_true",
                   help="the late-command table: late=plan and late=hold under the "
                        "machine's stalls, injected pauses and busy processes")
    p.add_argument("--pause-every", type=float, default=1.0,
                   help="seconds between injected controller pauses (1)")
    p.add_argument("--pause-samples", type=int, default=10,
                   help="samples of each injected controller pause (10)")
    p.add_argument("--busy", type=int, default=1,
                   help="busy competing processes of the 'busy' rows (1)")
    p.add_argument("--lockstep", action="store_true",
                   help="the lock-step runs of the same stalls (after the late-command "
                        "table with --late-table, alone without)")
    args = p.parse_args(argv)
    if args.duration <= 0 or any(r <= 0 for r in args.rates):
        p.error("--duration and --rates must be > 0")
    if args.pause_every <= 0 or args.pause_samples < 1 or args.busy < 1:
        p.error("--pause-every must be > 0, --pause-samples and --busy >= 1")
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


def env_dt(env_id: str) -> float:
    """The env's sample time [s]."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        return float(env.unwrapped.dt)
    finally:
        env.close()


def _spin(stop) -> None:
    """A competing process: busy until ``stop`` is set."""
    while not stop.is_set():
        for _ in range(10_000):
            pass


class Busy:
    """``n`` busy processes while the ``with`` block runs."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __enter__(self) -> Busy:
        ctx = mp.get_context("spawn")
        self.stop = ctx.Event()
        self.procs = [ctx.Process(target=_spin, args=(self.stop,), daemon=True)
                      for _ in range(self.n)]
        for proc in self.procs:
            proc.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for proc in self.procs:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()


LATE_HEADER = (
    "| env | rate | wall dt [ms] | stalls | late | samples | deadline misses "
    "| command / plan / hold / safe | tracking RMSE [mm] | terminations |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def late_row(env_id: str, stalls: str, figures: dict[str, Any]) -> str:
    """One row of the late-command table."""
    f = figures
    a = f["applied_inputs"] or {}
    terms = f["terminations"] or {}
    return (
        f"| {env_slug(env_id)} | x{f['rate_scale']:g} | {f['wall_dt_ms']:.2f} | {stalls} "
        f"| {f['late']} | {f['steps']} "
        f"| {f['deadline_misses']} ({100 * f['deadline_miss_rate']:.1f} %) "
        f"| {a.get('command')} / {a.get('plan')} / {a.get('hold')} / {a.get('safe')} "
        f"| {1e3 * f['rms_tracking_error']:.3f} "
        f"| {sum(terms.values())}{' ' + str(terms) if terms else ''} |"
    )


def late_table(args: argparse.Namespace, log_dir: Path) -> list[dict[str, Any]]:
    """Run and print the late-command table; returns its rows' figures."""
    print(f"late commands: {args.duration:g} s per run, pauses of {args.pause_samples} "
          f"samples every {args.pause_every:g} s, {args.busy} busy process(es), "
          f"{os.cpu_count()} CPUs, {platform.platform()}, "
          f"{datetime.now(UTC).isoformat(timespec='seconds')}")
    print(LATE_HEADER, flush=True)
    results = []
    for env_id in args.envs:
        for rate in args.rates:
            wall_dt = env_dt(env_id) / rate
            steps = max(1, round(args.duration / wall_dt))
            every = max(args.pause_samples + 1, round(args.pause_every / wall_dt))
            pauses = periodic_pauses(every, args.pause_samples, steps)
            stall_kinds = (("machine", (), 0),
                           (f"pause {args.pause_samples} / {args.pause_every:g} s", pauses, 0),
                           (f"busy x{args.busy}", (), args.busy))
            for stalls, p, busy in stall_kinds:
                for late in ("plan", "hold"):
                    path = log_dir / f"{env_slug(env_id)}_x{rate:g}_{late}_{len(results)}.jsonl"
                    config = RunConfig(env_id, duration=args.duration, rate_scale=rate,
                                       policy=args.policy, log_path=path, late=late,
                                       pauses=p, imports=tuple(args.imports))
                    if busy:
                        with Busy(busy):
                            report = run(config)
                    else:
                        report = run(config)
                    figures = report.figures()
                    figures["stalls"] = stalls
                    results.append(figures)
                    if report.plant is None:
                        print(f"| {env_slug(env_id)} | x{rate:g} | {stalls} | {late} "
                              f"| FAILED: {figures['errors']} |", flush=True)
                    else:
                        print(late_row(env_id, stalls, figures), flush=True)
    return results


def lockstep_table(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The injected pauses in lock step (no clock): tracking RMSE with and without the
    plan, against the run without pauses."""
    from nmpc_gym.realtime.lockstep import run_lockstep

    print(f"\nlock step (no clock), {args.duration:g} s of simulated time, pauses of "
          f"{args.pause_samples} samples every {args.pause_every:g} s")
    print("| env | stalls | late | applied input told | command / plan / hold / safe "
          "| tracking RMSE [mm, mrad] | RMSE / without pauses | terminations |\n"
          "|---|---|---|---|---|---|---|---|", flush=True)
    out = []
    for env_id in args.envs:
        dt = env_dt(env_id)
        steps = max(1, round(args.duration / dt))
        every = max(args.pause_samples + 1, round(args.pause_every / dt))
        base = run_lockstep(env_id, steps, policy=args.policy)
        for late in ("plan", "hold"):
            for stalls, p in (("none", ()),
                              (f"pause {args.pause_samples} / {args.pause_every:g} s",
                               periodic_pauses(every, args.pause_samples, steps))):
                # without stalls the plant applies the policy's answers: nothing to tell
                for tell in (True, False) if p else (True,):
                    r = base if not p and late == "plan" else run_lockstep(
                        env_id, steps, policy=args.policy, pauses=p, late=late,
                        tell_applied=tell)
                    c = r.counts
                    ratio = r.rms_tracking_error / base.rms_tracking_error
                    told = f"yes ({r.applied_told})" if tell else "no"
                    print(f"| {env_slug(env_id)} | {stalls} | {late} | {told} "
                          f"| {c['command']} / {c['plan']} / {c['hold']} / {c['safe']} "
                          f"| {1e3 * r.rms_tracking_error:.4f} | {ratio:.2f} "
                          f"| {sum(r.terminations.values())} |", flush=True)
                    out.append({"env_id": env_id, "stalls": stalls, "late": late,
                                "tell_applied": tell, "applied_told": r.applied_told,
                                "counts": c, "rms_tracking_error": r.rms_tracking_error,
                                "rms_ratio": ratio, "terminations": r.terminations})
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.late_table or args.lockstep:
        log_dir = args.logs or Path(tempfile.mkdtemp(prefix="nmpc_gym_rt_bench_"))
        runs = late_table(args, log_dir) if args.late_table else None
        lockstep = lockstep_table(args) if args.lockstep else None
        print(json.dumps({"benchmark": "realtime_late", "policy": args.policy,
                          "duration_s": args.duration, "cpus": os.cpu_count(),
                          "platform": platform.platform(), "python": sys.version.split()[0],
                          "pause_samples": args.pause_samples,
                          "pause_every_s": args.pause_every, "busy": args.busy,
                          "runs": runs, "lockstep": lockstep}))
        return 0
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

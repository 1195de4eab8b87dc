"""Stalls of a busy process on this machine, with nothing of nmpc_gym running: what the
real-time runner's deadline misses are measured against.

    python benchmarks/cpu_stalls.py [--seconds 4] [--processes N] [--threshold-ms 0.3]

Starts ``--processes`` processes (default: one per CPU, so that every CPU is busy, as
the plant's busy wait and the controller make them in a real-time run) that each read
``time.perf_counter()`` in a tight loop for ``--seconds`` and record every gap between two
reads longer than ``--threshold-ms``: time the process did not run (preempted by the OS,
the hypervisor or an interrupt). Prints per process the number of gaps over 0.5, 1 and 2
ms, the longest, the median spacing of the gaps over 0.5 ms (a periodic disturbance shows
as a steady spacing) and the gaps' start times; the last line is one JSON object. A
real-time sample of 2 ms is missed when such a gap of the plant or the controller takes
most of it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import time


def _busy(seconds: float, threshold: float, queue) -> None:
    t0 = time.perf_counter()
    last = t0
    gaps = []
    while True:
        t = time.perf_counter()
        if t - last > threshold:
            gaps.append((last - t0, t - last))
        last = t
        if t - t0 > seconds:
            break
    queue.put(gaps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    p.add_argument("--threshold-ms", type=float, default=0.3)
    args = p.parse_args()
    if args.seconds <= 0 or args.processes < 1 or args.threshold_ms <= 0:
        p.error("--seconds, --processes and --threshold-ms must be > 0")
    queue = mp.Queue()
    procs = [mp.Process(target=_busy, args=(args.seconds, args.threshold_ms * 1e-3, queue))
             for _ in range(args.processes)]
    for proc in procs:
        proc.start()
    results = [queue.get() for _ in procs]
    for proc in procs:
        proc.join()
    summary = []
    print(f"{args.processes} busy processes for {args.seconds:g} s on {os.cpu_count()} CPUs "
          f"({platform.machine()}, {platform.platform()})")
    for i, gaps in enumerate(results):
        ms = [g * 1e3 for _, g in gaps]
        starts = [s for s, g in gaps if g > 5e-4]
        spacing = (statistics.median(b - a for a, b in zip(starts, starts[1:]))
                   if len(starts) > 2 else float("nan"))
        row = {
            "gaps_over_0.5ms": sum(g > 0.5 for g in ms),
            "gaps_over_1ms": sum(g > 1.0 for g in ms),
            "gaps_over_2ms": sum(g > 2.0 for g in ms),
            "longest_ms": round(max(ms, default=0.0), 3),
            "median_spacing_s": round(spacing, 3),
            "starts_s": [round(s, 3) for s in starts],
        }
        summary.append(row)
        print(f"process {i}: gaps > 0.5 / 1 / 2 ms: {row['gaps_over_0.5ms']} / "
              f"{row['gaps_over_1ms']} / {row['gaps_over_2ms']}, longest "
              f"{row['longest_ms']:.2f} ms, median spacing {spacing:.3f} s, at "
              f"{row['starts_s'][:12]} s")
    print(json.dumps({"benchmark": "cpu_stalls", "seconds": args.seconds,
                      "processes": args.processes, "cpus": os.cpu_count(),
                      "threshold_ms": args.threshold_ms, "results": summary}))


if __name__ == "__main__":
    main()

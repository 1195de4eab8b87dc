"""The floor under the real-time runner's latency on this machine: a ZeroMQ ipc round trip
between two processes, and the pauses a busy-waiting process sees.

    python benchmarks/ipc_latency.py [--round-trips 2000] [--gap 0.002] [--spin-seconds 3]

Round trips: a PAIR socket pair over ipc, a 100-byte message echoed back, ``--gap`` seconds
of sleep between round trips (the processes are idle in between, as at a sample rate),
with each side either blocking in ``recv`` or busy-polling (``NOBLOCK``). Pauses: one
process reads the clock in a tight loop for ``--spin-seconds``; a gap between two readings
is time the process did not run (other processes, the hypervisor). The last line printed
is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import tempfile
import time

import numpy as np


def _recv(sock, zmq, spin: bool) -> bytes:
    if not spin:
        return sock.recv()
    while True:
        try:
            return sock.recv(zmq.NOBLOCK)
        except zmq.Again:
            pass


def _echo(address: str, spin: bool) -> None:
    import zmq

    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.connect(address)
    while True:
        m = _recv(s, zmq, spin)
        if m == b"q":
            break
        s.send(m)
    s.close()
    ctx.term()


def round_trips(n: int, gap: float, spin_echo: bool, spin_main: bool) -> np.ndarray:
    """Round-trip times [ms] of ``n`` messages."""
    import zmq

    address = f"ipc://{tempfile.mkdtemp(prefix='nmpc_gym_ipc_')}/sock"
    ctx = zmq.Context()
    s = ctx.socket(zmq.PAIR)
    s.bind(address)
    p = mp.get_context("spawn").Process(target=_echo, args=(address, spin_echo))
    p.start()
    s.send(b"x")
    s.recv()
    out = np.empty(n)
    payload = b"x" * 100
    for i in range(n):
        t0 = time.perf_counter()
        s.send(payload)
        _recv(s, zmq, spin_main)
        out[i] = time.perf_counter() - t0
        if gap:
            time.sleep(gap)
    s.send(b"q")
    p.join()
    s.close()
    ctx.term()
    return out * 1e3


def pauses(seconds: float) -> np.ndarray:
    """Gaps [ms] between consecutive clock readings of a busy loop."""
    t_end = time.perf_counter() + seconds
    prev = time.perf_counter()
    gaps = []
    while prev < t_end:
        now = time.perf_counter()
        gaps.append(now - prev)
        prev = now
    return np.asarray(gaps) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--round-trips", type=int, default=2000)
    ap.add_argument("--gap", type=float, default=0.002)
    ap.add_argument("--spin-seconds", type=float, default=3.0)
    args = ap.parse_args()
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, gap {args.gap * 1e3:g} ms between "
          f"round trips")
    results = {}
    for spin_echo, spin_main in ((False, False), (True, False), (True, True)):
        rt = round_trips(args.round_trips, args.gap, spin_echo, spin_main)
        name = f"echo {'busy' if spin_echo else 'blocking'}, caller " \
               f"{'busy' if spin_main else 'blocking'}"
        results[name] = {"p50_ms": float(np.median(rt)), "p99_ms": float(np.percentile(rt, 99)),
                         "max_ms": float(rt.max())}
        print(f"round trip, {name:34s} p50 {np.median(rt):.3f}  p99 "
              f"{np.percentile(rt, 99):.3f}  max {rt.max():.3f} ms")
    g = pauses(args.spin_seconds)
    counts = {f">{t}ms": int(np.sum(g > t)) for t in (0.1, 0.5, 1.0, 2.0)}
    print(f"busy loop, {args.spin_seconds:g} s: pauses {counts}, longest {g.max():.2f} ms")
    print(json.dumps({"benchmark": "ipc_latency", "cpus": os.cpu_count(),
                      "round_trips": results, "pauses": counts,
                      "longest_pause_ms": float(g.max())}))


if __name__ == "__main__":
    main()

"""What numba's reference counting of arrays costs in a compiled inner loop.

    python benchmarks/refcount.py [--calls 2000000]

Numba counts references to arrays with atomic increments and decrements. It removes the
pairs it can prove unnecessary, but keeps one pair for every array argument of a
function that is still in use after a call to another compiled function (the callee
might release it), and one for every array bound by a numba-inlined helper or held by a
view across such a call. This script times one call of a small kernel with six array
arguments that calls the friction model (a compiled function passed in, as the plant
kernels do) and uses its outputs afterwards, against the same arithmetic split so that
no array is in use across the call, and prints the pairs numba left in each (counted in
the optimised LLVM IR) and the cost per atomic update. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

# a private cache: the LLVM IR of freshly compiled functions can be inspected
os.environ.setdefault("NUMBA_CACHE_DIR", tempfile.mkdtemp(prefix="nmpc_gym_refcount_"))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from nmpc_gym.models.friction import LinearFrictionParams, linear_joint_friction  # noqa: E402


@njit
def _held(x, a, b, c, d, e, fp, fk):
    """Arrays read and written after the friction call: numba keeps their pairs."""
    h, dh = fk(x[0], fp, 0)
    x[1] += a[0] + b[0] + c[0] + d[0] + e[0] + h + dh


@njit
def _sum(x, a, b, c, d, e):
    """The same arithmetic with no call: every pair pruned."""
    return a[0] + b[0] + c[0] + d[0] + e[0]


@njit
def _friction(v, fp, fk):
    """The call alone, scalars in and out (one array argument, used only by the call)."""
    h, dh = fk(v, fp, 0)
    return h + dh


@njit
def _loop_held(n, x, a, b, c, d, e, fp, fk):
    for _ in range(n):
        _held(x, a, b, c, d, e, fp, fk)


@njit
def _loop_split(n, x, a, b, c, d, e, fp, fk):
    for _ in range(n):
        s = _sum(x, a, b, c, d, e)
        x[1] += s + _friction(x[0], fp, fk)


def _pairs(dispatcher) -> int:
    ir = dispatcher.inspect_llvm(dispatcher.signatures[0])
    return ir.count("call void @NRT_incref")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2_000_000)
    args = ap.parse_args()
    x = np.full(3, 0.3)
    a = np.ones(3)
    fp = LinearFrictionParams.zero(2).as_array()
    arrays = (x, a, a.copy(), a.copy(), a.copy(), a.copy(), fp, linear_joint_friction)
    times = {}
    for name, loop in (("held across the call", _loop_held), ("split", _loop_split)):
        loop(10, *arrays)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            loop(args.calls, *arrays)
            best = min(best, (time.perf_counter() - t0) / args.calls)
        times[name] = best * 1e9
    held = _pairs(_held)
    split = _pairs(_sum) + _pairs(_friction)
    per_update = (times["held across the call"] - times["split"]) / max(2 * (held - split), 1)
    print(f"arrays held across the call: {times['held across the call']:6.1f} ns per call, "
          f"{held} reference-count pairs left")
    print(f"split (no array across it):  {times['split']:6.1f} ns per call, "
          f"{split} pairs left")
    print(f"about {per_update:.1f} ns per atomic update")
    print(json.dumps({"benchmark": "refcount", "calls": args.calls,
                      "held_ns": times["held across the call"], "split_ns": times["split"],
                      "held_pairs": held, "split_pairs": split,
                      "ns_per_atomic_update": per_update}))


if __name__ == "__main__":
    main()

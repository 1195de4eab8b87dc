"""The compiled NMPC solver against IPOPT on the problems of real closed-loop episodes.

    python benchmarks/solver.py [--episodes-steps 400] [--max-problems 0] [--repeats 3]
                                [--seed 0] [--quick]

For each env (``gym.make`` defaults: friction, disturbance and measurement noise all on)
one seeded episode runs with ``NMPCPolicy`` (default settings, method "gauss-newton"),
recording every optimal control problem it solved. Each recorded problem is then solved
again from the same warm start by

- our "gauss-newton" (the policy's settings),
- our "cg", the paper's conjugate-gradient method (``max_iter`` 200, the settings'
  tolerances),
- IPOPT on the multiple-shooting form of the same problem
  (:func:`nmpc_gym.agents.reference_solver.solve_ipopt`, exact Hessian, ``tol`` 1e-10).

Our solvers are timed around the call of ``solve_ocp``'s compiled specialisation for the
env's plant (``nmpc_gym._numba.bind``, compiled beforehand, as ``NMPCPolicy`` calls it), so
numba's type dispatch on the plant argument (tens of microseconds, more than a solve) is
not timed: each problem is solved ``--repeats`` times and the fastest is its time (timer and
scheduler noise removed; the p99 of the first timed run is in the JSON as
``p99_first_ms``). IPOPT is timed by its
own ``t_wall_total`` and, around the call, by the wall clock (the NLP is built and cached
before, so neither includes construction). Costs of all three are evaluated by
``total_cost`` on each method's ``U``; the relative difference ``(J - J_ipopt) / |J_ipopt|``
is negative where our method found the lower cost.

``--episodes-steps S`` (or ``--episode-steps``) truncates each episode after ``S`` steps;
``--max-problems M`` re-solves an evenly spaced subset of ``M`` problems per env (0: all;
the full run re-solves all 2900 problems in well under a minute on two cores);
``--quick`` is 300-step episodes, 150 problems per env and 2 repeats.
The last line printed is one JSON object with all figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym._numba import bind
from nmpc_gym.agents.nmpc import NMPCPolicy
from nmpc_gym.agents.ocp import TOL_COST_DEFAULTS
from nmpc_gym.agents.records import SolverOptions, problem_records
from nmpc_gym.agents.reference_solver import solve_ipopt
from nmpc_gym.agents.solver import METHODS, ocp_plant, solve_ocp, total_cost
from nmpc_gym.agents.status import SolverStatus

OUR_METHODS = ("gauss-newton", "cg")
CG_MAX_ITER = 200
IPOPT_TOL = 1e-10
#: Array entries of a recorded problem (``NMPCPolicy.problem_data``).
ARRAY_KEYS = ("x0", "U0", "D", "p", "fp", "Yd", "Xd", "Ur", "q", "s", "r", "qN", "sN", "pen",
              "lo", "hi")


def record_episode(env_id: str, seed: int, steps: int | None,
                   tol_cost: float | None = None) -> tuple[list[dict], Any, dict, str]:
    """Run one seeded closed-loop episode (at most ``steps`` steps) and return the recorded
    problems, the policy's settings, a summary of the episode and the plant's name
    (``tol_cost``: Gauss-Newton's cost tolerance, None for its default)."""
    env = gym.make(env_id)
    plant = env.unwrapped.plant
    policy = NMPCPolicy.for_env(env, method="gauss-newton", tol_cost=tol_cost)
    policy.record_problems = True
    obs, _ = env.reset(seed=seed)
    start, n, terminated, reward = True, 0, False, 0.0
    while steps is None or n < steps:
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, r, terminated, truncated, _ = env.step(action)
        reward += float(r)
        n += 1
        if terminated or truncated:
            break
    env.close()
    summary = {"steps": n, "terminated": bool(terminated), "return": reward,
               "dt": float(policy.layout.dt), "horizon": int(policy.settings.horizon)}
    return policy.recorded, policy.settings, summary, plant


def _prepared(problem: dict) -> dict:
    """The problem with fresh, writable, C-contiguous float64 arrays: the exact argument
    types the bound solver was compiled for (it does not check them)."""
    out = dict(problem)
    for k in ARRAY_KEYS:
        out[k] = np.ascontiguousarray(np.array(problem[k], dtype=np.float64))
    out["T"] = float(problem["T"])
    return out


def _args(problem: dict) -> tuple:
    """``solve_ocp``'s arguments but the options: the plant, ``x0``, ``U0``, ``D`` and the
    records of the model, the references, the weights and the bounds."""
    p = problem
    return (ocp_plant(p["plant"]), p["x0"], p["U0"], p["D"], *problem_records(p))


_BOUND: dict[tuple, Any] = {}


def bound_solver(args: tuple) -> Any:
    """``solve_ocp``'s dispatch-free entry point for the types of ``args`` (compiled, or
    loaded from numba's cache, on the first call per type signature)."""
    sig = tuple(solve_ocp.typeof_pyval(a) for a in args)
    fn = _BOUND.get(sig)
    if fn is None:
        fn = _BOUND[sig] = bind(solve_ocp, *args)
    return fn


def _cost(problem: dict, U: np.ndarray) -> float:
    model, ref, weights, _ = problem_records(problem)
    return float(total_cost(ocp_plant(problem["plant"]), problem["x0"],
                            np.ascontiguousarray(U), problem["D"], model, ref, weights))


def time_ours(problem: dict, options: SolverOptions, repeats: int) -> dict:
    """Solve with ``options`` (the method's); the fastest of ``repeats`` timed calls of
    the bound (dispatch-free) solver."""
    args = (*_args(problem), options)
    solve = bound_solver(args)
    best, first = np.inf, np.nan
    for k in range(repeats):
        t0 = time.perf_counter()
        U, status, iters, _, gnorm = solve(*args)
        dt = time.perf_counter() - t0
        best = min(best, dt)
        if k == 0:
            first = dt
    return {"time": best, "time_first": first, "iterations": int(iters),
            "status": SolverStatus(status).label, "cost": _cost(problem, U),
            "gradient_norm": float(gnorm)}


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


def summarise(rows: list[dict], ipopt_rows: list[dict], time_key: str = "time") -> dict:
    """Figures of one method on one plant (times in ms)."""
    t = [r[time_key] * 1e3 for r in rows]
    it = [r["iterations"] for r in rows]
    rel = [(r["cost"] - ip["cost"]) / max(abs(ip["cost"]), 1e-300)
           for r, ip in zip(rows, ipopt_rows)]
    out = {
        "median_ms": _pct(t, 50), "p99_ms": _pct(t, 99), "max_ms": float(np.max(t)),
        "iterations_median": float(np.median(it)), "iterations_max": int(np.max(it)),
        "rel_cost_diff_median": float(np.median(rel)), "rel_cost_diff_max": float(np.max(rel)),
        "rel_cost_diff_min": float(np.min(rel)),
        "rel_cost_diff_p99": _pct(rel, 99),
        "fraction_within_1e-3": float(np.mean(np.asarray(rel) <= 1e-3)),
        "fraction_within_1e-6": float(np.mean(np.asarray(rel) <= 1e-6)),
        "status": dict(Counter(r["status"] for r in rows)),
    }
    if "time_first" in rows[0]:
        out["p99_first_ms"] = _pct([r["time_first"] * 1e3 for r in rows], 99)
    return out


def benchmark_env(env_id: str, seed: int, steps: int | None, max_problems: int,
                  repeats: int, tol_cost: float | None = None) -> dict:
    recorded, settings, episode, plant = record_episode(env_id, seed, steps, tol_cost)
    n_all = len(recorded)
    if max_problems and n_all > max_problems:
        idx = np.unique(np.linspace(0, n_all - 1, max_problems).round().astype(int))
    else:
        idx = np.arange(n_all)
    problems = [_prepared(recorded[i]) for i in idx]
    options = {
        "gauss-newton": SolverOptions(METHODS["gauss-newton"], settings.max_iterations,
                                      settings.tol_grad, settings.tol_cost, settings.levenberg),
        # the paper's CG with its own default cost tolerance (its stall test)
        "cg": SolverOptions(METHODS["cg"], CG_MAX_ITER, settings.tol_grad,
                            TOL_COST_DEFAULTS["cg"], settings.levenberg),
    }
    # compile our solvers and build IPOPT's NLP outside the timings
    for m in OUR_METHODS:
        args = (*_args(problems[0]), options[m])
        bound_solver(args)(*args)
    built = solve_ipopt(problems[0], tol=IPOPT_TOL)
    ipopt_rows = []
    for prob in problems:
        res = solve_ipopt(prob, tol=IPOPT_TOL)
        ipopt_rows.append({"time": res["solve_time"], "wall": res["wall_time"],
                           "iterations": res["iterations"], "status": res["status"],
                           "cost": res["cost"], "defect": res["defect"]})
    ours = {m: [time_ours(prob, options[m], repeats) for prob in problems]
            for m in OUR_METHODS}
    methods = {m: summarise(rows, ipopt_rows) for m, rows in ours.items()}
    ip = summarise(ipopt_rows, ipopt_rows)
    ip["wall_median_ms"] = _pct([r["wall"] * 1e3 for r in ipopt_rows], 50)
    ip["wall_p99_ms"] = _pct([r["wall"] * 1e3 for r in ipopt_rows], 99)
    ip["max_defect"] = float(max(r["defect"] for r in ipopt_rows))
    ip["build_time_s"] = float(built["build_time"])
    for m in OUR_METHODS:
        methods[m]["speedup_vs_ipopt"] = ip["median_ms"] / methods[m]["median_ms"]
        methods[m]["speedup_vs_ipopt_wall"] = ip["wall_median_ms"] / methods[m]["median_ms"]
    methods["ipopt"] = ip
    # where our Gauss-Newton ends above IPOPT: how did those solves stop?
    gn = ours["gauss-newton"]
    worst = int(np.argmax([(r["cost"] - i["cost"]) / abs(i["cost"])
                           for r, i in zip(gn, ipopt_rows)]))
    return {
        "env_id": env_id, "plant": plant, "episode": episode,
        "problems_recorded": n_all, "problems_solved": len(problems),
        "settings": {"horizon": settings.horizon, "max_iterations": settings.max_iterations,
                     "tol_grad": settings.tol_grad, "tol_cost": settings.tol_cost},
        "methods": methods,
        "gauss_newton_worst": {"index": int(idx[worst]), **gn[worst],
                               "ipopt_cost": ipopt_rows[worst]["cost"],
                               "ipopt_status": ipopt_rows[worst]["status"]},
    }


def _status_text(status: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(status.items(), key=lambda kv: -kv[1]))


def print_table(results: list[dict]) -> None:
    head = (f"  {'method':<14}{'median ms':>10}{'p99 ms':>9}{'IPOPT/ours':>11}"
            f"{'iters med/max':>15}{'rel. cost diff med / max':>27}   stops")
    for res in results:
        ep = res["episode"]
        print(f"\n{res['plant']} ({res['env_id']}): N = {res['settings']['horizon']}, "
              f"T = {ep['dt'] * 1e3:g} ms (horizon {res['settings']['horizon'] * ep['dt'] * 1e3:g}"
              f" ms); episode {ep['steps']} steps, terminated={ep['terminated']}; "
              f"{res['problems_solved']} of {res['problems_recorded']} problems re-solved")
        print(head)
        for m in (*OUR_METHODS, "ipopt"):
            f = res["methods"][m]
            ratio = f"{f['speedup_vs_ipopt']:.1f}x" if m != "ipopt" else "1x"
            print(f"  {m:<14}{f['median_ms']:>10.4f}{f['p99_ms']:>9.4f}{ratio:>11}"
                  f"{f['iterations_median']:>9.0f} / {f['iterations_max']:<4d}"
                  f"{f['rel_cost_diff_median']:>13.2e} / {f['rel_cost_diff_max']:<9.2e}   "
                  f"{_status_text(f['status'])}")
        ip = res["methods"]["ipopt"]
        print(f"  ipopt wall clock around the call: median {ip['wall_median_ms']:.4f} ms, "
              f"p99 {ip['wall_p99_ms']:.4f} ms (gauss-newton "
              f"{res['methods']['gauss-newton']['speedup_vs_ipopt_wall']:.1f}x faster); "
              f"max shooting defect {ip['max_defect']:.1e}; NLP build "
              f"{ip['build_time_s']:.2f} s (not timed)")
        for m in OUR_METHODS:
            f = res["methods"][m]
            print(f"  {m}: costs within 1e-6 / 1e-3 of IPOPT's in "
                  f"{100 * f['fraction_within_1e-6']:.1f} % / "
                  f"{100 * f['fraction_within_1e-3']:.1f} % of the problems; lowest "
                  f"{f['rel_cost_diff_min']:.2e}; p99 of first-run times "
                  f"{f['p99_first_ms']:.4f} ms")
        w = res["gauss_newton_worst"]
        print(f"  gauss-newton's largest excess: problem {w['index']}, stopped "
              f"'{w['status']}' after {w['iterations']} iterations, projected gradient "
              f"{w['gradient_norm']:.1e}, cost {w['cost']:.6g} vs IPOPT {w['ipopt_cost']:.6g} "
              f"({w['ipopt_status']})")


def goals(results: list[dict]) -> list[dict]:
    by = {r["plant"]: r["methods"] for r in results}
    out = []
    if "arm" in by:
        gn = by["arm"]["gauss-newton"]
        out.append({"goal": "arm: median gauss-newton >= 50x faster than IPOPT",
                    "value": gn["speedup_vs_ipopt"], "passed": gn["speedup_vs_ipopt"] >= 50})
        out.append({"goal": "arm: gauss-newton cost within 1e-3 relative of IPOPT (max)",
                    "value": gn["rel_cost_diff_max"],
                    "passed": gn["rel_cost_diff_max"] <= 1e-3})
    if "crane" in by:
        gn = by["crane"]["gauss-newton"]
        out.append({"goal": "crane: p99 gauss-newton < 0.5 ms", "value": gn["p99_ms"],
                    "passed": gn["p99_ms"] < 0.5})
    if "mobile_robot" in by:
        gn = by["mobile_robot"]["gauss-newton"]
        out.append({"goal": "mobile robot: median gauss-newton < 0.05 ms",
                    "value": gn["median_ms"], "passed": gn["median_ms"] < 0.05})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episode-steps", "--episodes-steps", type=int, default=None,
                        help="truncate each episode after this many steps (default: full)")
    parser.add_argument("--max-problems", type=int, default=0,
                        help="re-solve an evenly spaced subset of this many problems per "
                             "env (default 0: all)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed calls of our solvers per problem; the fastest counts")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tol-cost", type=float, default=None,
                        help="Gauss-Newton's relative cost tolerance for the episode and the "
                             "re-solves (default: NMPCSettings' default; CG keeps its own)")
    parser.add_argument("--quick", action="store_true",
                        help="short run: 300-step episodes, 150 problems, 2 repeats")
    args = parser.parse_args(argv)
    if args.quick:
        args.episode_steps = args.episode_steps or 300
        args.max_problems = args.max_problems or 150
        args.repeats = 2
    if args.episode_steps is not None and args.episode_steps < 1:
        parser.error("--episode-steps must be >= 1")
    if args.max_problems < 0 or args.repeats < 1:
        parser.error("--max-problems must be >= 0 and --repeats >= 1")
    t0 = time.perf_counter()
    results = [benchmark_env(env_id, args.seed, args.episode_steps, args.max_problems,
                             args.repeats, args.tol_cost) for env_id in nmpc_gym.ENV_IDS]
    print_table(results)
    print()
    checks = goals(results)
    for g in checks:
        print(f"{'PASS' if g['passed'] else 'FAIL'}: {g['goal']} (got {g['value']:.4g})")
    elapsed = time.perf_counter() - t0
    print(f"total {elapsed:.1f} s")
    crane = next((r for r in results if r["plant"] == "crane"), None)
    report = {
        "benchmark": "solver",
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "seed": args.seed,
        "repeats": args.repeats,
        "episode_steps": args.episode_steps,
        "max_problems": args.max_problems,
        "tol_cost": args.tol_cost,
        "ipopt_tol": IPOPT_TOL,
        "cg_max_iter": CG_MAX_ITER,
        "crane_horizon": None if crane is None else crane["settings"]["horizon"],
        "crane_sample_time_s": None if crane is None else crane["episode"]["dt"],
        "results": results,
        "goals": checks,
        "elapsed_s": elapsed,
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())

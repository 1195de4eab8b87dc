"""Speed of the arm's kernels generated from its equations against the hand-written ones.

    python benchmarks/generated_kernels.py [--calls 200000] [--steps 60] [--repeats 5]
                                           [--seed 0]

The generated kernels are those of :func:`nmpc_gym.plants.arm.equations.generated_arm`
(sympy equations -> numba source, :mod:`nmpc_gym.plants.symbolic`), the hand-written ones
those of :mod:`nmpc_gym.plants.arm.model`. Three figures per set, each the best of
``--repeats`` timed runs:

- ``rhs_jac`` calls per second: a compiled loop calling the kernel ``--calls`` times at
  states that change with every call (so nothing is hoisted out of the loop);
- RK4 steps per second: the simulator's ``step`` over the env's sample (25 ms, 5
  substeps), in a compiled loop, ``--calls / 10`` steps (the two sets timed in turn
  within each repeat);
- one NMPC solve: the optimal control problems of a seeded ``nmpc_gym/Arm-v0`` episode
  (``--steps`` samples, recorded with the hand-written kernels) solved again from the
  same warm start with each set in turn (``solve_ocp``'s compiled entry point,
  Gauss-Newton, the default settings); the median over the problems, and the largest
  difference of the two solutions.

The ratio is generated / hand-written time (1.0: as fast). The last line is one JSON
object with all figures. The first run compiles the generated kernels and the solver for
them (minutes); later runs load them from numba's cache.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np
from numba import njit

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym._numba import bind
from nmpc_gym.agents.nmpc import NMPCPolicy
from nmpc_gym.agents.ocp_model import make_ocp_plant
from nmpc_gym.agents.records import SolverOptions, problem_records
from nmpc_gym.agents.solver import METHODS, solve_ocp
from nmpc_gym.plants.arm import model as arm
from nmpc_gym.plants.arm.equations import generated_arm

DT, N_SUB = 0.025, 5


@njit(cache=True)
def _rhs_jac_loop(rhs_jac, X, U, p, fk, fp, n):
    w = np.zeros(1)
    f, Fx, Fu = np.empty(4), np.empty((4, 4)), np.empty((4, 2))
    acc = 0.0
    m = X.shape[0]
    for i in range(n):
        rhs_jac(X[i % m], U[i % m], p, fk, fp, w, f, Fx, Fu)
        acc += Fx[2, 1] + Fu[3, 1] + f[2]
    return acc


@njit(cache=True)
def _step_loop(step, X, U, p, fk, fp, dt, n_sub, n):
    acc = 0.0
    m = X.shape[0]
    for i in range(n):
        acc += step(X[i % m], U[i % m], p, fk, fp, dt, n_sub)[2]
    return acc


def _best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def kernel_rates(kernels: dict, calls: int, repeats: int, seed: int) -> dict:
    """Calls per second of ``rhs_jac`` and ``step`` of each kernel set; the sets are
    timed alternately within each repeat (their order swapped every repeat), so that a
    change of the machine's speed during the run falls on both."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-np.pi, -np.pi, -5, -5], [np.pi, np.pi, 5, 5], (1024, 4))
    U = rng.uniform([-150, -80], [150, 80], (1024, 2))
    fr = arm.default_arm_friction(0.05)
    fk, fp, p = fr.kernel, fr.as_array(), arm.ArmParams().as_array()
    n_steps = max(calls // 10, 1)
    for k in kernels.values():
        _rhs_jac_loop(k.rhs_jac, X, U, p, fk, fp, 10)  # compile / load
        _step_loop(k.step, X, U, p, fk, fp, DT, N_SUB, 10)
    best = {name: [np.inf, np.inf] for name in kernels}
    names = list(kernels)
    for r in range(repeats):
        for name in (names if r % 2 == 0 else names[::-1]):
            k = kernels[name]
            best[name][0] = min(best[name][0], _best(
                lambda k=k: _rhs_jac_loop(k.rhs_jac, X, U, p, fk, fp, calls), 1))
            best[name][1] = min(best[name][1], _best(
                lambda k=k: _step_loop(k.step, X, U, p, fk, fp, DT, N_SUB, n_steps), 1))
    return {name: {"rhs_jac_per_s": calls / t_jac, "steps_per_s": n_steps / t_step}
            for name, (t_jac, t_step) in best.items()}


def record_problems(steps: int, seed: int) -> tuple[list[dict], object]:
    """The OCPs of one seeded arm episode (hand-written kernels) and the settings."""
    env = gym.make("nmpc_gym/Arm-v0")
    policy = NMPCPolicy.for_env(env, method="gauss-newton")
    policy.record_problems = True
    obs, _ = env.reset(seed=seed)
    for k in range(steps):
        action, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    env.close()
    return policy.recorded, policy.settings


def solve_times(kernels: dict, steps: int, repeats: int, seed: int) -> dict:
    """Median and mean solve time of the recorded problems with each kernel set; each
    problem is solved with both sets in turn (their order swapped every problem), so that
    a change of the machine's speed during the run falls on both."""
    problems, st = record_problems(steps, seed)
    spec = arm.ARM_SPEC
    options = SolverOptions(METHODS["gauss-newton"], st.max_iterations, st.tol_grad,
                            st.tol_cost, st.levenberg)
    plants = {name: make_ocp_plant(k.rhs, k.rhs_jac, k.track, k.penalty, spec.work_size,
                                   max(spec.n_penalty, 1), spec.nx, spec.nu, spec.n_tracked)
              for name, k in kernels.items()}
    solvers: dict = {}
    times = {name: [] for name in kernels}
    solutions = {name: [] for name in kernels}
    names = list(kernels)
    for i, prob in enumerate(problems):
        q = {key: (np.ascontiguousarray(np.array(v, dtype=np.float64))
                   if isinstance(v, np.ndarray) else v) for key, v in prob.items()}
        q["T"] = float(q["T"])
        for name in (names if i % 2 == 0 else names[::-1]):
            args = (plants[name], q["x0"], q["U0"], q["D"], *problem_records(q), options)
            if name not in solvers:
                solvers[name] = bind(solve_ocp, *args, label=f"arm ({name})")
                solvers[name](*args)
            res = {}

            def once(args=args, res=res, solve=solvers[name]):
                res["U"] = solve(*args)[0]

            times[name].append(_best(once, repeats))
            solutions[name].append(res["U"])
    out = {name: {"solve_median_ms": float(np.median(ts) * 1e3),
                  "solve_mean_ms": float(np.mean(ts) * 1e3), "problems": len(ts)}
           for name, ts in times.items()}
    a, b = solutions["hand_written"], solutions["generated"]
    out["max_solution_difference"] = float(max(np.abs(x - y).max() for x, y in zip(a, b)))
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for name in ("calls", "steps", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1")
    gen = generated_arm().kernels
    kernels = {"hand_written": arm.ARM_SPEC.kernels, "generated": gen}
    rates = kernel_rates(kernels, args.calls, args.repeats, args.seed)
    solves = solve_times(kernels, args.steps, args.repeats, args.seed)
    h, g = rates["hand_written"], rates["generated"]
    result = {
        "machine": platform.processor() or platform.machine(),
        "rhs_jac_per_s": {"hand_written": h["rhs_jac_per_s"], "generated": g["rhs_jac_per_s"],
                          "time_ratio": h["rhs_jac_per_s"] / g["rhs_jac_per_s"]},
        "rk4_steps_per_s": {"hand_written": h["steps_per_s"], "generated": g["steps_per_s"],
                            "time_ratio": h["steps_per_s"] / g["steps_per_s"]},
        "nmpc_solve_median_ms": {
            "hand_written": solves["hand_written"]["solve_median_ms"],
            "generated": solves["generated"]["solve_median_ms"],
            "time_ratio": (solves["generated"]["solve_median_ms"]
                           / solves["hand_written"]["solve_median_ms"]),
            "problems": solves["generated"]["problems"],
            "max_solution_difference": solves["max_solution_difference"]},
    }
    for key in ("rhs_jac_per_s", "rk4_steps_per_s", "nmpc_solve_median_ms"):
        r = result[key]
        unit = "ms" if key.endswith("ms") else "/s"
        print(f"{key:22s} hand-written {r['hand_written']:12.4g} {unit}   generated "
              f"{r['generated']:12.4g} {unit}   time ratio {r['time_ratio']:.3f}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()

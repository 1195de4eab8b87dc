"""Cost of one Gauss-Newton iteration's parts, inside compiled code.

    python benchmarks/gn_system.py [--reps 20000]

For each env, the problem of the 50th sample of a seeded NMPC + EKF episode is recorded;
compiled loops then evaluate, ``--reps`` times each: the stage-wise Gauss-Newton model the
solver evaluates at every iterate (cost, states, Euler Jacobians, stage curvatures, the
adjoint gradient: ``gauss_newton_stages``), the solver's step from it (the Riccati
recursion and rollout on all controls, with the Hessian scale the first direction of a
solve computes, and without), the condensed Gauss-Newton system (cost, gradient, Hessian
by forward sensitivities: what the solver formed before the Riccati recursion), the cost
alone, the horizon's ten Euler steps with Jacobians, and the tracked-output and penalty
kernels at the eleven stages. Times per evaluation [us], no Python in between. The last
line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
from numba import njit

import nmpc_gym
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.ocp_eval import (
    GNSystemWork,
    _gauss_newton_stages,
    _gauss_newton_system,
    _total_cost,
    gauss_newton_stages,
)
from nmpc_gym.agents.ocp_model import _euler_jac_into, ocp_plant
from nmpc_gym.agents.records import problem_records
from nmpc_gym.agents.solver import _gauss_newton_direction


@njit
def _loop_system(reps, plant, x0, U, D, model, ref, wts):
    N, nu = U.shape
    nx, ny = x0.shape[0], wts.q.shape[0]
    n = N * nu
    m = ny + nx + plant.n_penalty
    cw, ud, f = np.empty(plant.work_size), np.empty(nu), np.empty(nx)
    Fx, Fu, X = np.empty((nx, nx)), np.empty((nx, nu)), np.empty((N + 1, nx))
    A, B = np.empty((nx, nx)), np.empty((nx, nu))
    y, C = np.empty(ny), np.empty((ny, nx))
    rp, Jp = np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx))
    Sx, Jr, res, JU = np.empty((n, nx)), np.empty((m, nx)), np.empty(m), np.empty((n, nx))
    col, g, H = np.empty(nx), np.empty(n), np.empty((n, n))
    work = GNSystemWork(cw, ud, f, Fx, Fu, X, A, B, y, C, rp, Jp, Sx, Jr, res, JU, col)
    acc = 0.0
    for _ in range(reps):
        acc += _gauss_newton_system(plant, x0, U, D, model, ref, wts, work, g, H)
    return acc


@njit
def _loop_stages(reps, plant, x0, U, D, model, ref, wts):
    N, nu = U.shape
    nx, ny = x0.shape[0], wts.q.shape[0]
    cw, ud, f = np.empty(plant.work_size), np.empty(nu), np.empty(nx)
    Fx, Fu, X = np.empty((nx, nx)), np.empty((nx, nu)), np.empty((N + 1, nx))
    As, Bs = np.empty((N, nx, nx)), np.empty((N, nx, nu))
    Ws, vs = np.zeros((N + 1, nx, nx)), np.zeros((N + 1, nx))
    y, C = np.empty(ny), np.empty((ny, nx))
    rp, Jp = np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx))
    lam, tmp, G = np.empty(nx), np.empty(nx), np.empty((N, nu))
    acc = 0.0
    for _ in range(reps):
        acc += _gauss_newton_stages(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X,
                                    As, Bs, y, C, rp, Jp, Ws, vs, lam, tmp, G)
    return acc


@njit
def _loop_step(reps, plant, As, Bs, Ws, vs, G, U, Ur, r, scale):
    N, nx, nu = Bs.shape
    free = np.ones((N, nu), dtype=np.bool_)
    fidx, nf = np.empty((N, nu), dtype=np.int64), np.empty(N, dtype=np.int64)
    P, Pn, PA = np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nx))
    pv, pvn, BtP = np.empty(nx), np.empty(nx), np.empty((nu, nx))
    Quu, Qux, qu, z = np.empty((nu, nu)), np.empty((nu, nx)), np.empty(nu), np.empty(nu)
    Ks, ks = np.empty((N, nu, nx)), np.empty((N, nu))
    dx, dxn, Dir = np.empty(nx), np.empty(nx), np.zeros((N, nu))
    acc = 0.0
    for _ in range(reps):
        ok, predicted, mu, sc = _gauss_newton_direction(
            plant, As, Bs, Ws, vs, G, U, Ur, r, free, 1e-9, scale, fidx, nf, P, Pn, pv, pvn,
            PA, BtP, Quu, Qux, qu, z, Ks, ks, dx, dxn, Dir)
        acc += predicted
    return acc


@njit
def _loop_cost(reps, plant, x0, U, D, model, ref, wts):
    N, nu = U.shape
    nx, ny = x0.shape[0], wts.q.shape[0]
    cw, ud, f, X = np.empty(plant.work_size), np.empty(nu), np.empty(nx), np.empty((N + 1, nx))
    y, C = np.empty(ny), np.empty((ny, nx))
    rp, Jp, xw = np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx)), np.empty(nx)
    acc = 0.0
    for _ in range(reps):
        acc += _total_cost(plant, x0, U, D, model, ref, wts, cw, ud, f, X, y, C, rp, Jp, xw)
    return acc


@njit
def _loop_jacobians(reps, plant, x0, U, D, model):
    p, fk, fp, T = model.p, model.fk, model.fp, model.T
    N, nu = U.shape
    nx = x0.shape[0]
    cw, ud, f = np.empty(plant.work_size), np.empty(nu), np.empty(nx)
    Fx, Fu, out = np.empty((nx, nx)), np.empty((nx, nu)), np.empty(nx)
    A, B = np.empty((nx, nx)), np.empty((nx, nu))
    acc = 0.0
    for _ in range(reps):
        for i in range(N):
            _euler_jac_into(plant, x0, U[i], D[i], p, fk, fp, T, cw, ud, f, Fx, Fu, out, A, B)
            acc += out[0]
    return acc


@njit
def _loop_outputs(reps, plant, x0, p, q, pen, stages):
    nx, ny = x0.shape[0], q.shape[0]
    cw, y, C = np.empty(plant.work_size), np.empty(ny), np.empty((ny, nx))
    rp, Jp = np.empty(plant.n_penalty), np.empty((plant.n_penalty, nx))
    acc = 0.0
    for _ in range(reps):
        for _i in range(stages):
            plant.track(x0, p, cw, y, C)
            plant.penalty(x0, p, pen, cw, rp, Jp)
            acc += y[0] + rp[0]
    return acc


def _time(fn, reps, *args) -> float:
    fn(1, *args)  # compile
    t0 = time.perf_counter()
    fn(reps, *args)
    return (time.perf_counter() - t0) / reps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20000)
    args = ap.parse_args()
    out = {}
    print(f"{'env':26s} {'stages':>8s} {'step':>8s} {'step+sc':>8s} {'condensed':>9s} "
          f"{'cost':>8s} {'10 jac':>8s} {'outputs':>8s}  [us]")
    for env_id in nmpc_gym.ENV_IDS:
        env = gym.make(env_id)
        policy = NMPCPolicy.for_env(env)
        policy.record_problems = True
        obs, _ = env.reset(seed=0)
        for k in range(50):
            a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
            obs, *_ = env.step(a)
        d = policy.recorded[-1]
        plant = ocp_plant(d["plant"])
        prob = (plant, d["x0"], d["U0"], d["D"], *problem_records(d)[:3])
        N = d["U0"].shape[0]
        _, G, _, As, Bs, Ws, vs = gauss_newton_stages(*prob)
        model = (plant, As, Bs, Ws, vs, G, d["U0"], d["Ur"], d["r"])
        row = {
            "stages_us": _time(_loop_stages, args.reps, *prob),
            "step_us": _time(_loop_step, args.reps, *model, 1.0),
            "step_with_scale_us": _time(_loop_step, args.reps, *model, -1.0),
            "system_us": _time(_loop_system, args.reps, *prob),
            "cost_us": _time(_loop_cost, args.reps, *prob),
            "jacobians_us": _time(_loop_jacobians, args.reps, *prob[:5]),
            "outputs_us": _time(_loop_outputs, args.reps, plant, d["x0"], d["p"], d["q"],
                                d["pen"], N + 1),
            "nx": int(d["x0"].shape[0]), "nu": int(d["U0"].shape[1]), "N": int(N),
        }
        out[env_id] = row
        print(f"{env_id:26s} {row['stages_us']:8.2f} {row['step_us']:8.2f} "
              f"{row['step_with_scale_us']:8.2f} {row['system_us']:9.2f} {row['cost_us']:8.2f} "
              f"{row['jacobians_us']:8.2f} {row['outputs_us']:8.2f}")
    print(json.dumps({"benchmark": "gn_system", "reps": args.reps, "results": out}))


if __name__ == "__main__":
    main()

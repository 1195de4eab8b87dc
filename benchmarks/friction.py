"""Friction identification and compensation on ``nmpc_gym/Arm-v0``.

    python benchmarks/friction.py [--seeds 0 1 2] [--steps 400]

1. Closed loop (friction, disturbance and encoder noise on, the env's default friction):
   NMPC + EKF with the controller's friction model (a) the true friction parameters
   (``friction=DEFAULT``: the plant's law with the controller's smoothed switch,
   ``get_plant("arm").controller_friction()``), (b) the shipped neuro-fuzzy model
   (``friction=load_shipped_neuro_fuzzy_friction(eps)`` with the controller's smoothing
   velocity ``eps``), (c) the linear least-squares fit of eq. (17)-(18) to the same
   identification data, (d) none (``friction=None``). Metric: RMS joint tracking error
   after the first second, pooled over joints, steps and seeds.
2. Identification on held-out data: models identified from the experiment of
   ``nmpc_gym.identification`` (seed 0) are compared with the simulation's true friction
   on a second experiment (seed 1000) whose velocity levels lie between the training
   levels: RMSE of ``model(v_true) - h_true`` per joint, relative to the joint's peak
   true friction on that data. Done for the default friction (eq. 17 form, Gaussian
   Stribeck curve) and for one outside that form (exponential Stribeck curve,
   ``stribeck_exponent = 1``), where the linear fit (which assumes ``delta = 2``) cannot be
   exact.

Checks (PASS/FAIL): (b) within 10 % of (a); (b) at most 80 % of (d); held-out NF error
< 2 % of the peak and no worse than linear on the eq. (17) form; NF better than linear on
the other form. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import gymnasium as gym
import numpy as np

import nmpc_gym
from nmpc_gym.agents.nmpc import NMPCPolicy
from nmpc_gym.identification import DEFAULT_LEVELS, ExperimentSettings, run_experiment
from nmpc_gym.models.friction_files import load_shipped_neuro_fuzzy_friction
from nmpc_gym.models.friction_fit import fit_linear_friction
from nmpc_gym.plants.arm.model import default_arm_friction
from nmpc_gym.plants.spec import DEFAULT, get_plant


def closed_loop_rms(friction, seeds, steps: int) -> float:
    """Pooled RMS tracking error [rad] after 1 s of NMPC with ``friction``."""
    errs = []
    for seed in seeds:
        env = gym.make("nmpc_gym/Arm-v0")
        policy = NMPCPolicy.for_env(env, friction=friction)
        obs, _ = env.reset(seed=seed)
        start = True
        skip = int(round(1.0 / env.unwrapped.dt))
        for k in range(steps):
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            start = False
            obs, _, term, trunc, info = env.step(action)
            if k + 1 > skip:
                errs.append(info["tracking_error"])
            if term or trunc:
                break
        env.close()
    e = np.asarray(errs)
    return float(np.sqrt(np.mean(e * e)))


def _evaluate(model, data) -> list[float]:
    """Per joint: RMSE of the friction model against the truth, relative to the peak."""
    out = []
    for j in range(2):
        tv, tf = data.joint_data(j, truth=True)
        V = np.zeros((tv.size, 2))
        V[:, j] = tv
        h = np.array([model.torque(v)[j] for v in V])
        out.append(float(np.sqrt(np.mean((h - tf) ** 2)) / np.max(np.abs(tf))))
    return out


def identification(stribeck_exponent: float, nf_exported=None) -> dict:
    """Held-out relative RMSE of the NF model and the linear fit (module docstring)."""
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction, train_neuro_fuzzy

    plant = dataclasses.replace(default_arm_friction(), stribeck_exponent=stribeck_exponent)
    train_data = run_experiment(ExperimentSettings(friction=plant), seed=0)
    lv = np.array(DEFAULT_LEVELS)
    held = tuple(float(x) for x in np.sqrt(lv[:-1] * lv[1:]))
    test_data = run_experiment(ExperimentSettings(friction=plant, velocities=held), seed=1000)
    tr, va = train_data.split(0.2, seed=0)
    if nf_exported is None:  # same recipe as train/friction.py (its defaults)
        model = NeuroFuzzyFriction.from_data(*tr.per_joint(), n_rules=4, tanh_velocity=0.01)
        train_neuro_fuzzy(model, tr.per_joint(), va.per_joint())
        nf_exported = model.export()
    fit = fit_linear_friction(*tr.per_joint())
    return {
        "stribeck_exponent": stribeck_exponent,
        "nf": _evaluate(nf_exported, test_data),
        "linear": _evaluate(fit.params, test_data),
        "linear_fit": fit,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args()
    t0 = time.perf_counter()

    ident_17 = identification(2.0, load_shipped_neuro_fuzzy_friction())
    ident_other = identification(1.0)
    linear = dataclasses.replace(
        ident_17["linear_fit"].params,
        smoothing_velocity=get_plant("arm").controller_friction().smoothing_velocity,
    )
    variants = {
        "(a) true params": DEFAULT,
        "(b) neuro-fuzzy": load_shipped_neuro_fuzzy_friction(
            get_plant("arm").controller_friction().smoothing_velocity),
        "(c) linear LS fit": linear,
        "(d) no friction model": None,
    }
    closed_loop_rms(DEFAULT, args.seeds[:1], 60)  # compile outside the comparison
    rms = {name: closed_loop_rms(fr, args.seeds, args.steps) for name, fr in variants.items()}

    a, b, d = rms["(a) true params"], rms["(b) neuro-fuzzy"], rms["(d) no friction model"]
    print(f"closed loop, Arm-v0 (friction, disturbance, noise), seeds {args.seeds}, "
          f"{args.steps} steps, RMS tracking error after 1 s")
    print(f"{'variant':26s} {'RMS [mrad]':>11s} {'vs (a)':>8s}")
    for name, value in rms.items():
        print(f"{name:26s} {1e3 * value:11.4f} {value / a:8.3f}")
    print()
    print("held-out identification: RMSE vs truth / peak friction, per joint")
    print(f"{'friction law':28s} {'NF j1':>7s} {'NF j2':>7s} {'lin j1':>7s} {'lin j2':>7s}")
    for label, res in (("eq. (17) form (delta=2)", ident_17),
                       ("outside (delta=1)", ident_other)):
        nf, li = res["nf"], res["linear"]
        print(f"{label:28s} {100 * nf[0]:6.2f}% {100 * nf[1]:6.2f}% "
              f"{100 * li[0]:6.2f}% {100 * li[1]:6.2f}%")
    print()
    checks = {
        "nf_within_10pct_of_true": b <= 1.10 * a,
        "nf_clearly_below_no_friction": b <= 0.80 * d,
        "nf_heldout_below_2pct_eq17": max(ident_17["nf"]) < 0.02,
        "nf_no_worse_than_linear_eq17": all(
            n <= li for n, li in zip(ident_17["nf"], ident_17["linear"])
        ),
        "nf_beats_linear_outside_eq17": all(
            n < li for n, li in zip(ident_other["nf"], ident_other["linear"])
        ),
    }
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'}: {name}")
    summary = {
        "benchmark": "friction",
        "seeds": args.seeds,
        "steps": args.steps,
        "rms_tracking_error_rad": {k: round(v, 7) for k, v in rms.items()},
        "heldout_relative_rmse": {
            "eq17": {"nf": ident_17["nf"], "linear": ident_17["linear"]},
            "delta1": {"nf": ident_other["nf"], "linear": ident_other["linear"]},
        },
        "checks": checks,
        "all_pass": all(checks.values()),
        "seconds": round(time.perf_counter() - t0, 1),
        "package_version": nmpc_gym.__version__,
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()

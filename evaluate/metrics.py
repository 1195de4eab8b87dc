"""Per-episode metrics and aggregates with bootstrap confidence intervals.

Episode metrics (:func:`episode_metrics`), from the samples after each step:

- ``return``: the sum of the env's rewards;
- ``rms_error`` / ``max_error`` / ``final_error``: Euclidean norm of
  ``info["tracking_error"]`` (in the unit of the plant's tracked outputs,
  ``plant_spec.tracked_units[0]``: rad for the arm, m for the crane's load and the robot),
  RMS, maximum and last value over the episode; ``rms_error_components`` per tracked
  output;
- ``effort_rms``: RMS of each physical input; ``action_rms``: RMS of the normalised
  action (all inputs, the env's effort term);
- ``constraints``: violations of the plant's limits, each with ``steps`` (count),
  ``duration_s`` (steps times dt) and ``max_excess``:

  * ``input_saturation``: steps with some requested action component at or beyond the
    input bound (``|a| >= 0.999``, i.e. the physical input saturated); ``max_excess`` is
    the largest ``|a| - 1`` the policy requested (the env clips it);
  * ``state``: the state constraint of the plant's description (``PlantSpec.constraint``
    names it, ``PlantSpec.constraint_excess`` gives the per-step excess, > 0 violated)
    -- arm: a joint speed above 7 rad/s (the NMPC's penalty limit; the env terminates at
    8 rad/s), excess in rad/s; crane: the pushing-rope margin
    ``(L1^2 + L2^2) / l^2 >= 0.98`` (the NMPC's penalty limit; the rope pushes at 1),
    excess dimensionless; robot: a position error above 0.5 m (half the
    ``reference_lost`` distance), excess in m. A plant without one has ``name: None``
    and no violations;

- ``terminated`` / ``termination``: whether and why the episode ended early;
- ``solver`` (policies with ``last_stats``, i.e. NMPC): solve-time ``p50``, ``p99``,
  ``max`` and ``mean`` [s], ``deadline_misses`` (solves longer than the sample time
  ``dt``), ``failed`` solves, and a histogram over :data:`SOLVE_TIME_BINS`.

Aggregates (:func:`aggregate`): mean and interquartile mean (IQM, the mean of the middle
50 % of the scores, as in rliable) with 95 % percentile confidence intervals from a
stratified bootstrap (:func:`stratified_bootstrap_ci`): episodes are resampled with
replacement within each stratum (a training seed of an RL agent; one stratum for a
deterministic controller) and the statistic is taken over the pooled resample, as
rliable's ``StratifiedBootstrap`` does across tasks.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "SOLVE_TIME_BINS",
    "aggregate",
    "episode_metrics",
    "iqm",
    "stratified_bootstrap_ci",
]

#: Log-spaced solve-time histogram edges [s] (1 us .. 10 s, 10 bins per decade).
SOLVE_TIME_BINS = np.logspace(-6, 1, 71)
SATURATION_THRESHOLD = 0.999

def state_excess(spec: Any, params: Any, states: np.ndarray, errors: np.ndarray
                 ) -> np.ndarray:
    """Per-step excess over the plant's state constraint (<= 0: satisfied; zeros for a
    plant without one), from its description ``spec`` and the true ``params``."""
    states = np.atleast_2d(np.asarray(states, dtype=np.float64))
    if spec.constraint_excess is None:
        return np.zeros(states.shape[0])
    errors = np.atleast_2d(np.asarray(errors, dtype=np.float64))
    excess = np.asarray(spec.constraint_excess(params, states, errors), dtype=np.float64)
    if excess.shape != (states.shape[0],):
        raise ValueError(f"the {spec.name} plant's constraint_excess returned shape "
                         f"{excess.shape} for {states.shape[0]} steps")
    return excess


def _violation(excess: np.ndarray, dt: float) -> dict[str, float | int]:
    bad = excess > 0
    return {
        "steps": int(np.count_nonzero(bad)),
        "duration_s": float(np.count_nonzero(bad) * dt),
        "max_excess": float(np.max(excess[bad])) if bad.any() else 0.0,
    }


def episode_metrics(
    *,
    spec: Any,
    dt: float,
    params: Any,
    rewards: np.ndarray,
    actions: np.ndarray,
    inputs: np.ndarray,
    states: np.ndarray,
    tracking_errors: np.ndarray,
    terminated: bool,
    truncated: bool,
    termination: str | None,
    solve_times: np.ndarray | None = None,
    solver_failed: int = 0,
) -> dict[str, Any]:
    """The metrics of one episode from its per-step arrays (one row per step, after it).

    :param spec: the plant's description (``env.unwrapped.plant_spec``): the names of the
        tracked outputs and inputs, and the state constraint.
    :param params: the plant's true params (``env.unwrapped.params``), for the constraint.
    :param actions: the actions the policy requested, before the env's clipping.
    :param inputs: the physical inputs applied (``info["input"]``).
    :param states: true plant states after each step (``info["state"]``).
    :param tracking_errors: ``info["tracking_error"]`` after each step.
    :param solve_times: per-step solve times [s] of an optimising policy, or ``None``.
    """
    e = np.atleast_2d(np.asarray(tracking_errors, dtype=np.float64))
    norm = np.linalg.norm(e, axis=1)
    a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    u = np.atleast_2d(np.asarray(inputs, dtype=np.float64))
    steps = int(e.shape[0])
    sat_excess = np.max(np.abs(a), axis=1) - SATURATION_THRESHOLD
    sat = _violation(sat_excess, dt)
    sat["max_excess"] = float(max(np.max(np.abs(a)) - 1.0, 0.0))
    cname, cunit, cdesc = spec.constraint if spec.constraint_excess is not None else ("",) * 3
    state = _violation(state_excess(spec, params, states, e), dt)
    record: dict[str, Any] = {
        "steps": steps,
        "sim_time_s": steps * dt,
        "return": float(np.sum(rewards)),
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "termination": termination,
        "rms_error": float(np.sqrt(np.mean(norm**2))),
        "max_error": float(np.max(norm)),
        "final_error": float(norm[-1]),
        "rms_error_components": {n: float(v) for n, v in
                                 zip(spec.tracked_names, np.sqrt(np.mean(e**2, axis=0)))},
        "effort_rms": {n: float(v) for n, v in
                       zip(spec.input_names, np.sqrt(np.mean(u**2, axis=0)))},
        "action_rms": float(np.sqrt(np.mean(a**2))),
        "constraints": {
            "input_saturation": sat,
            "state": {"name": cname if cname else None, "unit": cunit, "limit": cdesc, **state},
        },
        "solver": None,
    }
    if solve_times is not None and len(solve_times):
        t = np.asarray(solve_times, dtype=np.float64)
        hist, _ = np.histogram(np.clip(t, SOLVE_TIME_BINS[0], SOLVE_TIME_BINS[-1]),
                               SOLVE_TIME_BINS)
        record["solver"] = {
            "p50": float(np.percentile(t, 50)),
            "p99": float(np.percentile(t, 99)),
            "max": float(np.max(t)),
            "mean": float(np.mean(t)),
            "deadline_s": float(dt),
            "deadline_misses": int(np.count_nonzero(t > dt)),
            "failed": int(solver_failed),
            "histogram": [int(c) for c in hist],
        }
    return record


# ---------------------------------------------------------------------------- aggregates
def iqm(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed on each side)."""
    return stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25, axis=axis)


def _mean(scores: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(scores, axis=axis)


STATISTICS: dict[str, Callable[..., np.ndarray]] = {"mean": _mean, "iqm": iqm}


def stratified_bootstrap_ci(
    strata: Sequence[np.ndarray],
    statistic: Callable[..., np.ndarray],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Point estimate and percentile confidence interval of ``statistic``.

    Each stratum's scores are resampled with replacement (same size), the resamples are
    pooled and ``statistic`` taken over the pool (``statistic(array, axis=-1)``).

    :returns: (estimate on the data, lower, upper).
    """
    groups = [np.asarray(s, dtype=np.float64).ravel() for s in strata if len(s)]
    if not groups:
        return (float("nan"),) * 3
    pooled = np.concatenate(groups)
    point = float(statistic(pooled[None, :], axis=-1)[0])
    if pooled.size == 1 or np.all(pooled == pooled[0]):
        return point, point, point
    rng = np.random.default_rng(seed)
    parts = [g[rng.integers(0, g.size, size=(reps, g.size))] for g in groups]
    values = statistic(np.concatenate(parts, axis=1), axis=-1)
    lo, hi = np.percentile(values, [50 * (1 - confidence), 100 - 50 * (1 - confidence)])
    return point, float(lo), float(hi)


def _by_stratum(records: Sequence[Mapping[str, Any]], key: Callable[[Mapping], float]
                ) -> list[np.ndarray]:
    groups: dict[Any, list[float]] = {}
    for r in records:
        groups.setdefault(r.get("train_seed"), []).append(float(key(r)))
    return [np.asarray(v) for _, v in sorted(groups.items(), key=lambda kv: str(kv[0]))]


def aggregate(records: Sequence[Mapping[str, Any]], reps: int = 2000,
              seed: int = 0) -> dict[str, Any]:
    """Aggregates over the episodes of one env, scenario and agent.

    ``<metric>_mean``/``_iqm`` with ``_ci`` ([low, high], 95 %) for ``tracking_rmse``
    (``rms_error``) and ``return``; plain means for the rest; termination counts and
    reasons; NMPC solve-time statistics over all steps (from the merged histograms and the
    per-episode extremes)."""
    if not records:
        raise ValueError("no records to aggregate")
    out: dict[str, Any] = {"episodes": len(records)}
    for name, key in (("tracking_rmse", lambda r: r["rms_error"]),
                      ("return", lambda r: r["return"])):
        strata = _by_stratum(records, key)
        for stat_name, fn in STATISTICS.items():
            est, lo, hi = stratified_bootstrap_ci(strata, fn, reps=reps, seed=seed)
            out[f"{name}_{stat_name}"] = est
            out[f"{name}_{stat_name}_ci"] = [lo, hi]
    out["max_error"] = float(max(r["max_error"] for r in records))
    out["action_rms_mean"] = float(np.mean([r["action_rms"] for r in records]))
    names = list(records[0]["effort_rms"])
    out["effort_rms_mean"] = {n: float(np.mean([r["effort_rms"][n] for r in records]))
                              for n in names}
    reasons: dict[str, int] = {}
    for r in records:
        if r["terminated"]:
            reasons[str(r["termination"])] = reasons.get(str(r["termination"]), 0) + 1
    out["terminations"] = sum(reasons.values())
    out["termination_reasons"] = reasons
    out["steps_mean"] = float(np.mean([r["steps"] for r in records]))
    for cname in ("input_saturation", "state"):
        cs = [r["constraints"][cname] for r in records]
        out[f"{cname}_steps_mean"] = float(np.mean([c["steps"] for c in cs]))
        out[f"{cname}_duration_s_mean"] = float(np.mean([c["duration_s"] for c in cs]))
        out[f"{cname}_max_excess"] = float(max(c["max_excess"] for c in cs))
        out[f"{cname}_episodes"] = int(sum(c["steps"] > 0 for c in cs))
    out["train_seeds"] = sorted({r.get("train_seed") for r in records
                                 if r.get("train_seed") is not None})
    solvers = [r["solver"] for r in records if r.get("solver")]
    if solvers:
        hist = np.sum([s["histogram"] for s in solvers], axis=0)
        cdf = np.cumsum(hist) / max(hist.sum(), 1)
        edges = SOLVE_TIME_BINS[1:]
        out["solver"] = {
            "steps": int(hist.sum()),
            "p50_hist_upper": float(edges[np.searchsorted(cdf, 0.5)]),
            "p99_hist_upper": float(edges[min(np.searchsorted(cdf, 0.99), len(edges) - 1)]),
            "p50_mean": float(np.mean([s["p50"] for s in solvers])),
            "p99_max": float(max(s["p99"] for s in solvers)),
            "max": float(max(s["max"] for s in solvers)),
            "mean": float(np.mean([s["mean"] for s in solvers])),
            "deadline_s": solvers[0]["deadline_s"],
            "deadline_misses": int(sum(s["deadline_misses"] for s in solvers)),
            "failed": int(sum(s["failed"] for s in solvers)),
            "histogram": [int(c) for c in hist],
        }
    else:
        out["solver"] = None
    return out

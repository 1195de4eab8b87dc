"""Per-episode metrics, and aggregates over training seeds and episodes with rliable.

Episode metrics (:func:`episode_metrics`), from the samples of ``dt`` after each step
(with ``control_steps > 1`` an env step holds several:
:func:`nmpc_gym.evaluation.episodes.run_episode`
passes every sample, so a policy is measured on the same time grid whatever its control
period):

- ``return``: the sum of the env's rewards over the samples (a step that holds its
  action for n samples and reports their mean reward counts n times), so it does not
  depend on ``control_steps``;
- ``cost_mean``: the mean of ``info["cost"]`` per sample (the uncapped quadratic
  tracking and effort cost, whatever the reward), ``None`` when the env has none;
- ``rms_error`` / ``max_error`` / ``final_error``: Euclidean norm of
  ``info["tracking_error"]`` (in the unit of the plant's tracked outputs,
  ``plant_spec.tracked.units[0]``: rad for the arm, m for the crane's load and the robot),
  RMS, maximum and last value over the episode's samples; ``rms_error_components`` per
  tracked output;
- ``effort_rms``: RMS of each physical input; ``action_rms``: RMS of the normalised
  action the policy requested (all inputs; a residual agent's residual);
- ``constraints``: violations of the plant's limits, each with ``steps`` (samples),
  ``duration_s`` (samples times dt) and ``max_excess``:

  * ``input_saturation``: samples with some physical input at or beyond its bound
    (normalised input ``|2 (u - u_low) / (u_high - u_low) - 1| >= 0.999``; for a plain
    action that is ``|a| >= 0.999``); ``max_excess`` is the largest ``|a| - 1`` the
    policy requested (the env clips it);
  * ``state``: the state constraint of the plant's description (``PlantSpec.report``
    names it, its ``excess`` gives the per-sample excess, > 0 violated)
    -- arm: a joint speed above 7 rad/s (the NMPC's penalty limit; the env terminates at
    8 rad/s), excess in rad/s; crane: the pushing-rope margin
    ``(L1^2 + L2^2) / l^2 >= 0.98`` (the NMPC's penalty limit; the rope pushes at 1),
    excess dimensionless; robot: a position error above 0.5 m (half the
    ``reference_lost`` distance), excess in m. A plant without one has ``name: None``
    and no violations;

- ``terminated`` / ``termination``: whether and why the episode ended early;
- ``solver`` (policies with ``last_stats``, i.e. NMPC): solve-time ``p50``, ``p99``,
  ``max`` and ``mean`` [s], ``deadline_misses`` (solves longer than the control period),
  ``failed`` solves, and a histogram over :data:`SOLVE_TIME_BINS`.

Aggregates (:func:`aggregate`), per env, scenario and agent, with rliable
(Agarwal et al., "Deep RL at the edge of the statistical precipice", NeurIPS 2021): the
per-episode values form a matrix of training seeds x episodes (:func:`score_matrix`;
one row for a policy that is not learned; episode ``i`` has the same env seed in every
row). The point estimates are rliable's ``metrics.aggregate_iqm`` (interquartile mean:
the 25 % trimmed mean of all the matrix's values, ``scipy.stats.trim_mean(x, 0.25)`` of
the flattened matrix) and ``metrics.aggregate_mean``; the 95 % confidence intervals
are rliable's ``library.get_interval_estimates(..., task_bootstrap=True)`` percentile
intervals (:func:`interval_estimates`): its ``StratifiedBootstrap`` resamples the
episodes (columns, the "tasks") with replacement and, within each, the training seeds
(rows, the "runs"), so the interval covers both sources of variation; with one row it is
the ordinary bootstrap over episodes. Inside the bootstrap the statistics are computed by
:func:`_bootstrap_statistics`, the same trimmed mean written with one sort (rliable's
``aggregate_iqm`` goes through scipy's array-API wrapper, about 1 ms a call); a test
checks both give the same values. rliable draws its resamples from numpy's global
generator, so :func:`interval_estimates` seeds it (and restores it afterwards).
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
    "interval_estimates",
    "iqm",
    "normalised_score",
    "score_matrix",
]

#: Log-spaced solve-time histogram edges [s] (1 us .. 10 s, 10 bins per decade).
SOLVE_TIME_BINS = np.logspace(-6, 1, 71)
SATURATION_THRESHOLD = 0.999

def state_excess(spec: Any, params: Any, states: np.ndarray, errors: np.ndarray
                 ) -> np.ndarray:
    """Per-step excess over the plant's state constraint (<= 0: satisfied; zeros for a
    plant without one), from its description ``spec`` and the true ``params``."""
    states = np.atleast_2d(np.asarray(states, dtype=np.float64))
    if not spec.report.has_constraint:
        return np.zeros(states.shape[0])
    errors = np.atleast_2d(np.asarray(errors, dtype=np.float64))
    excess = np.asarray(spec.report.excess(params, states, errors), dtype=np.float64)
    if excess.shape != (states.shape[0],):
        raise ValueError(f"the {spec.name} plant's report.excess returned shape "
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
    input_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    costs: np.ndarray | None = None,
    deadline: float | None = None,
) -> dict[str, Any]:
    """The metrics of one episode from its per-step arrays (one row per step, after it).

    :param spec: the plant's description (``env.unwrapped.plant_spec``): the names of the
        tracked outputs and inputs, and the state constraint.
    :param params: the plant's true params (``env.unwrapped.params``), for the constraint.
    One row per sample of ``dt`` for every per-sample array (``rewards``: one value per
    env step, the sample rewards of the step summed).

    :param actions: the actions the policy requested, before the env's clipping (one row
        per sample: a held action repeats).
    :param inputs: the physical inputs applied (``info["input"]``).
    :param states: true plant states after each sample (``info["state"]``).
    :param tracking_errors: ``info["tracking_error"]`` after each sample.
    :param solve_times: per-step solve times [s] of an optimising policy, or ``None``.
    :param input_bounds: ``(u_low, u_high)``: input saturation from the physical inputs
        (default: from the requested actions, the same for plain actions).
    :param costs: ``info["cost"]`` per sample, or ``None``.
    :param deadline: the solve-time deadline [s] (the control period; default ``dt``).
    """
    e = np.atleast_2d(np.asarray(tracking_errors, dtype=np.float64))
    norm = np.linalg.norm(e, axis=1)
    a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    u = np.atleast_2d(np.asarray(inputs, dtype=np.float64))
    steps = int(e.shape[0])
    if input_bounds is not None:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in input_bounds)
        applied = 2.0 * (u - lo) / (hi - lo) - 1.0
        sat_excess = np.max(np.abs(applied), axis=1) - SATURATION_THRESHOLD
    else:
        sat_excess = np.max(np.abs(a), axis=1) - SATURATION_THRESHOLD
    sat = _violation(sat_excess, dt)
    sat["max_excess"] = float(max(np.max(np.abs(a)) - 1.0, 0.0))
    cname, cunit, cdesc = spec.report.name, spec.report.unit, spec.report.description
    state = _violation(state_excess(spec, params, states, e), dt)
    record: dict[str, Any] = {
        "steps": steps,
        "sim_time_s": steps * dt,
        "return": float(np.sum(rewards)),
        "cost_mean": None if costs is None or not len(costs) else float(np.mean(costs)),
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
            "deadline_s": float(deadline if deadline is not None else dt),
            "deadline_misses": int(np.count_nonzero(t > (deadline if deadline is not None
                                                         else dt))),
            "failed": int(solver_failed),
            "histogram": [int(c) for c in hist],
        }
    return record


# ---------------------------------------------------------------------------- aggregates
def iqm(scores: np.ndarray, axis: int | None = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed on each side)."""
    return stats.trim_mean(np.asarray(scores, dtype=np.float64), 0.25, axis=axis)


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)


def score_matrix(records: Sequence[Mapping[str, Any]],
                 key: str | Callable[[Mapping[str, Any]], Any] = "rms_error"
                 ) -> tuple[np.ndarray, list[Any], list[int]]:
    """The matrix of one metric over training seeds (rows, sorted; one row ``None`` for a
    policy that is not learned) and episodes (columns, by episode seed): ``(matrix,
    training seeds, episode seeds)``. Only the episodes that every training seed has are
    kept (the matrix is rectangular, as rliable needs); a missing value is NaN."""
    get = (lambda r: r[key]) if isinstance(key, str) else key
    rows: dict[Any, dict[int, float]] = {}
    for r in records:
        rows.setdefault(r.get("train_seed"), {})[int(r["seed"])] = _float(get(r))
    seeds = sorted(rows, key=lambda s: (s is not None, s if s is not None else 0))
    common = sorted(set.intersection(*(set(v) for v in rows.values()))) if rows else []
    matrix = np.array([[rows[s][e] for e in common] for s in seeds], dtype=np.float64)
    return matrix.reshape(len(seeds), len(common)), seeds, common


def _bootstrap_statistics(x: np.ndarray) -> np.ndarray:
    """IQM and mean of each metric of ``x`` (runs x tasks x metrics): the same values as
    rliable's ``aggregate_iqm`` / ``aggregate_mean`` per metric, with one sort."""
    flat = np.sort(x.reshape(-1, x.shape[-1]), axis=0)
    n = flat.shape[0]
    cut = int(0.25 * n)
    trimmed = flat[cut:n - cut].mean(axis=0)
    return np.stack([trimmed, flat.mean(axis=0)], axis=1).ravel()


def _rliable() -> tuple[Any, Any]:
    """rliable's ``library`` and ``metrics`` modules, or an ``ImportError`` saying what to
    install (rliable 1.2 needs ``arch`` < 8, whose releases before 8 fail to import with
    pandas >= 3)."""
    try:
        from rliable import library, metrics
    except ImportError as exc:
        raise ImportError(f"the aggregates need rliable: pip install 'nmpc_gym[report]' "
                          f"({exc})") from None
    except TypeError as exc:  # arch 7 with pandas 3: deprecate_kwarg() changed
        raise ImportError(f"rliable could not be imported ({exc}): its arch < 8 needs "
                          "pandas < 3: pip install 'pandas<3'") from None
    return library, metrics


def interval_estimates(matrices: Sequence[np.ndarray], reps: int = 2000, seed: int = 0,
                       confidence: float = 0.95) -> list[dict[str, Any]]:
    """Per matrix (training seeds x episodes, all of one shape): IQM and mean with their
    ``confidence`` percentile intervals, from rliable (module docstring), in one call:
    the matrices are stacked along a third axis, so every replicate resamples the same
    episodes for all of them (rliable's ``StratifiedBootstrap`` draws the training seeds
    within each episode independently for each matrix, as for any stratum).

    :returns: per matrix ``{"iqm", "iqm_ci": [lo, hi], "mean", "mean_ci": [lo, hi]}``.
    """
    library, metrics = _rliable()
    mats = [np.asarray(m, dtype=np.float64) for m in matrices]
    if not mats or mats[0].size == 0:
        nan = float("nan")
        return [{"iqm": nan, "iqm_ci": [nan, nan], "mean": nan, "mean_ci": [nan, nan]}
                for _ in mats]
    stacked = np.stack(mats, axis=-1)  # runs x tasks x metrics
    state = np.random.get_state()
    np.random.seed(seed)  # rliable resamples with np.random's global generator
    try:
        _, intervals = library.get_interval_estimates(
            {"scores": stacked}, _bootstrap_statistics, method="percentile",
            task_bootstrap=True, reps=reps, confidence_interval_size=confidence)
    finally:
        np.random.set_state(state)
    ci = np.asarray(intervals["scores"], dtype=np.float64).reshape(2, len(mats), 2)
    out = []
    for i, m in enumerate(mats):
        out.append({"iqm": float(metrics.aggregate_iqm(m)),
                    "iqm_ci": [float(ci[0, i, 0]), float(ci[1, i, 0])],
                    "mean": float(metrics.aggregate_mean(m)),
                    "mean_ci": [float(ci[0, i, 1]), float(ci[1, i, 1])]})
    return out


def normalised_score(rmse: Any, rmse_zero: Any, rmse_nmpc: Any) -> float | None:
    """``log(rmse_zero / rmse) / log(rmse_zero / rmse_nmpc)``: 0 for the zero policy's
    error, 1 for NMPC+EKF's, above 1 for a lower error than NMPC+EKF's, below 0 for a
    higher one than doing nothing; on a log scale, since the errors span decades. ``None``
    when a value is missing, not positive or not finite, or when the zero policy and
    NMPC+EKF have the same error (no scale)."""
    try:
        vals = [float(v) for v in (rmse, rmse_zero, rmse_nmpc)]
    except (TypeError, ValueError):
        return None
    if not all(np.isfinite(v) and v > 0 for v in vals):
        return None
    r, z, n = vals
    den = np.log(z / n)
    if den == 0:
        return None
    return float(np.log(z / r) / den)


def aggregate(records: Sequence[Mapping[str, Any]], reps: int = 2000,
              seed: int = 0) -> dict[str, Any]:
    """Aggregates over the episodes of one env, scenario and agent.

    ``tracking_rmse_iqm`` / ``_mean`` (of ``rms_error``) and ``return_iqm`` / ``_mean``,
    each with ``_ci`` ([low, high], 95 %), over the training seeds x episodes matrix
    (:func:`interval_estimates`); ``training_seeds`` (``[]`` for a policy that is not
    learned) and ``episodes_per_seed`` (the matrix's columns); plain means for the rest;
    termination counts and reasons; NMPC solve-time statistics over all steps (from the
    merged histograms and the per-episode extremes)."""
    if not records:
        raise ValueError("no records to aggregate")
    out: dict[str, Any] = {"episodes": len(records)}
    rmse, seeds, cols = score_matrix(records, "rms_error")
    ret, _, _ = score_matrix(records, "return")
    for name, est in zip(("tracking_rmse", "return"),
                         interval_estimates([rmse, ret], reps=reps, seed=seed)):
        for stat_name in ("mean", "iqm"):
            out[f"{name}_{stat_name}"] = est[stat_name]
            out[f"{name}_{stat_name}_ci"] = est[f"{stat_name}_ci"]
    out["training_seeds"] = [s for s in seeds if s is not None]
    out["episodes_per_seed"] = len(cols)
    out["max_error"] = float(max(_float(r["max_error"]) for r in records))
    out["action_rms_mean"] = float(np.mean([_float(r["action_rms"]) for r in records]))
    names = list(records[0]["effort_rms"])
    out["effort_rms_mean"] = {n: float(np.mean([_float(r["effort_rms"][n]) for r in records]))
                              for n in names}
    costs = [r.get("cost_mean") for r in records]
    out["cost_mean"] = (float(np.mean([_float(c) for c in costs]))
                        if all(c is not None for c in costs) else None)
    reasons: dict[str, int] = {}
    for r in records:
        if r["terminated"]:
            reasons[str(r["termination"])] = reasons.get(str(r["termination"]), 0) + 1
    out["terminations"] = sum(reasons.values())
    out["completed"] = len(records) - out["terminations"]
    out["termination_reasons"] = reasons
    out["steps_mean"] = float(np.mean([r["steps"] for r in records]))
    out["control_steps"] = sorted({int(r.get("control_steps", 1)) for r in records})
    for cname in ("input_saturation", "state"):
        cs = [r["constraints"][cname] for r in records]
        out[f"{cname}_steps_mean"] = float(np.mean([c["steps"] for c in cs]))
        out[f"{cname}_duration_s_mean"] = float(np.mean([c["duration_s"] for c in cs]))
        out[f"{cname}_max_excess"] = float(max(c["max_excess"] for c in cs))
        out[f"{cname}_episodes"] = int(sum(c["steps"] > 0 for c in cs))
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

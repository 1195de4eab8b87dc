"""The board's figures of the mixes (learned parts inside and on top of the NMPC):

- **data efficiency** (:func:`plot_data_efficiency`): per env, each agent's tracking RMSE
  on the ``unmodelled`` scenario against the env steps of data or interaction its learned
  part used (:func:`data_steps`: an RL agent's training steps, ``nmpc-learned``'s
  collection, ``nmpc-residual``'s training, ``nmpc-tuned``'s search, ``nmpc-distilled``'s
  DAgger data; the plain NMPC variants use none and sit at the left edge);
- **compute** (:func:`plot_compute`): per env, tracking RMSE on the ``default`` scenario
  against the policy's compute per step (:func:`compute_per_step`: the median wall time of
  ``predict()`` over one episode, one env, on this machine).

Both read the board's entries (IQM and 95 % CI over the board's seeds) and are drawn by
:mod:`nmpc_gym.evaluation.board_figures` where the board has the scenarios they need.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.agents.policy_specs import LEARNED_MODEL_KINDS
from nmpc_gym.evaluation.report import figure_class

__all__ = ["compute_per_step", "data_steps", "plot_compute", "plot_data_efficiency"]

#: x position of "no data" on the log axis of the data-efficiency figure.
_NO_DATA = 1e2


def _config_steps(config: Mapping[str, Any]) -> float | None:
    for key in ("env_steps", "num_timesteps_done", "n_timesteps"):
        value = config.get(key)
        if isinstance(value, (int, float)) and value > 0:
            return float(value)
    return None


def data_steps(agent: str, env_id: str, zoo: str | Path | None = None) -> float | None:
    """Env steps of data or interaction the learned part of ``agent`` used on ``env_id``
    (mean over its training seeds), 0 for a policy that learned nothing, None where it is
    not known (then it is left out of the figure)."""
    from nmpc_gym.evaluation.policies import agent_runs, parse_policy_spec

    spec = parse_policy_spec(agent)
    if spec.kind in LEARNED_MODEL_KINDS:
        from nmpc_gym.agents.learned_friction import load_learned

        try:
            return float(load_learned(env_id, "unmodelled", zoo, kind=spec.kind)[1]
                         ["env_steps"])
        except (FileNotFoundError, ValueError, KeyError):
            return None
    if spec.kind == "nmpc-tuned":
        from nmpc_gym.agents.tuned import load_tuned

        try:
            return float(load_tuned(env_id, zoo)["steps_used"])
        except (FileNotFoundError, ValueError, KeyError):
            return None
    if spec.is_rl or spec.kind in ("nmpc-residual", "nmpc-distilled"):
        try:
            runs = agent_runs(spec, env_id, zoo)
        except (FileNotFoundError, ValueError, RuntimeError):
            return None
        steps = [s for s in (_config_steps(r.config) for r in runs) if s is not None]
        return float(np.mean(steps)) if steps else None
    if spec.kind.startswith("nmpc") or spec.kind == "baseline":
        return 0.0
    return None


def compute_per_step(env_id: str, policy: str, seed: int = 0, max_steps: int | None = 300,
                     zoo: str | Path | None = None) -> float | None:
    """Median wall time [s] of one ``predict()`` call over one episode (default scenario,
    ``seed``, at most ``max_steps`` samples, one env, after one warm-up episode's first
    sample); None where the policy cannot be built."""
    from nmpc_gym.evaluation.episodes import make_env
    from nmpc_gym.evaluation.policies import agent_runs, build_policy, parse_policy_spec

    spec = parse_policy_spec(policy)
    run = None
    try:
        if spec.is_rl:
            runs = agent_runs(spec, env_id, zoo)
            if not runs:
                return None
            run = runs[0]
        env = make_env(env_id, "default", max_steps,
                       None if run is None else dict(run.env_kwargs))
        pol, _ = build_policy(spec, env, env_id, run, zoo)
    except (FileNotFoundError, ValueError, RuntimeError):
        return None
    try:
        obs, _ = env.reset(seed=seed)
        pol.predict(obs, episode_start=np.array([True]))  # first-use work out of the timing
        obs, _ = env.reset(seed=seed)
        times, start, done = [], True, False
        while not done:
            t0 = time.perf_counter()
            action, _ = pol.predict(obs, episode_start=np.array([start]))
            times.append(time.perf_counter() - t0)
            start = False
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        return float(np.median(times))
    finally:
        env.close()


def _panels(n: int):
    fig = figure_class()(figsize=(4.6 * max(n, 1), 4.2), layout="constrained")
    return fig, fig.subplots(1, max(n, 1), squeeze=False)[0]


#: The labels' font size and their offset from the point [pt].
_LABEL_SIZE = "x-small"
_LABEL_OFFSET = (4.0, 3.0)


def _scatter(ax, points: Sequence[tuple[str, float, Mapping[str, Any]]], colors
             ) -> list[tuple[str, float, float]]:
    """Each point with its 95 % CI; returns ``(agent, x, y)`` of each for its label."""
    out = []
    for (agent, x, e), color in zip(points, colors):
        v = e["tracking_rmse"]
        lo, hi = e["tracking_rmse_ci"]
        ax.errorbar([x], [v], yerr=[[v - lo], [hi - v]], fmt="o", color=color, capsize=3,
                    label=agent)
        out.append((agent, x, v))
    return out


def _label_offsets(boxes: Sequence[tuple[float, float, float]], height: float,
                   top: float = math.inf) -> list[float]:
    """Vertical shifts that keep labels apart: ``boxes`` are each label's ``(left, right,
    bottom)`` in points at its default place, ``height`` a label's height; a label that
    overlaps one placed below it (their horizontal extents meet and their bottoms are
    less than ``height`` apart) moves up just above it, the lowest labels first. Where
    that would take a label above ``top`` (the axes' upper edge), they are placed
    downwards instead: each at most at ``top - height``, below the ones placed above it,
    the highest first."""
    up = _stack(boxes, height, +1.0, math.inf)
    if all(b[2] + s + height <= top for b, s in zip(boxes, up)):
        return up
    return _stack(boxes, height, -1.0, top - height)


def _stack(boxes: Sequence[tuple[float, float, float]], height: float, direction: float,
           limit: float) -> list[float]:
    """:func:`_label_offsets`' placement in one ``direction`` (+1 up from the lowest, -1
    down from the highest), each bottom at most ``limit``."""
    order = sorted(range(len(boxes)), key=lambda i: (direction * boxes[i][2], boxes[i][0]))
    placed: list[tuple[float, float, float]] = []
    shift = [0.0] * len(boxes)
    for i in order:
        left, right, bottom = boxes[i]
        bottom = min(bottom, limit)
        moved = True
        while moved:
            moved = False
            for pl, pr, pb in placed:
                if left < pr and pl < right and pb - height < bottom < pb + height:
                    bottom = pb + direction * height
                    moved = True
        shift[i] = bottom - boxes[i][2]
        placed.append((left, right, bottom))
    return shift


def _label(ax, labels: Sequence[tuple[str, float, float]]) -> None:
    """The agents' names beside their points (after the figure's layout is done): right
    of the point, or left of it where the name would leave the axes; moved up where they
    would overlap (down, where that would leave the axes at the top), with a thin line to
    the point when moved."""
    if not labels:
        return
    from matplotlib.font_manager import FontProperties

    size = FontProperties(size=_LABEL_SIZE).get_size_in_points()
    to_pt = 72.0 / ax.figure.dpi
    width = 0.62 * size  # a character's mean width [pt], generous
    height = 1.25 * size
    right_edge = ax.bbox.x1 * to_pt
    boxes, sides = [], []
    for agent, x, y in labels:
        px, py = ax.transData.transform((x, y)) * to_pt
        w = width * len(agent)
        left_side = px + _LABEL_OFFSET[0] + w > right_edge
        left = px - _LABEL_OFFSET[0] - w if left_side else px + _LABEL_OFFSET[0]
        boxes.append((left, left + w, py + _LABEL_OFFSET[1]))
        sides.append(left_side)
    top_edge = ax.bbox.y1 * to_pt
    for (agent, x, y), up, left_side in zip(labels, _label_offsets(boxes, height, top_edge),
                                            sides):
        # from the label's corner next to the point (lower for a label moved up, upper
        # for one moved down): the line passes beside the labels between
        corner = (1.0 if left_side else 0.0, 0.0 if up > 0 else 1.0)
        arrow = dict(arrowprops=dict(arrowstyle="-", lw=0.4, color="0.5", relpos=corner,
                                     shrinkA=0, shrinkB=2)) if up != 0 else {}
        dx = -_LABEL_OFFSET[0] if left_side else _LABEL_OFFSET[0]
        text = ax.annotate(agent, (x, y), textcoords="offset points",
                           xytext=(dx, _LABEL_OFFSET[1] + up), fontsize=_LABEL_SIZE,
                           va="bottom", ha="right" if left_side else "left", **arrow)
        text.set_in_layout(False)  # the layout was made for the points: keep it


def _colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    return [cmap(i % 20) for i in range(n)]


def _plot(entries: Sequence[Mapping[str, Any]], env_ids: Sequence[str], scenario: str,
          x_of: Mapping[tuple[str, str], float | None], x_map, xlabel: str, title: str):
    """RMSE IQM (95 % CI) of ``scenario`` against ``x_map(x_of[(env, agent)])`` (agents
    without an x left out), log-log, one panel per env."""
    fig, axes = _panels(len(env_ids))
    labels = []
    for ax, env_id in zip(axes, env_ids):
        pts = []
        for e in entries:
            if e["env"] != env_id or e["scenario"] != scenario or e["tracking_rmse"] is None:
                continue
            x = x_of.get((env_id, e["agent"]))
            if x is None or e["agent"] in ("random", "zero"):
                continue
            pts.append((e["agent"], x_map(x), e))
        labels.append(_scatter(ax, pts, _colors(len(pts))))
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        unit = next((e["error_unit"] for e in entries if e["env"] == env_id), "")
        ax.set_ylabel(f"tracking RMSE IQM, {scenario} [{unit}]")
        ax.set_title(env_id.split("/")[-1])
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.draw_without_rendering()  # the layout, so that the labels are placed in it
    for ax, found in zip(axes, labels):
        ax.set_autoscale_on(False)  # the labels do not move the axes
        _label(ax, found)
    return fig, axes


def plot_data_efficiency(entries: Sequence[Mapping[str, Any]], env_ids: Sequence[str],
                         steps: Mapping[tuple[str, str], float | None]):
    """RMSE IQM (95 % CI) on the ``unmodelled`` scenario against the env steps of data
    (``steps[(env, agent)]``; 0 is drawn at the left edge as "none"), one panel per env."""
    fig, axes = _plot(entries, env_ids, "unmodelled", steps,
                      lambda s: s if s > 0 else _NO_DATA,
                      "env steps of data / interaction (left edge: none)",
                      "Data efficiency on the unmodelled scenario (IQM, 95 % CI)")
    for ax in axes:
        ax.axvline(_NO_DATA * 2, color="0.8", lw=0.8)
    return fig


def plot_compute(entries: Sequence[Mapping[str, Any]], env_ids: Sequence[str],
                 compute: Mapping[tuple[str, str], float | None]):
    """RMSE IQM (95 % CI) on the ``default`` scenario against compute per step
    (``compute[(env, agent)]`` [s]), one panel per env."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fig, axes = _plot(entries, env_ids, "default", compute, lambda c: 1e3 * c,
                      "compute per step [ms] (median predict(), one env)",
                      "Tracking error against compute per step (IQM, 95 % CI)")
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    for ax in axes:  # a range of less than a decade: plain numbers at 1, 2 and 5
        ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_minor_locator(LogLocator(base=10, subs=tuple(range(2, 10))))
        ax.xaxis.set_major_formatter(plain)
        ax.xaxis.set_minor_formatter(NullFormatter())
    return fig

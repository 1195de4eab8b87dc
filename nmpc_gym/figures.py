"""Figure helpers shared by the plants' episode figures and the evaluation's reports.

Every episode figure (a plant's ``plot`` declaration, and :func:`plot_tracking`, the one
any plant gets) takes the same arrays, so an evaluation of any policy (classical, NMPC
or RL) can reuse them:

- ``time`` (n,): sample times [s];
- ``states`` (n, nx): the true plant states at ``time``;
- ``references`` (n, n_ref): the reference rows at ``time``, columns ``reference_columns``
  (``env.unwrapped.reference_columns``);
- ``inputs`` (m, nu) with m = n or n - 1: the physical inputs, input k held over
  ``[time[k], time[k + 1])``;
- ``tracking_error`` (n, n_tracked): ``info["tracking_error"]`` at ``time`` (tracked
  output minus its reference);

then ``reference_columns``, ``title=""`` and ``params=None`` (the model params of derived
curves, e.g. the crane's feedforward torques). They return a
:class:`matplotlib.figure.Figure` made without pyplot (no GUI, no global state, nothing
to close); :func:`save_figure` writes it. matplotlib is imported when a figure is drawn
(``pip install 'nmpc_gym[report]'``).

This module sits below the plants and the programs: it imports numpy only (and
matplotlib when drawing).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["COLORS", "check_arrays", "column", "figure_class", "new_figure", "plot_tracking",
           "save_figure", "steps"]

#: The line colours of the figures' curves, one per joint / input.
COLORS = ("C0", "C1", "C2")


def figure_class() -> type:
    """matplotlib's ``Figure``, or an ``ImportError`` naming the extra to install."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise ImportError(
            "the figures need matplotlib: pip install 'nmpc_gym[report]'"
        ) from None
    return Figure


def column(reference_columns: Sequence[str], name: str) -> int:
    """Index of a reference column, with a clear error when it is missing."""
    try:
        return list(reference_columns).index(name)
    except ValueError:
        raise ValueError(
            f"reference has no column {name!r} (columns: {tuple(reference_columns)})"
        ) from None


def check_arrays(
    time: np.ndarray, states: np.ndarray, references: np.ndarray, inputs: np.ndarray,
    tracking_error: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The arrays as float arrays, with their lengths checked against ``time``."""
    t = np.asarray(time, dtype=np.float64)
    x = np.atleast_2d(np.asarray(states, dtype=np.float64))
    r = np.atleast_2d(np.asarray(references, dtype=np.float64))
    u = np.atleast_2d(np.asarray(inputs, dtype=np.float64))
    e = np.atleast_2d(np.asarray(tracking_error, dtype=np.float64))
    n = t.shape[0]
    for name, a in (("states", x), ("references", r), ("tracking_error", e)):
        if a.shape[0] != n:
            raise ValueError(f"{name} has {a.shape[0]} rows for {n} times")
    if u.shape[0] not in (n, n - 1):
        raise ValueError(f"inputs has {u.shape[0]} rows for {n} times (need {n} or {n - 1})")
    return t, x, r, u, e


def steps(ax: Axes, t: np.ndarray, u: np.ndarray, **kwargs) -> None:
    """Draw a held (zero-order-hold) input."""
    ax.plot(t[: u.shape[0]], u, drawstyle="steps-post", **kwargs)


def new_figure(nrows: int, ncols: int, size: tuple[float, float], title: str) -> Figure:
    """A constrained-layout figure of ``nrows`` x ``ncols`` axes, ``size`` in inches, with
    the title ``title`` (none if empty)."""
    fig = figure_class()(figsize=size, layout="constrained")
    if title:
        fig.suptitle(title)
    fig.subplots(nrows, ncols)
    return fig


def plot_tracking(
    time: np.ndarray,
    states: np.ndarray,
    references: np.ndarray,
    inputs: np.ndarray,
    tracking_error: np.ndarray,
    reference_columns: Sequence[str],
    title: str = "",
    params: Any = None,
    *,
    spec: Any,
) -> Figure:
    """Any plant, from its description ``spec`` (a ``PlantSpec``): one column per
    tracked output and input; rows: the tracked output (reference plus tracking error)
    against its reference, the tracking error, and the held input."""
    t, x, r, u, e = check_arrays(time, states, references, inputs, tracking_error)
    nt, nu = spec.n_tracked, spec.nu
    if e.shape[1] != nt or u.shape[1] != nu:
        raise ValueError(f"the {spec.name} plant has {nt} tracked outputs and {nu} inputs; "
                         f"got tracking_error with {e.shape[1]} and inputs with {u.shape[1]} "
                         "columns")
    cols = [column(reference_columns, name) for name in spec.tracked_names]
    ncols = max(nt, nu, 1)
    fig = new_figure(3, ncols, (4.0 * ncols + 1.0, 7.5), title)
    axes = np.asarray(fig.axes).reshape(3, ncols)
    for j, (name, unit) in enumerate(zip(spec.tracked.names, spec.tracked.units)):
        c = COLORS[j % len(COLORS)]
        ax = axes[0, j]
        ax.plot(t, r[:, cols[j]] + e[:, j], color=c, label=name)
        ax.plot(t, r[:, cols[j]], "k--", lw=1.0, label=f"{name} (reference)")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"tracked output {name}")
        ax.legend(loc="best", fontsize="small")
        ax = axes[1, j]
        ax.plot(t, e[:, j], color=c)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"{name} error [{unit}]")
    for j, (name, unit) in enumerate(zip(spec.inputs.names, spec.inputs.units)):
        ax = axes[2, j]
        steps(ax, t, u[:, j], color=COLORS[j % len(COLORS)], label=name)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"input {name}")
        ax.set_xlabel("time [s]")
    for i in range(3):
        used = nt if i < 2 else nu
        for j in range(ncols):
            ax = axes[i, j]
            if j >= used:
                ax.set_axis_off()
                continue
            ax.grid(True, alpha=0.3)
            ax.set_xlim(t[0], t[-1])
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as an image (format from the suffix) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path

"""Paper-style figures of one tracking episode, drawn from plain arrays.

Every ``plot_*`` function takes the same arrays, so an evaluation of any policy (classical,
NMPC or RL) can reuse them:

- ``time`` (n,): sample times [s];
- ``states`` (n, nx): the true plant states at ``time``;
- ``references`` (n, n_ref): the reference rows at ``time``, columns ``reference_columns``
  (``env.unwrapped.reference_columns``);
- ``inputs`` (m, nu) with m = n or n - 1: the physical inputs, input k held over
  ``[time[k], time[k + 1])``;
- ``tracking_error`` (n, n_tracked): ``info["tracking_error"]`` at ``time`` (tracked
  output minus its reference).

The paper's plants have their own figures (:func:`plot_arm`, :func:`plot_crane`,
:func:`plot_mobile_robot`, registered by plant name in :data:`PLANT_PLOTS`); any other
plant gets :func:`plot_tracking`, drawn from its plant description: each tracked output
against its reference, the tracking error and each input over time.
:func:`plot_episode` picks the figure for a plant.

They return a :class:`matplotlib.figure.Figure` made without pyplot (no GUI, no global
state, nothing to close); :func:`save_figure` writes it. matplotlib is imported when a
figure is drawn (``pip install 'nmpc_gym[report]'``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["PLANT_PLOTS", "plot_arm", "plot_crane", "plot_episode", "plot_mobile_robot",
           "plot_tracking", "save_figure"]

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


def _column(reference_columns: Sequence[str], name: str) -> int:
    """Index of a reference column, with a clear error when it is missing."""
    try:
        return list(reference_columns).index(name)
    except ValueError:
        raise ValueError(
            f"reference has no column {name!r} (columns: {tuple(reference_columns)})"
        ) from None


def _check(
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


def _steps(ax: Axes, t: np.ndarray, u: np.ndarray, **kwargs) -> None:
    """Draw a held (zero-order-hold) input."""
    ax.plot(t[: u.shape[0]], u, drawstyle="steps-post", **kwargs)


def _new_figure(nrows: int, ncols: int, size: tuple[float, float], title: str) -> Figure:
    fig = figure_class()(figsize=size, layout="constrained")
    if title:
        fig.suptitle(title)
    fig.subplots(nrows, ncols)
    return fig


def plot_arm(
    time: np.ndarray,
    states: np.ndarray,
    references: np.ndarray,
    inputs: np.ndarray,
    tracking_error: np.ndarray,
    reference_columns: Sequence[str],
    title: str = "",
    params: Any = None,
) -> Figure:
    """Robot arm (cf. Fig. 1): joint angles vs reference, joint errors and torques
    (``params`` is not used; the figures share one signature)."""
    t, x, r, u, e = _check(time, states, references, inputs, tracking_error)
    fig = _new_figure(3, 2, (10.0, 7.5), title)
    axes = np.asarray(fig.axes).reshape(3, 2)
    for j in range(2):
        c = COLORS[j]
        ax = axes[0, j]
        ax.plot(t, x[:, j], color=c, label=f"$q_{j + 1}$")
        ax.plot(t, r[:, _column(reference_columns, f"q{j + 1}")], "k--", lw=1.0,
                label=f"$q_{{{j + 1},d}}$ (reference)")
        ax.set_ylabel(f"$q_{j + 1}$ [rad]")
        ax.set_title(f"joint {j + 1}")
        ax.legend(loc="best", fontsize="small")
        ax = axes[1, j]
        ax.plot(t, 1e3 * e[:, j], color=c)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"$q_{j + 1} - q_{{{j + 1},d}}$ [mrad]")
        ax = axes[2, j]
        _steps(ax, t, u[:, j], color=c, label=rf"$\tau_{j + 1}$")
        ax.set_ylabel(rf"$\tau_{j + 1}$ [N$\cdot$m]")
        ax.set_xlabel("time [s]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    return fig


def plot_crane(
    time: np.ndarray,
    states: np.ndarray,
    references: np.ndarray,
    inputs: np.ndarray,
    tracking_error: np.ndarray,
    reference_columns: Sequence[str],
    title: str = "",
    params: Any = None,
) -> Figure:
    """Cable crane (cf. Fig. 3): rope lengths vs planned, load path in the (x, z) plane vs
    the planned straight line, winch torques vs the flatness feedforward, load error.

    The feedforward torques are computed from the planned reference rows with ``params``
    (:func:`nmpc_gym.plants.crane.model.crane_feedforward`; default: the nominal
    :class:`~nmpc_gym.plants.crane.model.CraneParams`, the controllers' model)."""
    from nmpc_gym.plants.crane.model import CraneParams, crane_feedforward

    t, x, r, u, e = _check(time, states, references, inputs, tracking_error)
    u_ff = crane_feedforward(CraneParams() if params is None else params, r,
                             tuple(reference_columns))
    ix, iz = _column(reference_columns, "x"), _column(reference_columns, "z")
    fig = _new_figure(2, 2, (10.0, 7.5), title)
    ax_l, ax_p, ax_u, ax_e = fig.axes

    for j in range(3):
        name = f"L{j + 1}"
        ax_l.plot(t, x[:, j], color=COLORS[j], label=f"$L_{j + 1}$")
        ax_l.plot(t, r[:, _column(reference_columns, name)], "--", color=COLORS[j], lw=1.0,
                  alpha=0.8, label=f"$L_{{{j + 1},d}}$ (planned)")
    ax_l.set_xlabel("time [s]")
    ax_l.set_ylabel("rope length [m]")
    ax_l.set_title("rope lengths")
    ax_l.legend(loc="best", fontsize="small", ncol=2)

    load = r[:, [ix, iz]] + e
    ax_p.plot(r[:, ix], r[:, iz], "k--", lw=1.0, label="planned")
    ax_p.plot(load[:, 0], load[:, 1], color="C0", label="load")
    ax_p.plot(r[0, ix], r[0, iz], "ko", ms=5, label="start")
    ax_p.plot(r[-1, ix], r[-1, iz], "kx", ms=7, label="reference at the end")
    ax_p.set_xlabel("$x$ [m]")
    ax_p.set_ylabel("$z$ [m]")
    ax_p.set_title("load path")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.legend(loc="best", fontsize="small")

    for j in range(2):
        _steps(ax_u, t, 1e3 * u[:, j], color=COLORS[j], label=f"$u_{j + 1}$")
        ax_u.plot(t, 1e3 * u_ff[:, j], "--", color=COLORS[j],
                  lw=1.0, alpha=0.8, label=f"$u_{{{j + 1},ff}}$ (flatness)")
    ax_u.set_xlabel("time [s]")
    ax_u.set_ylabel(r"winch torque [mN$\cdot$m]")
    ax_u.set_title("winch torques")
    ax_u.legend(loc="best", fontsize="small", ncol=2)

    ax_e.plot(t, 1e3 * np.linalg.norm(e, axis=1), color="k", label=r"$\|e\|$")
    ax_e.plot(t, 1e3 * e[:, 0], color="C0", lw=1.0, label="$e_x$")
    ax_e.plot(t, 1e3 * e[:, 1], color="C1", lw=1.0, label="$e_z$")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_xlabel("time [s]")
    ax_e.set_ylabel("load position error [mm]")
    ax_e.set_title("tracking error")
    ax_e.legend(loc="best", fontsize="small")

    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    for ax in (ax_l, ax_u, ax_e):
        ax.set_xlim(t[0], t[-1])
    return fig


def plot_mobile_robot(
    time: np.ndarray,
    states: np.ndarray,
    references: np.ndarray,
    inputs: np.ndarray,
    tracking_error: np.ndarray,
    reference_columns: Sequence[str],
    title: str = "",
    params: Any = None,
) -> Figure:
    """Mobile robot (cf. Fig. 4): path vs reference path, tracking error, v and omega
    (``params`` is not used)."""
    t, x, r, u, e = _check(time, states, references, inputs, tracking_error)
    ix, iy = _column(reference_columns, "x"), _column(reference_columns, "y")
    fig = _new_figure(2, 2, (10.0, 7.5), title)
    ax_p, ax_e, ax_v, ax_w = fig.axes

    ax_p.plot(r[:, ix], r[:, iy], "k--", lw=1.0, label="reference robot")
    ax_p.plot(x[:, 0], x[:, 1], color="C0", label="robot")
    ax_p.plot(x[0, 0], x[0, 1], "o", color="C0", ms=5, label="start")
    ax_p.plot(x[-1, 0], x[-1, 1], "x", color="C0", ms=7, label="end")
    ax_p.plot(r[-1, ix], r[-1, iy], "kx", ms=7)
    ax_p.set_xlabel("$x$ [m]")
    ax_p.set_ylabel("$y$ [m]")
    ax_p.set_title("path")
    ax_p.set_aspect("equal", adjustable="datalim")
    ax_p.legend(loc="best", fontsize="small")

    ax_e.plot(t, np.linalg.norm(e, axis=1), color="k", label=r"$\|e\|$")
    ax_e.plot(t, e[:, 0], color="C0", lw=1.0, label="$x - x_r$")
    ax_e.plot(t, e[:, 1], color="C1", lw=1.0, label="$y - y_r$")
    ax_e.axhline(0.0, color="k", lw=0.5)
    ax_e.set_xlabel("time [s]")
    ax_e.set_ylabel("position error [m]")
    ax_e.set_title("tracking error")
    ax_e.legend(loc="best", fontsize="small")

    for ax, j, name, label, unit in (
        (ax_v, 0, "v", "v", "m/s"), (ax_w, 1, "omega", r"\omega", "rad/s"),
    ):
        _steps(ax, t, u[:, j], color=COLORS[j], label=f"${label}$ (command)")
        ax.plot(t, r[:, _column(reference_columns, name)], "k--", lw=1.0,
                label=f"${label}_r$ (reference)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"${label}$ [{unit}]")
        ax.set_title("speed" if j == 0 else "turn rate")
        ax.legend(loc="best", fontsize="small")

    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    for ax in (ax_e, ax_v, ax_w):
        ax.set_xlim(t[0], t[-1])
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
    t, x, r, u, e = _check(time, states, references, inputs, tracking_error)
    nt, nu = spec.n_tracked, spec.nu
    if e.shape[1] != nt or u.shape[1] != nu:
        raise ValueError(f"the {spec.name} plant has {nt} tracked outputs and {nu} inputs; "
                         f"got tracking_error with {e.shape[1]} and inputs with {u.shape[1]} "
                         "columns")
    cols = [_column(reference_columns, name) for name in spec.tracked_names]
    ncols = max(nt, nu, 1)
    fig = _new_figure(3, ncols, (4.0 * ncols + 1.0, 7.5), title)
    axes = np.asarray(fig.axes).reshape(3, ncols)
    for j, (name, unit) in enumerate(zip(spec.tracked_names, spec.tracked_units)):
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
    for j, (name, unit) in enumerate(zip(spec.input_names, spec.input_units)):
        ax = axes[2, j]
        _steps(ax, t, u[:, j], color=COLORS[j % len(COLORS)], label=name)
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


#: The paper's figures by plant name (a plant without an entry gets :func:`plot_tracking`).
PLANT_PLOTS: dict[str, Callable[..., Figure]] = {
    "arm": plot_arm,
    "crane": plot_crane,
    "mobile_robot": plot_mobile_robot,
}


def plot_episode(
    spec: Any,
    time: np.ndarray,
    states: np.ndarray,
    references: np.ndarray,
    inputs: np.ndarray,
    tracking_error: np.ndarray,
    reference_columns: Sequence[str],
    title: str = "",
    params: Any = None,
) -> Figure:
    """The figure of one episode of the plant ``spec`` (a ``PlantSpec``): its entry of
    :data:`PLANT_PLOTS`, else :func:`plot_tracking`. ``params``: the model params of
    derived curves (the crane's feedforward torques; default the nominal ones)."""
    fn = PLANT_PLOTS.get(spec.name)
    args = (time, states, references, inputs, tracking_error, reference_columns, title, params)
    if fn is None:
        return plot_tracking(*args, spec=spec)
    return fn(*args)


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as an image (format from the suffix) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path

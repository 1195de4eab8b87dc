"""The mobile robot's episode figure (its ``plot`` declaration; the arrays of
:mod:`nmpc_gym.figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.figures import COLORS, check_arrays, column, new_figure, steps

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_mobile_robot"]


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
    t, x, r, u, e = check_arrays(time, states, references, inputs, tracking_error)
    ix, iy = column(reference_columns, "x"), column(reference_columns, "y")
    fig = new_figure(2, 2, (10.0, 7.5), title)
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
        steps(ax, t, u[:, j], color=COLORS[j], label=f"${label}$ (command)")
        ax.plot(t, r[:, column(reference_columns, name)], "k--", lw=1.0,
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

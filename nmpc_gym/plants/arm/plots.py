"""The robot arm's episode figure (its ``plot`` declaration; the arrays of
:mod:`nmpc_gym.figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.figures import COLORS, check_arrays, column, new_figure, steps

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_arm"]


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
    t, x, r, u, e = check_arrays(time, states, references, inputs, tracking_error)
    fig = new_figure(3, 2, (10.0, 7.5), title)
    axes = np.asarray(fig.axes).reshape(3, 2)
    for j in range(2):
        c = COLORS[j]
        ax = axes[0, j]
        ax.plot(t, x[:, j], color=c, label=f"$q_{j + 1}$")
        ax.plot(t, r[:, column(reference_columns, f"q{j + 1}")], "k--", lw=1.0,
                label=f"$q_{{{j + 1},d}}$ (reference)")
        ax.set_ylabel(f"$q_{j + 1}$ [rad]")
        ax.set_title(f"joint {j + 1}")
        ax.legend(loc="best", fontsize="small")
        ax = axes[1, j]
        ax.plot(t, 1e3 * e[:, j], color=c)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel(f"$q_{j + 1} - q_{{{j + 1},d}}$ [mrad]")
        ax = axes[2, j]
        steps(ax, t, u[:, j], color=c, label=rf"$\tau_{j + 1}$")
        ax.set_ylabel(rf"$\tau_{j + 1}$ [N$\cdot$m]")
        ax.set_xlabel("time [s]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    return fig

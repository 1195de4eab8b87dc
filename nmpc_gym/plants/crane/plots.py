"""The cable crane's episode figure (its ``plot`` declaration; the arrays of
:mod:`nmpc_gym.figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.figures import COLORS, check_arrays, column, new_figure, steps

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_crane"]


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
    (:func:`nmpc_gym.plants.crane.feedforward.crane_feedforward`; default: the nominal
    :class:`~nmpc_gym.plants.crane.model.CraneParams`, the controllers' model)."""
    from nmpc_gym.plants.crane.feedforward import crane_feedforward
    from nmpc_gym.plants.crane.params import CraneParams

    t, x, r, u, e = check_arrays(time, states, references, inputs, tracking_error)
    u_ff = crane_feedforward(CraneParams() if params is None else params, r,
                             tuple(reference_columns))
    ix, iz = column(reference_columns, "x"), column(reference_columns, "z")
    fig = new_figure(2, 2, (10.0, 7.5), title)
    ax_l, ax_p, ax_u, ax_e = fig.axes

    for j in range(3):
        name = f"L{j + 1}"
        ax_l.plot(t, x[:, j], color=COLORS[j], label=f"$L_{j + 1}$")
        ax_l.plot(t, r[:, column(reference_columns, name)], "--", color=COLORS[j], lw=1.0,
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
        steps(ax_u, t, 1e3 * u[:, j], color=COLORS[j], label=f"$u_{j + 1}$")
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

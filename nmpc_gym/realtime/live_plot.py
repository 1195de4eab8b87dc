"""The logger's live plot: control inputs, states and measured outputs of the last seconds.

:func:`display_available` says whether a window can be opened here (the logger skips the
plot and says why otherwise); :class:`LivePlot` draws the signals with any matplotlib
backend.
"""

from __future__ import annotations

import os
import sys
from collections import deque
from typing import Any

import numpy as np

__all__ = ["LivePlot", "display_available"]


def display_available() -> tuple[bool, str]:
    """Whether a live matplotlib window can be opened here, and if not, why."""
    try:
        import matplotlib
    except ImportError:
        return False, "matplotlib is not installed"
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        return False, "no display (DISPLAY / WAYLAND_DISPLAY unset)"
    backend = str(matplotlib.get_backend()).lower()
    if backend in ("agg", "pdf", "ps", "svg", "cairo", "template") or "inline" in backend:
        return False, f"matplotlib backend {backend!r} is not interactive"
    return True, ""


class LivePlot:
    """The control inputs, states and measured outputs of the last ``window`` seconds.

    Feed it messages with :meth:`update`; :meth:`draw` redraws (cheap enough for a few
    times a second). Works with any matplotlib backend (``Agg`` for tests).

    Parameters
    ----------
    env_id : str
        The env (its plant description gives the signal names).
    window : float
        Seconds of simulated time shown.
    """

    def __init__(self, env_id: str, window: float = 5.0):
        import gymnasium as gym

        try:
            import matplotlib.pyplot as plt
        except ImportError:
            raise ImportError(
                "the live plot needs matplotlib: pip install 'nmpc_gym[report]'"
            ) from None

        env = gym.make(env_id)
        base = env.unwrapped
        spec = base.plant_spec
        self.dt = float(base.dt)
        self.ny = int(spec.ny)
        self.nx = int(spec.nx)
        self.nu = int(spec.nu)
        self.window = float(window)
        self._state_names = list(spec.state_names)
        self._input_names = list(spec.input_names)
        self._output_names = list(spec.output_names)
        env.close()
        n = int(np.ceil(self.window / self.dt)) + 1
        self._u: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self._x: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self._y: deque[tuple[float, list[float]]] = deque(maxlen=n)
        self.fig, self.axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
        titles = ("control input u", "state x", "measured output y")
        for ax, title in zip(self.axes, titles):
            ax.set_title(title, fontsize=9)
            ax.grid(True, alpha=0.3)
        self.axes[-1].set_xlabel("simulated time [s]")
        self.fig.suptitle(f"{env_id} (real time)")
        self._lines: list[list[Any]] = [[], [], []]
        self._plt = plt

    def update(self, message: dict[str, Any]) -> bool:
        """Take one (checked) message; only ``step`` and ``measurement`` are drawn.

        Returns
        -------
        bool
            Whether it was stored for drawing: not when it is of another kind or its
            signals do not have the env's lengths (a malformed message must not break
            the plot, whose arrays need one length per signal).
        """
        kind = message.get("kind")
        if kind == "step":
            u, x = message["input"], message["state"]
            if len(u) != self.nu or len(x) != self.nx:
                return False
            t = (message["seq"] + 1) * self.dt
            self._u.append((t, u))
            self._x.append((t, x))
            return True
        if kind == "measurement":
            y = message["obs"][: self.ny]
            if len(y) != self.ny:
                return False
            self._y.append((message["sim_time"], y))
            return True
        return False

    def draw(self) -> None:
        """Redraw with the data received so far."""
        for i, (ax, data) in enumerate(zip(self.axes, (self._u, self._x, self._y))):
            if not data:
                continue
            t = np.fromiter((d[0] for d in data), dtype=np.float64, count=len(data))
            v = np.asarray([d[1] for d in data], dtype=np.float64)
            lines = self._lines[i]
            if len(lines) != v.shape[1]:
                for line in lines:
                    line.remove()
                labels = (self._input_names, self._state_names, self._output_names)[i]
                lines[:] = [ax.plot([], [], lw=1, label=labels[j] if j < len(labels) else None)[0]
                            for j in range(v.shape[1])]
                ax.legend(loc="upper left", fontsize=7, ncol=min(6, v.shape[1]))
            for j, line in enumerate(lines):
                line.set_data(t, v[:, j])
            ax.relim()
            ax.autoscale_view()
        self.fig.canvas.draw_idle()
        self.fig.canvas.flush_events()

    def close(self) -> None:
        """Close the figure."""
        self._plt.close(self.fig)

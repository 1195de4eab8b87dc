"""Paper-style figures of one tracking episode, drawn from plain arrays (the evaluation's
entry to the figures).

A plant declares its own figure (``plot=`` of
:func:`~nmpc_gym.plants.registry.register_plant`; the paper's plants in
``nmpc_gym/plants/<name>/plots.py``: the arm's, crane's and robot's figures of the
paper); any other plant gets :func:`plot_tracking`, drawn from its plant description:
each tracked output against its reference, the tracking error and each input over time.
:func:`plot_episode` picks the figure for a plant. The arrays every figure takes, and
the helpers they share, are in :mod:`nmpc_gym.figures`.

They return a :class:`matplotlib.figure.Figure` made without pyplot (no GUI, no global
state, nothing to close); :func:`save_figure` writes it. matplotlib is imported when a
figure is drawn (``pip install 'nmpc_gym[report]'``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.figures import figure_class, plot_tracking, save_figure
from nmpc_gym.plants.registry import plant_info

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["figure_class", "plant_plot", "plot_episode", "plot_tracking", "save_figure"]


def plant_plot(spec: Any) -> Callable[..., Figure] | None:
    """The figure the plant ``spec`` (a registered ``PlantSpec`` or name) declares, or
    ``None`` (an unregistered spec, or a plant without one)."""
    try:
        return plant_info(spec).plot
    except ValueError:  # not a registered plant: the generic figure
        return None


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
    """The figure of one episode of the plant ``spec`` (a ``PlantSpec``): the figure it
    declares, else :func:`plot_tracking`. ``params``: the model params of derived curves
    (the crane's feedforward torques; default the nominal ones)."""
    fn = plant_plot(spec)
    args = (time, states, references, inputs, tracking_error, reference_columns, title, params)
    if fn is None:
        return plot_tracking(*args, spec=spec)
    return fn(*args)

"""One frame of the crane, drawn from plain numbers on a
:class:`~nmpc_gym.envs.rendering.Renderer`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nmpc_gym.envs.rendering import (
    BOOM_COLOR,
    GROUND_COLOR,
    GROUND_FILL_COLOR,
    JOINT_COLOR,
    LOAD_COLOR,
    PATH_COLOR,
    PULLEY_COLOR,
    REF_COLOR,
    ROPE_COLOR,
    WHITE,
    Renderer,
    as_point,
    as_points,
    check_renderer,
    draw_time,
)

__all__ = ["draw_crane"]


def draw_crane(
    r: Renderer,
    pivot: Sequence[float] | np.ndarray,
    boom_tip: Sequence[float] | np.ndarray,
    point_a: Sequence[float] | np.ndarray,
    pulley_b: Sequence[float] | np.ndarray,
    load: Sequence[float] | np.ndarray,
    load_ref: Sequence[float] | np.ndarray | None = None,
    path: Sequence[Sequence[float]] | np.ndarray | None = None,
    time: float | None = None,
) -> np.ndarray | None:
    """Draw one frame of the 2D cable crane; all points are ``(x, z)`` in metres, z up.

    Parameters
    ----------
    r : Renderer
        Target renderer.
    pivot : array_like, shape (2,)
        Boom pivot (hinge).
    boom_tip : array_like, shape (2,)
        Boom tip P.
    point_a : array_like, shape (2,)
        Rope anchor/winch A.
    pulley_b : array_like, shape (2,)
        Pulley B joining the ropes A-B, P-B and B-load.
    load : array_like, shape (2,)
        Load position.
    load_ref : array_like, shape (2,), optional
        Reference load position, drawn as a hollow circle.
    path : array_like, shape (n, 2), optional
        Planned load path, drawn as a thin dashed line.
    time : float, optional
        Simulation time shown as ``"t = ... s"``.

    Returns
    -------
    numpy.ndarray or None
        The value of :meth:`Renderer.finish`.
    """
    r = check_renderer(r)
    o = as_point(pivot, "pivot")
    p = as_point(boom_tip, "boom_tip")
    a = as_point(point_a, "point_a")
    b = as_point(pulley_b, "pulley_b")
    m = as_point(load, "load")
    ref = None if load_ref is None else as_point(load_ref, "load_ref")
    pts = None if path is None else as_points(path, "path")

    xmin, xmax, ymin, _ = r.view_bounds
    r.begin()
    if ymin < 0.0:
        r.polygon([(xmin, 0.0), (xmax, 0.0), (xmax, ymin), (xmin, ymin)], GROUND_FILL_COLOR)
    r.line((xmin, 0.0), (xmax, 0.0), GROUND_COLOR, 3)
    if pts is not None:
        r.dashed_polyline(pts, PATH_COLOR, 2)
    r.line(o, p, BOOM_COLOR, 7)
    r.line(a, b, ROPE_COLOR, 2)
    r.line(p, b, ROPE_COLOR, 2)
    r.line(b, m, ROPE_COLOR, 2)
    r.circle(o, radius_px=6, color=JOINT_COLOR)
    r.circle(p, radius_px=4, color=JOINT_COLOR)
    side = 6
    ax, ay = r.to_screen(a)
    r.surface.fill(JOINT_COLOR, (ax - side, ay - side, 2 * side + 1, 2 * side + 1))
    r.circle(b, radius_px=6, color=PULLEY_COLOR)
    r.circle(b, radius_px=2, color=WHITE)
    half = 9
    mx, my = r.to_screen(m)
    r.surface.fill(LOAD_COLOR, (mx - half, my - half, 2 * half + 1, 2 * half + 1))
    if ref is not None:
        r.circle(ref, radius_px=12, color=REF_COLOR, width_px=2)
    draw_time(r, time)
    return r.finish()

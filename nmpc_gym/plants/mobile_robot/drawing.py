"""One frame of the mobile robot, drawn from plain numbers on a
:class:`~nmpc_gym.envs.rendering.Renderer`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nmpc_gym.envs.rendering import (
    HEADING_COLOR,
    REF_COLOR,
    REF_TRAIL_COLOR,
    ROBOT_COLOR,
    TRAIL_COLOR,
    WHEEL_COLOR,
    Renderer,
    as_points,
    as_positive,
    check_renderer,
    draw_time,
    rotation,
)

__all__ = ["draw_mobile_robot"]


def draw_mobile_robot(
    r: Renderer,
    pose: Sequence[float] | np.ndarray,
    ref_pose: Sequence[float] | np.ndarray | None = None,
    trail: Sequence[Sequence[float]] | np.ndarray | None = None,
    ref_trail: Sequence[Sequence[float]] | np.ndarray | None = None,
    time: float | None = None,
    body_length: float | None = None,
) -> np.ndarray | None:
    """Draw one frame of the wheeled mobile robot.

    Parameters
    ----------
    r : Renderer
        Target renderer; call :meth:`Renderer.set_view` beforehand to follow the robot.
    pose : array_like, shape (3,)
        Robot pose ``(x, y, theta)`` in metres and radians.
    ref_pose : array_like, shape (3,), optional
        Reference pose, drawn as a hollow outline in :data:`REF_COLOR`.
    trail, ref_trail : array_like, shape (n, 2), optional
        Past positions of the robot and of the reference, drawn as polylines.
    time : float, optional
        Simulation time shown as ``"t = ... s"``.
    body_length : float, optional
        Robot length in metres; by default 8 % of the visible width.

    Returns
    -------
    numpy.ndarray or None
        The value of :meth:`Renderer.finish`.
    """
    r = check_renderer(r)

    def check_pose(value: object, name: str) -> np.ndarray:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{name} must be (x, y, theta), got {value!r}") from exc
        if arr.shape != (3,):
            raise ValueError(f"{name} must have shape (3,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {arr}")
        return arr

    x = check_pose(pose, "pose")
    xr = None if ref_pose is None else check_pose(ref_pose, "ref_pose")
    tr = None if trail is None else as_points(trail, "trail")
    rtr = None if ref_trail is None else as_points(ref_trail, "ref_trail")
    xmin, xmax, _, _ = r.view_bounds
    length = 0.08 * (xmax - xmin) if body_length is None else as_positive(body_length, "body_length")

    body = length * np.array([[0.6, 0.0], [-0.4, 0.4], [-0.4, -0.4]])
    wheel = length * np.array([[0.18, 0.06], [-0.18, 0.06], [-0.18, -0.06], [0.18, -0.06]])
    wheel_offsets = length * np.array([[0.0, 0.47], [0.0, -0.47]])

    def placed(shape: np.ndarray, p: np.ndarray) -> np.ndarray:
        return shape @ rotation(float(p[2])).T + p[:2]

    r.begin()
    r.grid()
    if rtr is not None:
        r.polyline(rtr, REF_TRAIL_COLOR, 2)
    if tr is not None:
        r.polyline(tr, TRAIL_COLOR, 2)
    if xr is not None:
        r.polygon(placed(body, xr), REF_COLOR, 2)
        r.line(xr[:2], placed(body[:1], xr)[0], REF_COLOR, 1)
    for offset in wheel_offsets:
        r.polygon(placed(wheel + offset, x), WHEEL_COLOR)
    r.polygon(placed(body, x), ROBOT_COLOR)
    r.line(x[:2], placed(body[:1], x)[0], HEADING_COLOR, 2)
    r.circle(x[:2], radius_px=3, color=HEADING_COLOR)
    draw_time(r, time)
    return r.finish()

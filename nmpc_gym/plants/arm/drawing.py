"""One frame of the arm, drawn from plain numbers on a
:class:`~nmpc_gym.envs.rendering.Renderer`."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from nmpc_gym.envs.rendering import (
    BASE_COLOR,
    EE_COLOR,
    GREY,
    JOINT_COLOR,
    LINK_COLOR,
    Renderer,
    as_point,
    as_positive,
    check_renderer,
    draw_time,
)

__all__ = ["draw_arm"]


def draw_arm(
    r: Renderer,
    q: Sequence[float] | np.ndarray,
    l1: float,
    l2: float,
    q_ref: Sequence[float] | np.ndarray | None = None,
    time: float | None = None,
) -> np.ndarray | None:
    """Draw one frame of the planar 2-DOF arm with its base at the origin.

    Parameters
    ----------
    r : Renderer
        Target renderer.
    q : array_like, shape (2,)
        Joint angles in radians: link 1 at ``q[0]`` from the horizontal, link 2 at the
        absolute angle ``q[0] + q[1]``.
    l1, l2 : float
        Link lengths in metres, positive.
    q_ref : array_like, shape (2,), optional
        Reference configuration, drawn as a thin grey ghost arm.
    time : float, optional
        Simulation time shown as ``"t = ... s"``.

    Returns
    -------
    numpy.ndarray or None
        The value of :meth:`Renderer.finish`.
    """
    r = check_renderer(r)
    qa = as_point(q, "q")
    a1 = as_positive(l1, "l1")
    a2 = as_positive(l2, "l2")
    qr = None if q_ref is None else as_point(q_ref, "q_ref")

    def joints(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        base = np.zeros(2)
        elbow = a1 * np.array([math.cos(angles[0]), math.sin(angles[0])])
        phi = angles[0] + angles[1]
        tip = elbow + a2 * np.array([math.cos(phi), math.sin(phi)])
        return base, elbow, tip

    reach = a1 + a2
    link_w = int(np.clip(round(0.05 * reach * r.scale), 3, 24))
    joint_r = max(link_w, 4)
    r.begin()
    base_h = 0.08 * reach
    r.polygon([(-0.1 * reach, -base_h), (0.1 * reach, -base_h), (0.0, 0.0)], BASE_COLOR)
    r.line((-0.15 * reach, -base_h), (0.15 * reach, -base_h), BASE_COLOR, 3)
    if qr is not None:
        gb, ge, gt = joints(qr)
        r.polyline([gb, ge, gt], GREY, 2)
        r.circle(ge, radius_px=max(joint_r // 2, 3), color=GREY, width_px=1)
        r.circle(gt, radius_px=max(joint_r // 2, 3), color=GREY, width_px=1)
    b, e, t = joints(qa)
    r.line(b, e, LINK_COLOR, link_w)
    r.line(e, t, LINK_COLOR, link_w)
    r.circle(b, radius_px=joint_r, color=JOINT_COLOR)
    r.circle(e, radius_px=joint_r, color=JOINT_COLOR)
    r.circle(t, radius_px=max(joint_r - 1, 3), color=EE_COLOR)
    draw_time(r, time)
    return r.finish()

"""The mobile robot's classical baseline: the reference robot's ``(v_r, omega_r)``,
optionally corrected by Kanayama's tracking law (``feedback=False``: pure feedforward)."""

from __future__ import annotations

import numpy as np

from nmpc_gym.agents.baselines import BaselinePolicy
from nmpc_gym.agents.layout import EnvLayout

__all__ = ["ReferenceFeedforward"]


class ReferenceFeedforward(BaselinePolicy):
    """The reference robot's (v_r, omega_r), optionally with Kanayama's feedback.

    With the pose error in the robot frame ``(e_x, e_y)`` and ``e_theta = theta_r - theta``::

        v     = v_r cos(e_theta) + k_x e_x
        omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

    :param feedback: ``False`` for the pure reference-input feedforward.
    """

    plant = "mobile_robot"
    required_columns = ("x", "y", "theta", "v", "omega")

    def __init__(
        self,
        layout: EnvLayout,
        feedback: bool = True,
        k_x: float = 2.0,
        k_y: float = 10.0,
        k_theta: float = 4.0,
    ):
        super().__init__(layout)
        self.feedback = bool(feedback)
        self.k_x, self.k_y, self.k_theta = float(k_x), float(k_y), float(k_theta)
        c = layout.column
        self._ix, self._iy, self._ith = c("x"), c("y"), c("theta")
        self._iv, self._iw = c("v"), c("omega")

    def _control(self, i, y, preview, memory):
        ref = preview[0]
        v_r, w_r = ref[self._iv], ref[self._iw]
        if not self.feedback:
            return np.array([v_r, w_r])
        th = y[2]
        dx, dy = ref[self._ix] - y[0], ref[self._iy] - y[1]
        e_x = np.cos(th) * dx + np.sin(th) * dy
        e_y = -np.sin(th) * dx + np.cos(th) * dy
        e_th = ref[self._ith] - th
        v = v_r * np.cos(e_th) + self.k_x * e_x
        w = w_r + v_r * (self.k_y * e_y + self.k_theta * np.sin(e_th))
        return np.array([v, w])

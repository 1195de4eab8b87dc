"""The mobile robot's ``unmodelled`` effect (declared in :mod:`nmpc_gym.plants.mobile_robot`;
its ``mismatch`` is the friction change every plant gets)."""

import numpy as np

from nmpc_gym.plants.offers import Unmodelled, shaped_friction


def _drive_command(X, UD, params):
    """The drives' commands ``w = u + d`` (v [m/s], omega [rad/s]): what each drive's
    friction sees."""
    return np.asarray(UD, dtype=np.float64)


#: ``unmodelled``: drive friction of another shape than eq. (17), in lost speed: an
#: exponential Stribeck term (F_e = 0.03 m/s / 0.05 rad/s, v_e = 0.2) and quadratic drag
#: (F_q = 0.1 s/m / 0.15 s/rad: 0.05 m/s lost at 0.7 m/s, about the nominal friction
#: there) on top of the plant's linear friction. The controllers' model has neither; the
#: adaptive EKF estimates no parameter of the robot.
UNMODELLED = Unmodelled(
    shaped_friction((0.03, 0.05), (0.2, 0.2), (0.1, 0.15)),
    "robot drive friction of another shape: + exponential Stribeck term (0.03 m/s / "
    "0.05 rad/s, v_e 0.2) + quadratic drag (0.1 s/m / 0.15 s/rad)",
    _drive_command, (-1, -1))

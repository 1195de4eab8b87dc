"""Wheeled mobile robot of Section 4 of the paper (kinematic, unicycle).

State ``x = (x, y, theta)`` [m, m, rad], input ``u = (v, omega)`` [m/s, rad/s], output
``y = x`` (the pose)::

    f_c(x, u) = (u1 cos x3, u1 sin x3, u2)

The plant adds the input disturbance ``d`` (constant plus linear in time, plus noise) and a
static drive-friction map that reduces the realised speeds: with ``w = u + d``, the
robot moves with ``w - sat(h_f(w), |w|)`` where ``h_f`` is of the eq. (17) form in
velocity units and the saturation keeps friction from reversing or adding to the motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nmpc_gym.models._validation import as_vector, check_positive
from nmpc_gym.models.friction import LinearFrictionParams, joint_friction

__all__ = ["MobileRobotModel", "MobileRobotParams", "default_drive_friction"]


@dataclass(frozen=True)
class MobileRobotParams:
    """Geometry of the differential-drive robot (the kinematic model has no other
    parameters; these convert (v, omega) to wheel speeds and size the drawing)."""

    b: float = 0.3
    """Axle length, the distance between the two drive wheels [m]."""
    r: float = 0.05
    """Wheel radius [m]."""

    def __post_init__(self):
        check_positive(self, "b", "r")

    def as_array(self) -> np.ndarray:
        """Packed for the kernels: (b, r)."""
        return np.array([self.b, self.r])


def default_drive_friction(smoothing_velocity: float = 0.005) -> LinearFrictionParams:
    """Drive friction of the simulated robot, in lost speed (the paper gives no values).

    Forward speed: F_c = 0.02 m/s, F_v = 0.05 (5 % of the speed), F_s = 0.01 m/s,
    v_s = 0.05 m/s; turn rate: F_c = 0.04 rad/s, F_v = 0.05, F_s = 0.02 rad/s,
    v_s = 0.1 rad/s; slightly weaker backwards.
    """
    return LinearFrictionParams(
        coulomb_pos=(0.02, 0.04),
        coulomb_neg=(0.018, 0.04),
        viscous_pos=(0.05, 0.05),
        viscous_neg=(0.045, 0.05),
        stribeck_pos=(0.01, 0.02),
        stribeck_neg=(0.01, 0.02),
        stribeck_velocity=(0.05, 0.1),
        smoothing_velocity=smoothing_velocity,
    )


@njit(cache=True)
def robot_f(x, u, p):
    """Frictionless kinematics dx/dt = f_c(x, u), shape (3,)."""
    out = np.empty(3)
    out[0] = u[0] * np.cos(x[2])
    out[1] = u[0] * np.sin(x[2])
    out[2] = u[1]
    return out


@njit(cache=True)
def robot_jacobians(x, u, p):
    """Exact (df/dx, df/du), shapes (3, 3) and (3, 2)."""
    c = np.cos(x[2])
    s = np.sin(x[2])
    A = np.zeros((3, 3))
    A[0, 2] = -u[0] * s
    A[1, 2] = u[0] * c
    B = np.zeros((3, 2))
    B[0, 0] = c
    B[1, 0] = s
    B[2, 1] = 1.0
    return A, B


@njit(cache=True)
def robot_realised_speed(w, fp, j):
    """Speed drive ``j`` realises for the command ``w``: friction can stop the drive but
    never add speed (``h`` clamped to the interval between 0 and ``w``)."""
    return robot_realised_speed_and_derivative(w, fp, j)[0]


@njit(cache=True)
def robot_realised_speed_and_derivative(w, fp, j):
    """:func:`robot_realised_speed` and its derivative with respect to ``w``."""
    h, dh = joint_friction(w, fp, j)
    lo = min(0.0, w)
    hi = max(0.0, w)
    if h >= hi:
        return w - hi, 1.0 if hi == 0.0 else 0.0
    if h <= lo:
        return w - lo, 1.0 if lo == 0.0 else 0.0
    return w - h, 1.0 - dh


@njit(cache=True)
def robot_realised_input(u, fp):
    """Speeds the drives realise for commanded ``u`` (disturbance included)."""
    out = np.empty(2)
    out[0] = robot_realised_speed(u[0], fp, 0)
    out[1] = robot_realised_speed(u[1], fp, 1)
    return out


@njit(cache=True)
def robot_plant_step(x, u, p, fp, dt, n_sub):
    """One sample of the plant: RK4 with ``n_sub`` substeps, ``u`` held (zero-order hold).

    Written in scalars (no allocations); equal to RK4 on :func:`robot_f` at the
    realised speeds."""
    v = robot_realised_speed(u[0], fp, 0)
    w = robot_realised_speed(u[1], fp, 1)
    px, py, th = x[0], x[1], x[2]
    h = dt / n_sub
    for _ in range(n_sub):
        c1, s1 = np.cos(th), np.sin(th)
        th2 = th + 0.5 * h * w
        c2, s2 = np.cos(th2), np.sin(th2)
        th4 = th + h * w
        c4, s4 = np.cos(th4), np.sin(th4)
        # heading does not depend on position: stages 2 and 3 share theta
        px += h / 6.0 * v * (c1 + 4.0 * c2 + c4)
        py += h / 6.0 * v * (s1 + 4.0 * s2 + s4)
        th = th4
    out = np.empty(3)
    out[0], out[1], out[2] = px, py, th
    return out


class MobileRobotModel:
    """The robot's kinematics for simulators and controllers (see the module docstring)."""

    nx = 3
    nu = 2
    ny = 3
    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")
    output_names = ("x", "y", "theta")

    def __init__(self, params: MobileRobotParams | None = None):
        if params is None:
            params = MobileRobotParams()
        if not isinstance(params, MobileRobotParams):
            raise TypeError(f"params must be a MobileRobotParams, got {type(params).__name__}")
        self.params = params
        self.p = params.as_array()

    def f(self, x, u) -> np.ndarray:
        return robot_f(as_vector("x", x, 3), as_vector("u", u, 2), self.p)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        return robot_jacobians(as_vector("x", x, 3), as_vector("u", u, 2), self.p)

    def output(self, x) -> np.ndarray:
        return as_vector("x", x, 3).copy()

    def wheel_speeds(self, u) -> np.ndarray:
        """Angular speeds (right, left) of the wheels [rad/s] for u = (v, omega)."""
        u = as_vector("u", u, 2)
        b, r = self.params.b, self.params.r
        return np.array([(u[0] + 0.5 * b * u[1]) / r, (u[0] - 0.5 * b * u[1]) / r])

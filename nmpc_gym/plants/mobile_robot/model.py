"""Wheeled mobile robot of Section 4 of the paper (kinematic, unicycle).

State ``x = (x, y, theta)`` [m, m, rad], input ``u = (v, omega)`` [m/s, rad/s], output
``y = x`` (the pose)::

    f_c(x, u) = (u1 cos x3, u1 sin x3, u2)

The plant adds the input disturbance ``d`` (constant plus linear in time, plus noise) and a
static drive-friction map that reduces the realised speeds: with ``w = u + d``, the
robot moves with ``w - clip(h_f(w), min(0, w), max(0, w))`` where ``h_f`` is of the eq.
(17) form in velocity units and the clip keeps friction from reversing or adding to the
motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from nmpc_gym._numba import ignore_literals
from nmpc_gym.models._validation import as_vector, astuple_fast, check_positive
from nmpc_gym.models.friction import LinearFrictionParams, friction_rows

__all__ = ["MOBILE_ROBOT_SPEC", "MobileRobotModel", "MobileRobotParams", "default_drive_friction"]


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
        return np.array(astuple_fast(self), dtype=np.float64)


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


@njit(cache=True, no_cfunc_wrapper=True)
def robot_f(x, u, p):
    """Frictionless kinematics dx/dt = f_c(x, u), shape (3,)."""
    out = np.empty(3)
    out[0] = u[0] * np.cos(x[2])
    out[1] = u[0] * np.sin(x[2])
    out[2] = u[1]
    return out


@njit(cache=True, no_cfunc_wrapper=True)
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


@ignore_literals  # the drive j as a constant or a variable: one specialisation
@njit(cache=True, no_cfunc_wrapper=True)
def robot_realised_speed(w, fk, fp, j):
    """Speed drive ``j`` realises for the command ``w``: friction can stop the drive but
    never add speed (``h`` clamped to the interval between 0 and ``w``)."""
    return robot_realised_speed_and_derivative(w, fk, fp, j)[0]


@ignore_literals  # the drive j as a constant or a variable: one specialisation
@njit(cache=True, no_cfunc_wrapper=True)
def robot_realised_speed_and_derivative(w, fk, fp, j):
    """:func:`robot_realised_speed` and its derivative with respect to ``w``."""
    h, dh = fk(w, fp, j)
    return _realised(w, h, dh)


@njit(cache=True, no_cfunc_wrapper=True)
def _realised(w, h, dh):
    """The realised speed and its derivative for the command ``w`` and the friction ``h``,
    ``dh/dw`` there (``h`` clamped between 0 and ``w``)."""
    lo = min(0.0, w)
    hi = max(0.0, w)
    if h >= hi:
        return w - hi, 1.0 if hi == 0.0 else 0.0
    if h <= lo:
        return w - lo, 1.0 if lo == 0.0 else 0.0
    return w - h, 1.0 - dh


@njit(cache=True, no_cfunc_wrapper=True)
def robot_realised_input(u, fk, fp):
    """Speeds the drives realise for commanded ``u`` (disturbance included)."""
    out = np.empty(2)
    out[0] = robot_realised_speed(u[0], fk, fp, 0)
    out[1] = robot_realised_speed(u[1], fk, fp, 1)
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def robot_plant_step(x, u, p, fk, fp, dt, n_sub):
    """One sample of the plant: RK4 with ``n_sub`` substeps, ``u`` held (zero-order hold).

    Written in scalars (no allocations); equal to RK4 on :func:`robot_f` at the
    realised speeds."""
    v = robot_realised_speed(u[0], fk, fp, 0)
    w = robot_realised_speed(u[1], fk, fp, 1)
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


# --------------------------------------------------------------------------------------
# The kernels of the plant description (signatures in nmpc_gym.plants.spec)
# --------------------------------------------------------------------------------------
# The solver's kernels read their inputs into scalars and call the friction model directly:
# an array argument still in use after a call costs a reference-count pair per call
# (see nmpc_gym.agents.ocp_eval), so x and ud are done with before the calls.
@njit(cache=True, no_cfunc_wrapper=True)
def _robot_rhs(x, ud, p, fk, fp, w, f):
    u0, u1, th = ud[0], ud[1], x[2]
    v = _realised(u0, *fk(u0, fp, 0))[0]
    om = _realised(u1, *fk(u1, fp, 1))[0]
    f[0] = v * np.cos(th)
    f[1] = v * np.sin(th)
    f[2] = om


@njit(cache=True, no_cfunc_wrapper=True)
def _robot_rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu):
    u0, u1, th = ud[0], ud[1], x[2]
    v, dv = _realised(u0, *fk(u0, fp, 0))
    om, dom = _realised(u1, *fk(u1, fp, 1))
    c, s_ = np.cos(th), np.sin(th)
    f[0], f[1], f[2] = v * c, v * s_, om
    for i in range(3):
        for j in range(3):
            Fx[i, j] = 0.0
        Fu[i, 0] = 0.0
        Fu[i, 1] = 0.0
    Fx[0, 2] = -v * s_
    Fx[1, 2] = v * c
    Fu[0, 0] = c * dv
    Fu[1, 0] = s_ * dv
    Fu[2, 1] = dom


@njit(cache=True, no_cfunc_wrapper=True)
def _robot_penalty(x, p, pen, w, r, J):
    """No state constraint."""
    r[:] = 0.0
    J[:, :] = 0.0


@njit(cache=True, no_cfunc_wrapper=True)
def _robot_friction_acting(x, ud, p, fk, fp, out):
    """Speed the friction takes away, per drive."""
    out[0] = ud[0] - robot_realised_speed(ud[0], fk, fp, 0)
    out[1] = ud[1] - robot_realised_speed(ud[1], fk, fp, 1)


@njit(cache=True, no_cfunc_wrapper=True)
def _robot_status(x, ud, p, fk, fp, limits):
    """The kinematic model is physical everywhere."""
    return 0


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


def _robot_safe_input(params: MobileRobotParams, x, x_hold=None) -> np.ndarray:
    """Stop: ``v = 0, omega = 0``."""
    return np.zeros(2)


def _robot_initial_input(params: MobileRobotParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """The reference robot's ``(v_r, omega_r)`` plus the friction the drives lose
    (:func:`_robot_initial_input_kernel`)."""
    c = {name: i for i, name in enumerate(columns)}
    idx = np.array([c["v"], c["omega"]], dtype=np.int64)
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    out = np.empty((rows.shape[0], 2))
    _robot_initial_input_kernel(np.array(x0, dtype=np.float64), rows, idx, params.as_array(),
                                fk, fp, out)
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def _robot_initial_input_kernel(x0, rows, idx, p, fk, fp, out):
    """:func:`_robot_initial_input` compiled (``idx``: the positions of ``v``,
    ``omega``)."""
    for i in range(out.shape[0]):
        out[i, 0] = rows[i, idx[0]]
        out[i, 1] = rows[i, idx[1]]
    fr = friction_rows(out, fk, fp)
    for i in range(out.shape[0]):
        out[i, 0] += fr[i, 0]
        out[i, 1] += fr[i, 1]


def _robot_estimate_state(params: MobileRobotParams, y, x_guess=None) -> np.ndarray:
    return np.array(y, dtype=np.float64)


def _robot_constraint_excess(params, states, errors) -> np.ndarray:
    """Per-step excess over the limit (<= 0: satisfied)."""
    return np.linalg.norm(np.atleast_2d(errors), axis=1) - 0.5


def _build_spec():
    from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety, Signal
    from nmpc_gym.plants.spec import (
        PlantKernels,
        PlantSpec,
        measure_first_states,
        track_first_states,
    )

    return PlantSpec(
        name="mobile_robot",
        description="wheeled mobile robot (unicycle kinematics), Section 4",
        params_cls=MobileRobotParams,
        states=(Signal("x", "m", "position"), Signal("y", "m", "position"),
                Signal("theta", "rad", "heading")),
        inputs=(Signal("v", "m/s", "commanded forward speed"),
                Signal("omega", "rad/s", "commanded turn rate")),
        outputs=(Signal("x", "m"), Signal("y", "m"), Signal("theta", "rad")),
        tracked=(Signal("x", "m"), Signal("y", "m")),
        u_low=(-1.0, -2.0),
        u_high=(1.0, 2.0),
        kernels=PlantKernels(
            rhs=_robot_rhs, rhs_jac=_robot_rhs_jac, step=robot_plant_step, track=track_first_states,
            measure=measure_first_states, penalty=_robot_penalty,
            friction_acting=_robot_friction_acting, status=_robot_status,
        ),
        work_size=1,
        n_penalty=1,
        plant_friction=default_drive_friction,
        # wide enough (> F_c + F_s) that v - h_f(v) is monotonic and never saturates
        controller_friction=lambda: default_drive_friction(0.08),
        feedforward=Feedforward(_robot_initial_input, kernel=_robot_initial_input_kernel,
                                columns=("v", "omega")),
        estimation=Estimation(_robot_estimate_state),
        safety=Safety(_robot_safe_input),
        report=ReportMetric("position_error", "m",
                            "position error > 0.5 m (the env ends at 1 m)",
                            _robot_constraint_excess),
        symbolic="nmpc_gym.plants.casadi_forms:mobile_robot",
    )


#: The mobile robot's plant description (registered as ``"mobile_robot"``).
MOBILE_ROBOT_SPEC = _build_spec()

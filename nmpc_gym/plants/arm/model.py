"""Two-DOF open-chain planar robot arm of Section 2 of the paper, eq. (5)-(6).

State ``x = (q1, q2, dq1, dq2)`` [rad, rad/s], input ``u = (tau1, tau2)`` [N*m], output
``y = (q1, q2)`` (joint encoders). Joint angles are measured from the horizontal: link 1
points along angle ``q1``, link 2 along ``q1 + q2`` (gravity acts through ``cos q1`` and
``cos(q1 + q2)``).

The rigid-body model ``H(q) ddq + h(q, dq) = tau`` reads, with ``C2 = cos q2`` etc.::

    alpha1 = m1 lc1^2 + m2 (l1^2 + lc2^2) + I1 + I2      D11 = alpha1 + 2 C2 alpha2
    alpha2 = m2 l1 lc2                                   D12 = alpha3 + C2 alpha2
    alpha3 = m2 lc2^2 + I2                               D22 = alpha3
    alpha4 = g (m1 lc1 + m2 l1)                          D121 = D112 = D122 = -S2 alpha2
    alpha5 = g m2 lc2                                    D1 = C1 alpha4 + C12 alpha5
                                                         D2 = C12 alpha5
    h1 = 2 D121 dq1 dq2 + D122 dq2^2 + D1,   h2 = -D112 dq1^2 + D2

(NOTES erratum 3: ``D121 = D112 = D122``.) The plant adds joint friction
``h_f(dq)`` of eq. (17)-(18) and the input disturbance: ``H ddq + h + h_f = tau + d``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from nmpc_gym.models._validation import as_vector, astuple_fast, check_positive
from nmpc_gym.models.friction import LinearFrictionParams, friction_torque

__all__ = [
    "ARM_SPEC",
    "ARM_PARAM_ORDER",
    "ArmModel",
    "ArmParams",
    "arm_plant_accel",
    "arm_plant_rhs_jacobians_into",
    "default_arm_friction",
]


@dataclass(frozen=True)
class ArmParams:
    """Rigid-body parameters of the arm (the paper's values, SI units)."""

    m1: float = 5.0
    """Mass of link 1 [kg]."""
    m2: float = 5.0
    """Mass of link 2 [kg]."""
    I1: float = 1.0
    """Inertia of link 1 about its centre of mass [kg*m^2]."""
    I2: float = 1.0
    """Inertia of link 2 about its centre of mass [kg*m^2]."""
    l1: float = 1.0
    """Length of link 1 [m]."""
    l2: float = 1.0
    """Length of link 2 [m] (kinematics and rendering only)."""
    lc1: float = 0.5
    """Distance from joint 1 to the centre of mass of link 1 [m]."""
    lc2: float = 0.5
    """Distance from joint 2 to the centre of mass of link 2 [m]."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2]."""

    def __post_init__(self):
        check_positive(self, "m1", "m2", "I1", "I2", "l1", "l2", "lc1", "lc2", "g")

    def as_array(self) -> np.ndarray:
        """Packed for the kernels: (m1, m2, I1, I2, l1, l2, lc1, lc2, g)."""
        return np.array(astuple_fast(self), dtype=np.float64)

    @property
    def alpha(self) -> np.ndarray:
        """(alpha1, ..., alpha5) of eq. (6)."""
        return np.array(_alphas(self.as_array()))


def default_arm_friction(smoothing_velocity: float = 0.01) -> LinearFrictionParams:
    """Joint friction of the simulated arm (eq. 17-18; the paper gives no values).

    Joint 1: F_c = 2.0 / 1.8 N*m, F_v = 1.5 / 1.3 N*m*s/rad, F_s = 1.0 / 0.8 N*m
    (positive / negative velocity); joint 2 about half of that; Stribeck velocity
    0.1 rad/s. Asymmetric on purpose, as eq. (17) allows.
    """
    return LinearFrictionParams(
        coulomb_pos=(2.0, 1.0),
        coulomb_neg=(1.8, 0.9),
        viscous_pos=(1.5, 0.8),
        viscous_neg=(1.3, 0.7),
        stribeck_pos=(1.0, 0.5),
        stribeck_neg=(0.8, 0.4),
        stribeck_velocity=(0.1, 0.1),
        smoothing_velocity=smoothing_velocity,
    )


#: Order of :meth:`ArmParams.as_array` (the dataclass's field order) and the kernels'
#: named indices into it.
ARM_PARAM_ORDER = tuple(f.name for f in fields(ArmParams))
_P = {name: i for i, name in enumerate(ARM_PARAM_ORDER)}
M1, M2, I1_, I2_, L1_, LC1, LC2, G = (
    _P["m1"], _P["m2"], _P["I1"], _P["I2"], _P["l1"], _P["lc1"], _P["lc2"], _P["g"]
)


@njit(cache=True, no_cfunc_wrapper=True)
def _alphas(p):
    m1, m2, I1, I2, l1, lc1, lc2, g = p[M1], p[M2], p[I1_], p[I2_], p[L1_], p[LC1], p[LC2], p[G]
    a1 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2) + I1 + I2
    a2 = m2 * l1 * lc2
    a3 = m2 * lc2 * lc2 + I2
    a4 = g * (m1 * lc1 + m2 * l1)
    a5 = g * m2 * lc2
    return a1, a2, a3, a4, a5


@njit(cache=True, no_cfunc_wrapper=True)
def arm_mass_matrix(q, p):
    """H(q) of eq. (5), shape (2, 2)."""
    a1, a2, a3, _a4, _a5 = _alphas(p)
    c2 = np.cos(q[1])
    H = np.empty((2, 2))
    H[0, 0] = a1 + 2.0 * c2 * a2
    H[0, 1] = a3 + c2 * a2
    H[1, 0] = H[0, 1]
    H[1, 1] = a3
    return H


@njit(cache=True, no_cfunc_wrapper=True)
def arm_bias(q, dq, p):
    """h(q, dq): Coriolis, centripetal and gravity torques of eq. (5), shape (2,)."""
    _a1, a2, _a3, a4, a5 = _alphas(p)
    s2 = np.sin(q[1])
    d = -s2 * a2  # D121 = D112 = D122
    c1 = np.cos(q[0])
    c12 = np.cos(q[0] + q[1])
    h = np.empty(2)
    h[0] = 2.0 * d * dq[0] * dq[1] + d * dq[1] * dq[1] + c1 * a4 + c12 * a5
    h[1] = -d * dq[0] * dq[0] + c12 * a5
    return h


@njit(cache=True, no_cfunc_wrapper=True)
def arm_inverse_dynamics(q, dq, ddq, p):
    """tau = H(q) ddq + h(q, dq) (frictionless)."""
    return arm_mass_matrix(q, p) @ ddq + arm_bias(q, dq, p)


@njit(cache=True, no_cfunc_wrapper=True)
def _solve2(H, r):
    det = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
    out = np.empty(2)
    out[0] = (H[1, 1] * r[0] - H[0, 1] * r[1]) / det
    out[1] = (-H[1, 0] * r[0] + H[0, 0] * r[1]) / det
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def arm_f(x, u, p):
    """Frictionless continuous-time dynamics dx/dt = f(x, u), shape (4,)."""
    q = x[:2]
    dq = x[2:]
    ddq = _solve2(arm_mass_matrix(q, p), u - arm_bias(q, dq, p))
    out = np.empty(4)
    out[0] = dq[0]
    out[1] = dq[1]
    out[2] = ddq[0]
    out[3] = ddq[1]
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def arm_jacobians(x, u, p):
    """Exact (df/dx, df/du) of :func:`arm_f`, shapes (4, 4) and (4, 2), via eq. (7)."""
    a1, a2, a3, a4, a5 = _alphas(p)
    q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
    s1 = np.sin(q1)
    s2, c2 = np.sin(q2), np.cos(q2)
    s12 = np.sin(q1 + q2)
    H = arm_mass_matrix(x[:2], p)
    det = H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]
    Hinv = np.empty((2, 2))
    Hinv[0, 0] = H[1, 1] / det
    Hinv[0, 1] = -H[0, 1] / det
    Hinv[1, 0] = -H[1, 0] / det
    Hinv[1, 1] = H[0, 0] / det
    bias = arm_bias(x[:2], x[2:], p)
    r0, r1 = u[0] - bias[0], u[1] - bias[1]
    ddq0 = Hinv[0, 0] * r0 + Hinv[0, 1] * r1
    ddq1 = Hinv[1, 0] * r0 + Hinv[1, 1] * r1
    # dH/dq2 @ ddq (H does not depend on q1)
    g0 = -s2 * a2 * (2.0 * ddq0 + ddq1)
    g1 = -s2 * a2 * ddq0
    # dh/dx, columns q1, q2, dq1, dq2
    dh = np.zeros((2, 4))
    dh[0, 0] = -s1 * a4 - s12 * a5
    dh[1, 0] = -s12 * a5
    dh[0, 1] = -c2 * a2 * (2.0 * dq1 * dq2 + dq2 * dq2) - s12 * a5
    dh[1, 1] = c2 * a2 * dq1 * dq1 - s12 * a5
    dh[0, 2] = -2.0 * s2 * a2 * dq2
    dh[1, 2] = 2.0 * s2 * a2 * dq1
    dh[0, 3] = -2.0 * s2 * a2 * (dq1 + dq2)
    A = np.zeros((4, 4))
    A[0, 2] = 1.0
    A[1, 3] = 1.0
    for i in range(2):
        for j in range(4):
            A[2 + i, j] = -(Hinv[i, 0] * dh[0, j] + Hinv[i, 1] * dh[1, j])
        A[2 + i, 1] -= Hinv[i, 0] * g0 + Hinv[i, 1] * g1
    B = np.zeros((4, 2))
    for i in range(2):  # B[2:, :] = Hinv (loops: a slice assignment compiles numba's
        for j in range(2):  # shape-error message, the first use's compile time)
            B[2 + i, j] = Hinv[i, j]
    return A, B


@njit(cache=True, no_cfunc_wrapper=True)
def arm_plant_rhs(x, u, p, fk, fp):
    """Plant dynamics with joint friction: H ddq + h + h_f(dq) = u (u includes d)."""
    return arm_f(x, u - friction_torque(x[2:].copy(), fk, fp), p)


@njit(cache=True, no_cfunc_wrapper=True)
def arm_plant_accel(q1, q2, dq1, dq2, t1, t2, a1, a2, a3, a4, a5, fk, fp):
    """ddq of the plant with friction, in scalars (the simulator's inner loop)."""
    s2, c2 = np.sin(q2), np.cos(q2)
    c1, c12 = np.cos(q1), np.cos(q1 + q2)
    d = -s2 * a2
    r1 = t1 - fk(dq1, fp, 0)[0] - (
        2.0 * d * dq1 * dq2 + d * dq2 * dq2 + c1 * a4 + c12 * a5
    )
    r2 = t2 - fk(dq2, fp, 1)[0] - (-d * dq1 * dq1 + c12 * a5)
    h11 = a1 + 2.0 * c2 * a2
    h12 = a3 + c2 * a2
    det = h11 * a3 - h12 * h12
    return (a3 * r1 - h12 * r2) / det, (-h12 * r1 + h11 * r2) / det


@njit(cache=True, no_cfunc_wrapper=True)
def arm_plant_rhs_jacobians_into(x, u, p, fk, fp, f, Fx, Fu):
    """Plant dynamics with friction, ``f = dx/dt`` (4,), and its exact Jacobians
    ``Fx`` (4, 4), ``Fu`` (4, 2), written into the given arrays (no allocation): the
    plant's ``rhs_jac`` kernel without its (unused) work array."""
    _arm_rhs_jac(x, u, p, fk, fp, f, f, Fx, Fu)


@njit(cache=True, no_cfunc_wrapper=True)
def arm_plant_step(x, u, p, fk, fp, dt, n_sub):
    """One sample of the plant: RK4 with ``n_sub`` substeps, ``u`` held (zero-order hold).

    Equal to RK4 on :func:`arm_plant_rhs`, written in scalars to avoid allocations."""
    a1, a2, a3, a4, a5 = _alphas(p)
    t1, t2 = u[0], u[1]
    q1, q2, w1, w2 = x[0], x[1], x[2], x[3]
    h = dt / n_sub
    for _ in range(n_sub):
        k1a, k1b = arm_plant_accel(q1, q2, w1, w2, t1, t2, a1, a2, a3, a4, a5, fk, fp)
        q1b, q2b = q1 + 0.5 * h * w1, q2 + 0.5 * h * w2
        w1b, w2b = w1 + 0.5 * h * k1a, w2 + 0.5 * h * k1b
        k2a, k2b = arm_plant_accel(q1b, q2b, w1b, w2b, t1, t2, a1, a2, a3, a4, a5, fk, fp)
        q1c, q2c = q1 + 0.5 * h * w1b, q2 + 0.5 * h * w2b
        w1c, w2c = w1 + 0.5 * h * k2a, w2 + 0.5 * h * k2b
        k3a, k3b = arm_plant_accel(q1c, q2c, w1c, w2c, t1, t2, a1, a2, a3, a4, a5, fk, fp)
        q1d, q2d = q1 + h * w1c, q2 + h * w2c
        w1d, w2d = w1 + h * k3a, w2 + h * k3b
        k4a, k4b = arm_plant_accel(q1d, q2d, w1d, w2d, t1, t2, a1, a2, a3, a4, a5, fk, fp)
        q1 += h / 6.0 * (w1 + 2.0 * w1b + 2.0 * w1c + w1d)
        q2 += h / 6.0 * (w2 + 2.0 * w2b + 2.0 * w2c + w2d)
        w1 += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        w2 += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = q1, q2, w1, w2
    return out


# --------------------------------------------------------------------------------------
# The kernels of the plant description (signatures in nmpc_gym.plants.spec)
# --------------------------------------------------------------------------------------
# The kernels read their array inputs into scalars before the first call (to _alphas,
# the friction model) and write their outputs entry by entry: numba keeps a
# reference-count pair (two atomic updates) for each array argument still in use after a
# call, and for each view, and at this size they cost as much as the arithmetic.
@njit(cache=True, no_cfunc_wrapper=True)
def _arm_rhs(x, ud, p, fk, fp, w, f):
    q1, q2, dq1, dq2, t1, t2 = x[0], x[1], x[2], x[3], ud[0], ud[1]
    a1, a2, a3, a4, a5 = _alphas(p)
    f[0] = dq1
    f[1] = dq2
    f[2], f[3] = arm_plant_accel(q1, q2, dq1, dq2, t1, t2, a1, a2, a3, a4, a5, fk, fp)


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu):
    """Plant dynamics with friction, ``f = dx/dt`` (4,), and its exact Jacobians
    ``Fx`` (4, 4), ``Fu`` (4, 2) (``w`` is not used)."""
    q1, q2, dq1, dq2, u0, u1 = x[0], x[1], x[2], x[3], ud[0], ud[1]
    a1, a2, a3, a4, a5 = _alphas(p)
    s1 = np.sin(q1)
    s2, c2 = np.sin(q2), np.cos(q2)
    c1 = np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    h11 = a1 + 2.0 * c2 * a2
    h12 = a3 + c2 * a2
    det = h11 * a3 - h12 * h12
    i00, i01, i11 = a3 / det, -h12 / det, h11 / det
    hf1, dhf1 = fk(dq1, fp, 0)
    hf2, dhf2 = fk(dq2, fp, 1)
    d = -s2 * a2
    r0 = u0 - hf1 - (2.0 * d * dq1 * dq2 + d * dq2 * dq2 + c1 * a4 + c12 * a5)
    r1 = u1 - hf2 - (-d * dq1 * dq1 + c12 * a5)
    dd0 = i00 * r0 + i01 * r1
    dd1 = i01 * r0 + i11 * r1
    f[0], f[1], f[2], f[3] = dq1, dq2, dd0, dd1
    # d(h + h_f)/dx, rows 0 and 1, columns q1, q2, dq1, dq2
    e00 = -s1 * a4 - s12 * a5
    e10 = -s12 * a5
    e01 = -c2 * a2 * (2.0 * dq1 * dq2 + dq2 * dq2) - s12 * a5
    e11 = c2 * a2 * dq1 * dq1 - s12 * a5
    e02 = -2.0 * s2 * a2 * dq2 + dhf1
    e12 = 2.0 * s2 * a2 * dq1
    e03 = -2.0 * s2 * a2 * (dq1 + dq2)
    e13 = dhf2
    # dH/dq2 @ ddq
    g0 = -s2 * a2 * (2.0 * dd0 + dd1)
    g1 = -s2 * a2 * dd0
    Fx[0, 0], Fx[0, 1], Fx[0, 2], Fx[0, 3] = 0.0, 0.0, 1.0, 0.0
    Fx[1, 0], Fx[1, 1], Fx[1, 2], Fx[1, 3] = 0.0, 0.0, 0.0, 1.0
    Fx[2, 0] = -(i00 * e00 + i01 * e10)
    Fx[3, 0] = -(i01 * e00 + i11 * e10)
    Fx[2, 1] = -(i00 * (e01 + g0) + i01 * (e11 + g1))
    Fx[3, 1] = -(i01 * (e01 + g0) + i11 * (e11 + g1))
    Fx[2, 2] = -(i00 * e02 + i01 * e12)
    Fx[3, 2] = -(i01 * e02 + i11 * e12)
    Fx[2, 3] = -(i00 * e03 + i01 * e13)
    Fx[3, 3] = -(i01 * e03 + i11 * e13)
    Fu[0, 0], Fu[0, 1], Fu[1, 0], Fu[1, 1] = 0.0, 0.0, 0.0, 0.0
    Fu[2, 0], Fu[2, 1], Fu[3, 0], Fu[3, 1] = i00, i01, i01, i11


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_penalty(x, p, pen, w, r, J):
    """Joint speeds beyond ``pen[1]`` [rad/s], one residual per joint."""
    r[:] = 0.0
    J[:, :] = 0.0
    if pen[0] <= 0.0:
        return
    sw = np.sqrt(pen[0])
    lim = pen[1]
    for j in range(2):
        v = x[2 + j]
        if v > lim:
            r[j] = sw * (v - lim)
            J[j, 2 + j] = sw
        elif v < -lim:
            r[j] = sw * (v + lim)
            J[j, 2 + j] = sw


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_friction_acting(x, ud, p, fk, fp, out):
    out[0] = fk(x[2], fp, 0)[0]
    out[1] = fk(x[3], fp, 1)[0]


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_status(x, ud, p, fk, fp, limits):
    """1 (joint_speed_limit) when a joint speed exceeds ``limits[0]``."""
    if max(abs(x[2]), abs(x[3])) > limits[0]:
        return 1
    return 0


class ArmModel:
    """The arm's physics for simulators and controllers (see the module docstring).

    :param params: rigid-body parameters (the paper's values by default); a controller
        with model mismatch holds a second, different instance.
    """

    nx = 4
    nu = 2
    ny = 2
    state_names = ("q1", "q2", "dq1", "dq2")
    input_names = ("tau1", "tau2")
    output_names = ("q1", "q2")

    def __init__(self, params: ArmParams | None = None):
        if params is None:
            params = ArmParams()
        if not isinstance(params, ArmParams):
            raise TypeError(f"params must be an ArmParams, got {type(params).__name__}")
        self.params = params
        self.p = params.as_array()

    def f(self, x, u) -> np.ndarray:
        """Frictionless, disturbance-free dx/dt."""
        return arm_f(as_vector("x", x, 4), as_vector("u", u, 2), self.p)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Exact (df/dx, df/du)."""
        return arm_jacobians(as_vector("x", x, 4), as_vector("u", u, 2), self.p)

    def output(self, x) -> np.ndarray:
        """Measured output y = (q1, q2)."""
        return as_vector("x", x, 4)[:2].copy()

    def mass_matrix(self, q) -> np.ndarray:
        return arm_mass_matrix(as_vector("q", q, 2), self.p)

    def bias(self, q, dq) -> np.ndarray:
        return arm_bias(as_vector("q", q, 2), as_vector("dq", dq, 2), self.p)

    def inverse_dynamics(self, q, dq, ddq) -> np.ndarray:
        """Torques that realise ``ddq`` at (q, dq) without friction."""
        return arm_inverse_dynamics(
            as_vector("q", q, 2), as_vector("dq", dq, 2), as_vector("ddq", ddq, 2), self.p
        )

    def gravity(self, q) -> np.ndarray:
        """Gravity torques (the static part of h)."""
        return self.bias(q, np.zeros(2))

    def energy(self, x) -> float:
        """Kinetic plus potential energy (zero height at the base) [J]."""
        x = as_vector("x", x, 4)
        P = self.params
        H = arm_mass_matrix(x[:2], self.p)
        kin = 0.5 * x[2:] @ H @ x[2:]
        pot = P.g * (
            P.m1 * P.lc1 * np.sin(x[0])
            + P.m2 * (P.l1 * np.sin(x[0]) + P.lc2 * np.sin(x[0] + x[1]))
        )
        return float(kin + pot)

    def joint_positions(self, q) -> np.ndarray:
        """Elbow and end-effector positions, shape (2, 2): rows (x, y)."""
        q = as_vector("q", q, 2)
        P = self.params
        elbow = P.l1 * np.array([np.cos(q[0]), np.sin(q[0])])
        tip = elbow + P.l2 * np.array([np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])
        return np.stack([elbow, tip])


#: Joint damping of the arm's "hold" safe action [N*m*s/rad].
ARM_BRAKE_GAINS = (30.0, 12.0)
#: The arm's input limits (u_low, u_high) [N*m].
ARM_SPEC_LIMITS = ((-200.0, -100.0), (200.0, 100.0))


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_safe_input_kernel(x, p):
    """:func:`_arm_safe_input` for a finite state, compiled (one call on the reset path)."""
    # gravity = the bias terms at rest (ArmModel.gravity, without building a model)
    g = arm_bias(x[:2].copy(), np.zeros(2), p)
    u = np.empty(2)
    for k in range(2):
        v = g[k] - ARM_BRAKE_GAINS[k] * x[2 + k]
        u[k] = min(max(v, ARM_SPEC_LIMITS[0][k]), ARM_SPEC_LIMITS[1][k])  # np.clip
    return u


def _arm_safe_input(params: ArmParams, x, x_hold=None) -> np.ndarray:
    """Gravity held and the joints braked to rest: ``tau = g(q) - K_d dq`` within the
    torque limits (a holding brake; ``x_hold`` is not needed)."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (4,) or not np.isfinite(x).all():
        raise ValueError(f"x must be 4 finite numbers (q1, q2, dq1, dq2), got {x!r}")
    return _arm_safe_input_kernel(np.ascontiguousarray(x), params.as_array())


def _arm_initial_input(params: ArmParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """Gravity and friction compensation at the current state, held over the horizon
    (:func:`_arm_initial_input_kernel`, which reads no reference column)."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    out = np.empty((rows.shape[0], 2))
    _arm_initial_input_kernel(np.array(x0, dtype=np.float64), rows, _NO_COLUMNS,
                              params.as_array(), fk, fp, out)
    return out


#: The reference columns the arm's initial approximation reads: none.
_NO_COLUMNS = np.empty(0, dtype=np.int64)


@njit(cache=True, no_cfunc_wrapper=True)
def _arm_initial_input_kernel(x0, rows, idx, p, fk, fp, out):
    """:func:`_arm_initial_input` compiled (the spec's ``initial_input_kernel``; reads no
    reference column)."""
    u = arm_bias(x0[:2].copy(), np.zeros(2), p) + friction_torque(x0[2:].copy(), fk, fp)
    for i in range(out.shape[0]):
        for k in range(2):
            out[i, k] = u[k]


def _arm_estimate_state(params: ArmParams, y, x_guess=None) -> np.ndarray:
    """``q = y``; ``dq`` from ``x_guess`` (the reference's velocities), else 0."""
    x = np.zeros(4)
    x[:2] = y
    if x_guess is not None:
        x[2:] = np.asarray(x_guess, dtype=np.float64)[2:]
    return x


def _arm_constraint_excess(params: ArmParams, states, errors) -> np.ndarray:
    """Per-step excess over the limit (<= 0: satisfied)."""
    return np.abs(np.atleast_2d(states)[:, 2:4]).max(axis=1) - 7.0


def _build_spec():
    from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety, Signal
    from nmpc_gym.plants.spec import (
        PlantKernels,
        PlantSpec,
        measure_first_states,
        track_first_states,
    )

    return PlantSpec(
        name="arm",
        description="2-DOF planar robot arm, eq. (5)-(6), with joint friction (17)-(18)",
        params_cls=ArmParams,
        states=(Signal("q1", "rad", "joint 1 angle"), Signal("q2", "rad", "joint 2 angle"),
                Signal("dq1", "rad/s", "joint 1 speed"), Signal("dq2", "rad/s", "joint 2 speed")),
        inputs=(Signal("tau1", "N*m", "joint 1 motor torque"),
                Signal("tau2", "N*m", "joint 2 motor torque")),
        outputs=(Signal("q1", "rad", "joint 1 encoder"), Signal("q2", "rad", "joint 2 encoder")),
        tracked=(Signal("q1", "rad"), Signal("q2", "rad")),
        u_low=ARM_SPEC_LIMITS[0],
        u_high=ARM_SPEC_LIMITS[1],
        kernels=PlantKernels(
            rhs=_arm_rhs, rhs_jac=_arm_rhs_jac, step=arm_plant_step, track=track_first_states,
            measure=measure_first_states, penalty=_arm_penalty,
            friction_acting=_arm_friction_acting, status=_arm_status,
        ),
        work_size=1,
        n_penalty=2,
        plant_friction=default_arm_friction,
        controller_friction=lambda: default_arm_friction(0.05),
        feedforward=Feedforward(_arm_initial_input, kernel=_arm_initial_input_kernel,
                                weight_on_deviation=False),
        estimation=Estimation(_arm_estimate_state),
        # angles of 1000 rad or speeds of 1000 rad/s are artefacts, not an arm (the env ends
        # episodes at 8 rad/s)
        safety=Safety(_arm_safe_input, termination_reasons=("joint_speed_limit",),
                      state_bounds=(1e3, 1e3, 1e3, 1e3)),
        report=ReportMetric(
            "joint_speed", "rad/s", "|dq_j| > 7 rad/s (the env terminates at 8)",
            _arm_constraint_excess,
            penalty_limit_description="joint speed beyond which the NMPC pays [rad/s]",
        ),
        symbolic="nmpc_gym.plants.casadi_forms:arm",
    )


#: The arm's plant description (registered as ``"arm"``).
ARM_SPEC = _build_spec()

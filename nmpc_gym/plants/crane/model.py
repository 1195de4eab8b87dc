"""The small 2D cable crane of Section 3 of the paper, eq. (11)-(16).

Geometry (plane (x, z), z up, origin at the boom's pivot, gravity ``-g`` along z): the
boom is a straight line at angle ``alpha`` from the vertical; point A on it at distance
``k`` from the pivot, the boom tip P at distance ``k + l``::

    A = (k sin(alpha), k cos(alpha)),   P = ((k + l) sin(alpha), (k + l) cos(alpha))

A massless pulley B hangs on rope L1 (A to B, winch 1) and on rope L2 (tip P to B), which
runs on through the pulley to the load C (length L3); winch 2 pays out L2 + L3, both
parts carry the tension T3. Triangle A-P-B has sides l, L1, L2; the cosine theorem (12)
gives its angles::

    cos(gamma) = (l^2 - L1^2 - L2^2) / (2 L1 L2),   cos(beta) = (l^2 + L2^2 - L1^2) / (2 l L2)

Force balance at the pulley makes line AB bisect the angle 2 gamma between PB and BC, so
the rope angle is ``theta = pi - (2 gamma + (alpha - beta))`` and ``T1 = 2 cos(gamma) T3``.
The load position is eq. (13) (with the erratum that the bare ``L`` is ``L3``)::

    x = k S_alpha + L1 S_(gamma + alpha - beta) + L3 S_(2 gamma + alpha - beta)
    z = k C_alpha + L1 C_(gamma + alpha - beta) + L3 C_(2 gamma + alpha - beta)

State ``x = (L1, L2, L3, dL1, dL2, dL3)`` [m, m/s], input ``u = (u1, u2)`` winch motor
torques [N*m] (a positive torque reels the rope in), output ``y = (L1, L2 + L3, dL1,
dL2 + dL3)`` (the motor encoders). The dynamics are eq. (16)::

    A(L) ddL = b(L, dL) - (0, u1, u2)

whose rows are the load's force balance across the rope (14) and the winch equations
(11), ``J1/rho1 ddL1 = T1 rho1 - u1`` and ``J2/rho2 (ddL2 + ddL3) = T3 rho2 - u2``.
``A``, ``b`` and their derivatives are generated symbolically (see
``scripts/generate_crane_model.py``); the Jacobians follow from eq. (7) of the paper::

    d ddL / dL_j  = A^-1 (db/dL_j - dA/dL_j ddL)
    d ddL / d dL  = A^-1 db/d dL
    d ddL / du    = -A^-1 (0, I)^T

The compiled kernels (``crane_*``) take plain float64 arrays: the state (6,), the input
(2,), the parameters ``p = CraneParams.as_array()`` (9,) and, for the plant, the winch
friction model's kernel and array ``fk, fp`` (:func:`nmpc_gym.models.friction.
friction_arrays`; any friction model). :class:`CraneModel` wraps them with input
validation.

The model is only physical where both ropes pull: ``L1^2 + L2^2 < l^2`` (gamma < pi/2,
T1 > 0), the triangle inequality ``|L1 - L2| < l < L1 + L2`` and ``T3 > 0``. The formulas
stay finite well outside that region, so :meth:`CraneModel.check_state` must be used to
detect it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from nmpc_gym._numba import bind
from nmpc_gym.models._validation import as_vector, astuple_fast, check_positive
from nmpc_gym.models.friction import (
    LinearFrictionParams,
    friction_torque,
)
from nmpc_gym.plants.crane._generated import (
    gen_A_b,
    gen_A_b_derivatives,
    gen_A_b_derivatives_into,
    gen_A_b_into,
    gen_flat_jet,
    gen_kinematics,
    gen_position_into,
)

__all__ = [
    "CRANE_FEEDFORWARD_COLUMNS",
    "CRANE_PARAM_ORDER",
    "CRANE_SPEC",
    "crane_feedforward",
    "crane_has_rope_geometry",
    "crane_rest_split",
    "winch_speeds",
    "CRANE_STATE_REASONS",
    "CraneModel",
    "CraneParams",
    "crane_f",
    "crane_jacobians",
    "crane_load_position",
    "crane_load_velocity",
    "crane_plant_rhs",
    "crane_plant_rhs_into",
    "crane_plant_rhs_jacobians_into",
    "crane_plant_step",
    "crane_rest_lengths",
    "crane_rope_angle",
    "crane_state_code",
    "crane_tensions",
    "crane_winch_velocity",
    "default_winch_friction",
]


#: Reasons :meth:`CraneModel.check_state` can return, indexed by :func:`crane_state_code`
#: minus one:
#:
#: - ``"geometry_infeasible"``: a non-positive rope length, or the triangle A-P-B does not
#:   exist (``|L1 - L2| >= l`` or ``L1 + L2 <= l``), or the model is not finite there;
#: - ``"rope_pushing"``: rope L1 would have to push, ``T1 <= 0``, i.e. ``gamma >= pi/2``,
#:   i.e. ``L1^2 + L2^2 >= l^2``;
#: - ``"rope_slack"``: rope L2/L3 would have to push, ``T3 <= 0`` (needs the input).
CRANE_STATE_REASONS = ("geometry_infeasible", "rope_pushing", "rope_slack")


@dataclass(frozen=True)
class CraneParams:
    """Parameters of the 2D crane (the paper's symbols, SI units).

    Defaults are the paper's small (1:80) model; the paper gives no load mass and no
    ``g``, they are chosen here.
    """

    alpha: float = 0.4454
    """Boom angle from the vertical [rad]."""
    k: float = 0.1662
    """Distance from the boom's pivot to point A, where rope L1 is fixed [m]."""
    l: float = 0.351  # noqa: E741
    """Distance from A to the boom tip P [m]."""
    J1: float = 1e-4
    """Inertia of winch 1 (rope L1) [kg*m^2] (the paper's "kg/m^2" is a typo)."""
    J2: float = 1e-4
    """Inertia of winch 2 (rope L2 + L3) [kg*m^2]."""
    rho1: float = 0.025
    """Radius of winch 1 [m]."""
    rho2: float = 0.025
    """Radius of winch 2 [m]."""
    m: float = 0.1
    """Load mass [kg] (not given in the paper; plausible for the 1:80 model)."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2]."""

    def __post_init__(self):
        check_positive(self, *(f.name for f in fields(self)))
        if not self.alpha < 0.5 * math.pi:
            raise ValueError(
                f"CraneParams.alpha must be < pi/2 (boom above the pivot), got {self.alpha}"
            )

    def as_array(self) -> np.ndarray:
        """Parameters packed for the compiled kernels, shape (9,), order
        :data:`CRANE_PARAM_ORDER`."""
        return np.array(astuple_fast(self), dtype=np.float64)

    @property
    def point_a(self) -> np.ndarray:
        """Point A = (k sin(alpha), k cos(alpha)) [m]."""
        return self.k * np.array([math.sin(self.alpha), math.cos(self.alpha)])

    @property
    def point_p(self) -> np.ndarray:
        """Boom tip P = ((k + l) sin(alpha), (k + l) cos(alpha)) [m]."""
        return (self.k + self.l) * np.array([math.sin(self.alpha), math.cos(self.alpha)])


#: Order of :meth:`CraneParams.as_array` (the dataclass's field order) and the kernels'
#: named indices into it.
CRANE_PARAM_ORDER = tuple(f.name for f in fields(CraneParams))
_P = {name: i for i, name in enumerate(CRANE_PARAM_ORDER)}
ALPHA, K_, L_, J1, J2, RHO1, RHO2, M, G = (_P[n] for n in CRANE_PARAM_ORDER)


def default_winch_friction(smoothing_velocity: float = 0.02) -> LinearFrictionParams:
    """Winch friction of the simulated crane (eq. 17-18; the paper gives no values).

    In winch torque [N*m] over winch speed [rad/s] (rope speed / winch radius). Winch 1:
    F_c = 0.4 / 0.35 mN*m, F_v = 0.05 / 0.045 mN*m*s/rad, F_s = 0.2 / 0.15 mN*m
    (positive / negative velocity); winch 2, which carries the load, twice that; Stribeck
    velocity 0.5 rad/s (12.5 mm/s of rope). Compare the holding torques of about 4 to
    8 mN*m (winch 1) and 25 mN*m (winch 2) with the default 0.1 kg load.
    """
    return LinearFrictionParams(
        coulomb_pos=(0.4e-3, 0.8e-3),
        coulomb_neg=(0.35e-3, 0.7e-3),
        viscous_pos=(0.05e-3, 0.1e-3),
        viscous_neg=(0.045e-3, 0.09e-3),
        stribeck_pos=(0.2e-3, 0.4e-3),
        stribeck_neg=(0.15e-3, 0.3e-3),
        stribeck_velocity=(0.5, 0.5),
        smoothing_velocity=smoothing_velocity,
    )


# --------------------------------------------------------------------------------------
# Compiled kernels
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _adjugate9(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    """Adjugate entries (row-major) and determinant of the 3x3 matrix ``(a_rc)``."""
    c00 = a11 * a22 - a12 * a21
    c01 = a02 * a21 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c10 = a12 * a20 - a10 * a22
    c11 = a00 * a22 - a02 * a20
    c12 = a02 * a10 - a00 * a12
    c20 = a10 * a21 - a11 * a20
    c21 = a01 * a20 - a00 * a21
    c22 = a00 * a11 - a01 * a10
    det = a00 * c00 + a01 * c10 + a02 * c20
    return c00, c01, c02, c10, c11, c12, c20, c21, c22, det


@njit(cache=True)
def _adjugate3(A):
    """Adjugate entries (row-major) and determinant of a 3x3 matrix, as scalars."""
    return _adjugate9(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1],
                      A[2, 2])


@njit(cache=True)
def _inv3(a):
    """Inverse of a 3x3 matrix (adjugate over determinant)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22, det = _adjugate3(a)
    inv = np.empty((3, 3))
    inv[0, 0], inv[0, 1], inv[0, 2] = c00 / det, c01 / det, c02 / det
    inv[1, 0], inv[1, 1], inv[1, 2] = c10 / det, c11 / det, c12 / det
    inv[2, 0], inv[2, 1], inv[2, 2] = c20 / det, c21 / det, c22 / det
    return inv


@njit(cache=True)
def _accelerations(a, b, u):
    """ddL = A^-1 (b - (0, u1, u2)) and A^-1."""
    ainv = _inv3(a)
    r0 = b[0]
    r1 = b[1] - u[0]
    r2 = b[2] - u[1]
    ddl = np.empty(3)
    for i in range(3):
        ddl[i] = ainv[i, 0] * r0 + ainv[i, 1] * r1 + ainv[i, 2] * r2
    return ddl, ainv


@njit(cache=True)
def crane_f(x, u, p):
    """Continuous-time dynamics ``dx/dt`` of eq. (16), shape (6,) (no friction, no
    disturbance). ``x`` (6,), ``u`` (2,) motor torques, ``p`` (9,) packed parameters."""
    a, b = gen_A_b(x, p)
    ddl, _ = _accelerations(a, b, u)
    out = np.empty(6)
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = ddl[0]
    out[4] = ddl[1]
    out[5] = ddl[2]
    return out


@njit(cache=True)
def crane_jacobians(x, u, p):
    """Exact Jacobians of :func:`crane_f`: ``(dfdx (6, 6), dfdu (6, 2))`` (eq. 7)."""
    a, b, da, db_dl, db_ddl = gen_A_b_derivatives(x, p)
    ddl, ainv = _accelerations(a, b, u)
    dfdx = np.zeros((6, 6))
    dfdu = np.zeros((6, 2))
    for i in range(3):
        dfdx[i, 3 + i] = 1.0
    # rhs[:, j] = db/dL_j - dA/dL_j ddL  (j < 3),  db/d dL_(j-3)  (j >= 3)
    rhs = np.empty((3, 6))
    for r in range(3):
        for j in range(3):
            acc = db_dl[r, j]
            for c in range(3):
                acc -= da[j, r, c] * ddl[c]
            rhs[r, j] = acc
            rhs[r, 3 + j] = db_ddl[r, j]
    for i in range(3):
        for j in range(6):
            acc = 0.0
            for r in range(3):
                acc += ainv[i, r] * rhs[r, j]
            dfdx[3 + i, j] = acc
        dfdu[3 + i, 0] = -ainv[i, 1]
        dfdu[3 + i, 1] = -ainv[i, 2]
    return dfdx, dfdu


@njit(cache=True)
def crane_load_position(x, p):
    """Load position (x, z) of eq. (13) [m], shape (2,)."""
    return gen_kinematics(x, p)[0]


@njit(cache=True)
def crane_load_velocity(x, p):
    """Load velocity (dx/dt, dz/dt) = d(x, z)/dL . dL [m/s], shape (2,)."""
    jac = gen_kinematics(x, p)[1]
    v = np.zeros(2)
    for i in range(2):
        for j in range(3):
            v[i] += jac[i, j] * x[3 + j]
    return v


@njit(cache=True)
def crane_rope_angle(x, p):
    """Rope angle theta of BC from the downward vertical [rad]: ``C - B = L3 (S_theta,
    -C_theta)``, positive when the load hangs on the +x side of the pulley."""
    return gen_kinematics(x, p)[3][0]


@njit(cache=True)
def crane_tensions(x, u, p):
    """Rope tensions ``(T1, T3)`` [N], shape (2,): ``T3 = m (-S_theta x'' + C_theta (z'' + g))``
    with the load acceleration of eq. (15) at ``ddL = f(x, u)``, ``T1 = 2 cos(gamma) T3``."""
    pos, jac, quad, ang = gen_kinematics(x, p)
    a, b = gen_A_b(x, p)
    ddl, _ = _accelerations(a, b, u)
    xdd = quad[0]
    zdd = quad[1]
    for j in range(3):
        xdd += jac[0, j] * ddl[j]
        zdd += jac[1, j] * ddl[j]
    theta = ang[0]
    t3 = p[M] * (-math.sin(theta) * xdd + math.cos(theta) * (zdd + p[G]))
    out = np.empty(2)
    out[0] = 2.0 * ang[3] * t3
    out[1] = t3
    return out


@njit(cache=True)
def crane_winch_velocity(x, p):
    """Winch angular velocities ``(dL1 / rho1, (dL2 + dL3) / rho2)`` [rad/s] (paying out is
    positive), shape (2,)."""
    w = np.empty(2)
    w[0], w[1] = winch_speeds(x, p)
    return w


@njit(cache=True, inline="always")
def winch_speeds(x, p):
    """The winch speeds ``(dL1 / rho1, (dL2 + dL3) / rho2)`` [rad/s] as two scalars (the one
    place the rope-to-winch map is written)."""
    return x[3] / p[RHO1], (x[4] + x[5]) / p[RHO2]


@njit(cache=True)
def crane_plant_rhs(x, u, p, fk, fp):
    """Plant dynamics with winch friction: :func:`crane_f` at ``u + h(omega)``.

    ``omega`` are the winch velocities (:func:`crane_winch_velocity`) and ``h`` the friction
    torque of the friction model ``fk, fp`` (eq. 17 or a Takagi-Sugeno model); the winch
    equations become
    ``J/rho ddL = T rho - u - h(omega)``, friction opposing the rotation. ``u`` already
    contains any input disturbance.
    """
    h = friction_torque(crane_winch_velocity(x, p), fk, fp)
    ueff = np.empty(2)
    ueff[0] = u[0] + h[0]
    ueff[1] = u[1] + h[1]
    return crane_f(x, ueff, p)


@njit(cache=True)
def crane_plant_rhs_into(x, u, p, fk, fp, w, out):
    """:func:`crane_plant_rhs` written into ``out`` (6,) with the work array ``w`` (at
    least 57 floats; :func:`gen_A_b_into` writes ``A`` and ``b`` there, read back by index):
    the plant's ``rhs`` kernel. The inputs are read before the friction model is called (an
    array still in use after a call costs reference counting)."""
    dl1, dl2, dl3 = x[3], x[4], x[5]
    u0, u1_ = u[0], u[1]
    w1, w2 = winch_speeds(x, p)
    u1 = u0 + fk(w1, fp, 0)[0]
    u2 = u1_ + fk(w2, fp, 1)[0]
    gen_A_b_into(x, p, w)
    c00, c01, c02, c10, c11, c12, c20, c21, c22, det = _adjugate9(
        w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8])
    r0 = w[54]
    r1 = w[55] - u1
    r2 = w[56] - u2
    out[0] = dl1
    out[1] = dl2
    out[2] = dl3
    out[3] = (c00 * r0 + c01 * r1 + c02 * r2) / det
    out[4] = (c10 * r0 + c11 * r1 + c12 * r2) / det
    out[5] = (c20 * r0 + c21 * r1 + c22 * r2) / det


@njit(cache=True)
def crane_plant_rhs_jacobians_into(x, u, p, fk, fp, w, f, Fx, Fu):
    """:func:`crane_plant_rhs` ``f`` (6,) and its exact Jacobians ``Fx`` (6, 6), ``Fu``
    (6, 2) (eq. 7 with the friction torque's derivative), written into the given arrays
    (the plant's ``rhs_jac`` kernel); ``w`` is a work array of at least 57 floats, where
    :func:`gen_A_b_derivatives_into` writes ``A``, its derivatives and ``b``, read back by
    index (views of it would cost reference counting; the inputs are read before the
    friction calls for the same reason)."""
    u0, u1 = u[0], u[1]
    w1, w2 = winch_speeds(x, p)
    h0, dh0 = fk(w1, fp, 0)
    h1, dh1 = fk(w2, fp, 1)
    gen_A_b_derivatives_into(x, p, w)
    # A = w[0:9], dA[j] = w[9 + 9 j : 18 + 9 j], db_dL = w[36:45], db_ddL = w[45:54],
    # b = w[54:57] (C order)
    c00, c01, c02, c10, c11, c12, c20, c21, c22, det = _adjugate9(
        w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8])
    i00, i01, i02 = c00 / det, c01 / det, c02 / det
    i10, i11, i12 = c10 / det, c11 / det, c12 / det
    i20, i21, i22 = c20 / det, c21 / det, c22 / det
    r0 = w[54]
    r1 = w[55] - u0 - h0
    r2 = w[56] - u1 - h1
    dd0 = i00 * r0 + i01 * r1 + i02 * r2
    dd1 = i10 * r0 + i11 * r1 + i12 * r2
    dd2 = i20 * r0 + i21 * r1 + i22 * r2
    f[0], f[1], f[2] = x[3], x[4], x[5]
    f[3], f[4], f[5] = dd0, dd1, dd2
    for i in range(6):
        for j in range(6):
            Fx[i, j] = 0.0
        Fu[i, 0] = 0.0
        Fu[i, 1] = 0.0
    Fx[0, 3] = 1.0
    Fx[1, 4] = 1.0
    Fx[2, 5] = 1.0
    for j in range(6):
        # d(b - (0, u_eff))/dx_j - dA/dx_j ddL
        if j < 3:
            o = 9 + 9 * j
            t0 = w[36 + j] - (w[o] * dd0 + w[o + 1] * dd1 + w[o + 2] * dd2)
            t1 = w[39 + j] - (w[o + 3] * dd0 + w[o + 4] * dd1 + w[o + 5] * dd2)
            t2 = w[42 + j] - (w[o + 6] * dd0 + w[o + 7] * dd1 + w[o + 8] * dd2)
        else:
            t0 = w[45 + j - 3]
            t1 = w[48 + j - 3]
            t2 = w[51 + j - 3]
            if j == 3:
                t1 -= dh0 / p[RHO1]
            else:
                t2 -= dh1 / p[RHO2]
        Fx[3, j] = i00 * t0 + i01 * t1 + i02 * t2
        Fx[4, j] = i10 * t0 + i11 * t1 + i12 * t2
        Fx[5, j] = i20 * t0 + i21 * t1 + i22 * t2
    Fu[3, 0], Fu[3, 1] = -i01, -i02
    Fu[4, 0], Fu[4, 1] = -i11, -i12
    Fu[5, 0], Fu[5, 1] = -i21, -i22


@njit(cache=True)
def crane_plant_step(x, u, p, fk, fp, dt, n_sub):
    """State after ``dt`` seconds with ``u`` held constant: classical RK4 on
    :func:`crane_plant_rhs` with ``n_sub`` equal substeps (allocation-free inner loop)."""
    h = dt / n_sub
    w = np.empty(57)
    xc = x.copy()
    xs = np.empty(6)
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    for _ in range(n_sub):
        crane_plant_rhs_into(xc, u, p, fk, fp, w, k1)
        for i in range(6):
            xs[i] = xc[i] + 0.5 * h * k1[i]
        crane_plant_rhs_into(xs, u, p, fk, fp, w, k2)
        for i in range(6):
            xs[i] = xc[i] + 0.5 * h * k2[i]
        crane_plant_rhs_into(xs, u, p, fk, fp, w, k3)
        for i in range(6):
            xs[i] = xc[i] + h * k3[i]
        crane_plant_rhs_into(xs, u, p, fk, fp, w, k4)
        for i in range(6):
            xc[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return xc


@njit(cache=True)
def crane_rest_lengths(load_x, load_z, p):
    """Rope lengths (L1, L2, L3) that hold the load at rest at (load_x, load_z): the flatness
    map (8) with zero acceleration. NaN where no such configuration exists (also where the
    map's vertical line through the load meets the pulley below the load)."""
    val = gen_flat_jet(load_x, load_z, 0.0, 0.0, p)[0]
    out = np.full(6, 0.0)
    out[0] = val[0]
    out[1] = val[1]
    out[2] = val[2]
    pos = gen_kinematics(out, p)[0]
    if not (abs(pos[0] - load_x) <= 1e-9 and abs(pos[1] - load_z) <= 1e-9):
        out[:3] = np.nan
    return out[:3].copy()


@njit(cache=True)
def crane_state_code(x, u, p, with_input):
    """0 if ``x`` is physical, else 1 + the index of the reason in
    :data:`CRANE_STATE_REASONS`; the slack-rope test (which needs ``u``) only runs when
    ``with_input`` is true."""
    l1, l2, l3 = x[0], x[1], x[2]
    ll = p[L_]
    if not (l1 > 0.0 and l2 > 0.0 and l3 > 0.0):
        return 1
    if not (l1 + l2 > ll and abs(l1 - l2) < ll):
        return 1
    if l1 * l1 + l2 * l2 >= ll * ll:
        return 2
    if with_input:
        t = crane_tensions(x, u, p)
        if not (np.isfinite(t[0]) and np.isfinite(t[1])):
            return 1
        if t[1] <= 0.0:
            return 3
    return 0


# --------------------------------------------------------------------------------------
# The kernels of the plant description (signatures in nmpc_gym.plants.spec)
# --------------------------------------------------------------------------------------
#: Scratch of the crane's kernels: A (9), dA (27), db/dL (9), db/d dL (9), b (3) where the
#: generated kernels write them (``gen_A_b_derivatives_into``'s layout, 57 floats), the rest
#: unused.
CRANE_WORK = 65


#: The tracked output: load position (x, z) of eq. (13) and its Jacobian (generated).
_crane_track = gen_position_into


@njit(cache=True)
def _crane_measure(x, p, y, H):
    """Motor encoders: ``(L1, L2 + L3, dL1, dL2 + dL3)``."""
    H[:, :] = 0.0
    y[0] = x[0]
    y[1] = x[1] + x[2]
    y[2] = x[3]
    y[3] = x[4] + x[5]
    H[0, 0] = 1.0
    H[1, 1] = H[1, 2] = 1.0
    H[2, 3] = 1.0
    H[3, 4] = H[3, 5] = 1.0


@njit(cache=True)
def _crane_penalty(x, p, pen, w, r, J):
    """The pushing-rope margin ``(L1^2 + L2^2 - limit l^2) / l^2`` beyond zero."""
    r[0] = 0.0
    for j in range(6):
        J[0, j] = 0.0
    if pen[0] <= 0.0:
        return
    sw = math.sqrt(pen[0])
    l2 = p[L_] * p[L_]
    c = (x[0] * x[0] + x[1] * x[1] - pen[1] * l2) / l2
    if c > 0.0:
        r[0] = sw * c
        J[0, 0] = sw * 2.0 * x[0] / l2
        J[0, 1] = sw * 2.0 * x[1] / l2


@njit(cache=True)
def _crane_friction_acting(x, ud, p, fk, fp, out):
    w1, w2 = winch_speeds(x, p)
    out[0] = fk(w1, fp, 0)[0]
    out[1] = fk(w2, fp, 1)[0]


@njit(cache=True)
def _crane_check(x, ud, p, fk, fp, limits, pos):
    """The status code of :func:`_crane_status`; where the geometry exists, the load
    position is written into ``pos`` (2,), else ``pos`` is NaN."""
    pos[0] = pos[1] = np.nan
    code = crane_state_code(x, ud, p, False)
    if code != 0:
        return code
    q, jac, quad, ang = gen_kinematics(x, p)
    pos[0], pos[1] = q[0], q[1]
    f = np.empty(6)
    crane_plant_rhs_into(x, ud, p, fk, fp, np.empty(57), f)
    xdd = quad[0] + jac[0, 0] * f[3] + jac[0, 1] * f[4] + jac[0, 2] * f[5]
    zdd = quad[1] + jac[1, 0] * f[3] + jac[1, 1] * f[4] + jac[1, 2] * f[5]
    t3 = -math.sin(ang[0]) * xdd + math.cos(ang[0]) * (zdd + p[G])
    if not math.isfinite(t3):
        return 1
    if not t3 > 0.0:
        return 3
    if not (limits[0] <= pos[0] <= limits[1] and limits[2] <= pos[1] <= limits[3]):
        return 4
    return 0


@njit(cache=True)
def _crane_status(x, ud, p, fk, fp, limits):
    """Codes of :data:`CRANE_STATE_REASONS` plus 4 (``load_out_of_workspace``: the load
    outside the box ``limits = (x_min, x_max, z_min, z_max)``); the slack-rope test uses
    T3 with the torques acting, friction included."""
    return _crane_check(x, ud, p, fk, fp, limits, np.empty(2))


@njit(cache=True)
def _crane_observe(kern, x, ud, p, fk, fp, limits, w, yt, C, ym, H, fr):
    """:func:`_crane_status`, the load position, the encoders and the winch friction in one
    pass, sharing one evaluation of the kinematics (``C`` is not filled: the env does not
    need the tracked output's Jacobian)."""
    w1, w2 = winch_speeds(x, p)
    fr[0] = fk(w1, fp, 0)[0]
    fr[1] = fk(w2, fp, 1)[0]
    ym[0] = x[0]
    ym[1] = x[1] + x[2]
    ym[2] = x[3]
    ym[3] = x[4] + x[5]
    code = _crane_check(x, ud, p, fk, fp, limits, yt)
    if not (math.isfinite(yt[0]) and math.isfinite(yt[1])):  # no load position computed
        _crane_track(x, p, w, yt, C)  # may be NaN without a geometry: the env handles it
    return code


#: Margin by which the cosines of the rope triangle's angles must stay inside (-1, 1) for
#: :func:`crane_has_rope_geometry` (the kinematics divide by their sines).
_GEOMETRY_MARGIN = 1e-9


@njit(cache=True)
def crane_has_rope_geometry(l1, l2, p):
    """Whether the rope lengths ``L1``, ``L2`` span the triangle A-P-B with side
    ``l = |AP|`` (both positive, strict triangle inequalities, the angles' cosines
    ``gamma``, ``beta`` inside (-1, 1) by :data:`_GEOMETRY_MARGIN`): where the kinematics
    (:func:`gen_kinematics`) are defined; false for any non-finite length."""
    ll = p[L_]
    if not (l1 > 0.0 and l2 > 0.0 and l1 + l2 > ll and abs(l1 - l2) < ll):
        return False
    cos_gamma = (ll * ll - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    cos_beta = (ll * ll + l2 * l2 - l1 * l1) / (2.0 * ll * l2)
    bound = 1.0 - _GEOMETRY_MARGIN
    return abs(cos_gamma) < bound and abs(cos_beta) < bound


#: Reference columns the crane's feedforward reads (geometry-only quantities of a planned
#: move: the flat output's acceleration and the planned rope lengths, rates, accelerations).
CRANE_FEEDFORWARD_COLUMNS = ("L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2", "ddL3",
                             "ddx", "ddz")


def crane_feedforward(params: CraneParams, rows, columns) -> np.ndarray:
    """Frictionless flatness torques (eq. 8, 11) of planned reference rows, from ``params``.

    With the rope angles ``theta`` and ``gamma`` of the planned lengths (eq. 12), the
    load's planned acceleration ``(x'', z'')`` and the planned rope accelerations::

        T3 = m ((z'' + g) cos(theta) - x'' sin(theta)),   T1 = 2 cos(gamma) T3
        u1 = T1 rho1 - J1 / rho1 ddL1,    u2 = T3 rho2 - J2 / rho2 (ddL2 + ddL3)

    The reference rows carry only what the planner knows from the geometry; the load mass
    and the winch inertias are the caller's own (nominal) values. A row whose planned
    ``L1``, ``L2`` admit no rope triangle A-P-B (:func:`crane_has_rope_geometry`: e.g. a
    zero rope length, as in an all-zero reference) has no rope angles and gets NaN torques.

    :param rows: reference rows, shape (N, n_ref).
    :param columns: their column names (must include :data:`CRANE_FEEDFORWARD_COLUMNS`).
    :returns: torques (N, 2) [N*m].
    """
    idx = _feedforward_index(columns)
    rows = np.ascontiguousarray(np.atleast_2d(np.asarray(rows, dtype=np.float64)))
    return _feedforward_rows(rows, idx, params.as_array())


@njit(cache=True)
def _feedforward_rows(rows, idx, p):
    """:func:`crane_feedforward` over rows; ``idx`` the columns of
    :data:`CRANE_FEEDFORWARD_COLUMNS`."""
    out = np.empty((rows.shape[0], 2))
    x = np.zeros(6)
    for i in range(rows.shape[0]):
        x[0], x[1], x[2] = rows[i, idx[0]], rows[i, idx[1]], rows[i, idx[2]]
        if not crane_has_rope_geometry(x[0], x[1], p):  # no rope angles: no torques
            out[i, 0] = out[i, 1] = np.nan
            continue
        ang = gen_kinematics(x, p)[3]
        ddx, ddz = rows[i, idx[9]], rows[i, idx[10]]
        t3 = p[M] * ((ddz + p[G]) * math.cos(ang[0]) - ddx * math.sin(ang[0]))
        t1 = 2.0 * ang[3] * t3
        out[i, 0] = t1 * p[RHO1] - p[J1] / p[RHO1] * rows[i, idx[6]]
        out[i, 1] = t3 * p[RHO2] - p[J2] / p[RHO2] * (rows[i, idx[7]] + rows[i, idx[8]])
    return out


# --------------------------------------------------------------------------------------
# Python wrapper
# --------------------------------------------------------------------------------------
def _vector(name: str, value, n: int) -> np.ndarray:
    return as_vector(name, value, n)


def _friction_array(friction) -> tuple:
    """``(kernel, array)`` of a winch friction model; ``None``: no friction model."""
    from nmpc_gym.models.friction import check_friction_model, friction_arrays, no_friction

    model = check_friction_model("friction", friction, 2)
    return no_friction(2) if model is None else friction_arrays(model)


class CraneModel:
    """The 2D crane model (eq. 16) with validation around the compiled kernels.

    Parameters
    ----------
    params:
        Crane parameters; the paper's model by default.
    """

    nx = 6
    nu = 2
    ny = 4
    state_names = ("L1", "L2", "L3", "dL1", "dL2", "dL3")
    input_names = ("u1", "u2")
    output_names = ("L1", "L2+L3", "dL1", "dL2+dL3")
    reasons = CRANE_STATE_REASONS

    def __init__(self, params: CraneParams | None = None):
        if params is None:
            params = CraneParams()
        if not isinstance(params, CraneParams):
            raise TypeError(f"params must be a CraneParams, got {type(params).__name__}")
        self.params = params
        self._p = params.as_array()

    @property
    def p(self) -> np.ndarray:
        """The packed parameters for the kernels (a copy), shape (9,)."""
        return self._p.copy()

    # dynamics ------------------------------------------------------------------------
    def f(self, x, u) -> np.ndarray:
        """``dx/dt`` of eq. (16), shape (6,)."""
        return crane_f(_vector("x", x, 6), _vector("u", u, 2), self._p)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``(df/dx (6, 6), df/du (6, 2))``."""
        return crane_jacobians(_vector("x", x, 6), _vector("u", u, 2), self._p)

    def plant_rhs(self, x, u, friction=None) -> np.ndarray:
        """``dx/dt`` with winch friction (see :func:`crane_plant_rhs`), shape (6,)."""
        return crane_plant_rhs(
            _vector("x", x, 6), _vector("u", u, 2), self._p, *_friction_array(friction)
        )

    def plant_step(
        self, x, u, dt: float, n_sub: int = 1, friction=None
    ) -> np.ndarray:
        """One zero-order-hold step of ``dt`` seconds (RK4, ``n_sub`` substeps)."""
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        if int(n_sub) != n_sub or n_sub < 1:
            raise ValueError(f"n_sub must be an integer >= 1, got {n_sub}")
        return crane_plant_step(
            _vector("x", x, 6), _vector("u", u, 2), self._p, *_friction_array(friction),
            dt, int(n_sub),
        )

    # outputs and kinematics ----------------------------------------------------------
    @staticmethod
    def output_matrix() -> np.ndarray:
        """``C`` with ``y = C x``, shape (4, 6)."""
        c = np.zeros((4, 6))
        c[0, 0] = 1.0
        c[1, 1] = c[1, 2] = 1.0
        c[2, 3] = 1.0
        c[3, 4] = c[3, 5] = 1.0
        return c

    def output(self, x) -> np.ndarray:
        """Measured output ``(L1, L2 + L3, dL1, dL2 + dL3)``, shape (4,)."""
        x = _vector("x", x, 6)
        return np.array([x[0], x[1] + x[2], x[3], x[4] + x[5]])

    def load_position(self, x) -> np.ndarray:
        """Load position (x, z) [m], shape (2,)."""
        return crane_load_position(_vector("x", x, 6), self._p)

    def load_velocity(self, x) -> np.ndarray:
        """Load velocity [m/s], shape (2,)."""
        return crane_load_velocity(_vector("x", x, 6), self._p)

    def rope_angle(self, x) -> float:
        """Rope angle theta [rad] (see :func:`crane_rope_angle`)."""
        return float(crane_rope_angle(_vector("x", x, 6), self._p))

    def tensions(self, x, u) -> np.ndarray:
        """Rope tensions (T1, T3) [N], shape (2,)."""
        return crane_tensions(_vector("x", x, 6), _vector("u", u, 2), self._p)

    # rest states -----------------------------------------------------------------------
    def rest_state(self, load_xz) -> np.ndarray:
        """State holding the load at rest at ``load_xz = (x, z)``: rope lengths of the
        flatness map (8) with zero acceleration, zero rates.

        Raises
        ------
        ValueError
            If no physical configuration holds the load there (e.g. beyond the boom tip
            or point A horizontally, or above the pulley).
        """
        xz = _vector("load_xz", load_xz, 2)
        lengths = crane_rest_lengths(xz[0], xz[1], self._p)
        x = np.zeros(6)
        x[:3] = lengths
        reason = None if np.all(np.isfinite(lengths)) else "geometry_infeasible"
        if reason is None:
            reason = self.check_state(x, self.static_input(x))
        if reason is not None:
            a, tip = self.params.point_a, self.params.point_p
            raise ValueError(
                f"the load cannot be held at rest at (x, z) = ({xz[0]:g}, {xz[1]:g}) m: "
                f"{reason}; x must lie strictly between point A (x = {a[0]:.4f} m) and the "
                f"boom tip (x = {tip[0]:.4f} m) and the load below the pulley"
            )
        return x

    def static_input(self, x) -> np.ndarray:
        """Torques ``(T1 rho1, T3 rho2)`` of the static tensions ``T3 = m g cos(theta)``,
        ``T1 = 2 cos(gamma) T3`` of the rope configuration in ``x`` (rates ignored). At a
        rest state (theta = 0, zero rates) they keep the load at rest."""
        x = _vector("x", x, 6)
        ang = gen_kinematics(x, self._p)[3]
        pr = self.params
        t3 = pr.m * pr.g * math.cos(ang[0])
        return np.array([2.0 * ang[3] * t3 * pr.rho1, t3 * pr.rho2])

    def check_state(self, x, u=None) -> str | None:
        """``None`` if ``x`` (and, when given, ``u``) is physical, else a reason from
        :data:`CRANE_STATE_REASONS` (``"rope_slack"`` is only tested when ``u`` is given)."""
        x = _vector("x", x, 6)
        if u is None:
            code = crane_state_code(x, np.zeros(2), self._p, False)
        else:
            code = crane_state_code(x, _vector("u", u, 2), self._p, True)
        return None if code == 0 else CRANE_STATE_REASONS[code - 1]


def crane_rest_split(L1: float, total: float, params: CraneParams | None = None) -> float:
    """Rope length ``L2`` of the rest geometry for a given ``L1`` (``L3 = total - L2``).

    At rest the rope BC hangs vertically, ``theta(L1, L2) = 0`` (theta from the cosine
    theorem (12), ``theta = pi - (2 gamma + alpha - beta)``), which fixes ``L2`` for a
    given ``L1`` whatever the load. Solved by Brent's method on
    ``l - L1 < L2 < sqrt(l^2 - L1^2)`` (triangle A-P-B exists, rope L1 pulls).

    Raises
    ------
    ValueError
        If no rest geometry exists for ``L1`` or the resulting ``L3 = total - L2 <= 0``.
    """
    from scipy.optimize import brentq

    params = CraneParams() if params is None else params
    p = params.as_array()
    ll = params.l
    lo = ll - L1 if L1 < ll else 0.0
    hi_sq = ll * ll - L1 * L1
    if not (L1 > 0 and hi_sq > 0):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m (need 0 < L1 < l = {ll})")
    hi = math.sqrt(hi_sq)
    eps = 1e-9 * ll
    x = np.zeros(6)
    x[0] = L1

    def theta(L2: float) -> float:
        x[1] = L2
        x[2] = 1.0
        return float(crane_rope_angle(x, p))

    a, b = lo + eps, hi - eps
    if not (a < b) or not (theta(a) > 0.0 > theta(b)):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m")
    L2 = brentq(theta, a, b, xtol=1e-13, rtol=1e-12)
    if not total - L2 > 0:
        raise ValueError(
            f"measured L2 + L3 = {total:g} m is shorter than the rest L2 = {L2:g} m"
        )
    return float(L2)


#: Gains of the crane's holding safe action on the winch coordinates ``l = (L1, L2 + L3)``:
#: stiffness [N*m/m] and damping [N*m*s/m] (those of the ``flatness-pd`` baseline).
CRANE_HOLD_GAINS = (2.5, 0.25)
#: The crane's input limits (u_low, u_high) [N*m].
CRANE_LIMITS = ((-0.025, -0.025), (0.035, 0.075))


def _crane_safe_input(params: CraneParams, x, x_hold=None) -> np.ndarray:
    """Hold the ropes where holding began: the winch torques of the static rope tensions
    of the current configuration plus PD feedback of the winch coordinates
    ``l = (L1, L2 + L3)`` towards ``x_hold``'s (a positive torque reels in, so a rope
    longer than held gets more torque), within the torque limits. Against a constant
    input disturbance ``d`` the ropes settle ``d / K_p`` from the held lengths (0.6 mm
    for the largest default offset)."""
    x = np.asarray(x, dtype=np.float64)
    xh = x if x_hold is None else np.asarray(x_hold, dtype=np.float64)
    if not (np.isfinite(x).all() and np.isfinite(xh).all()
            and crane_has_rope_geometry(float(x[0]), float(x[1]), params.as_array())):
        raise ValueError(f"no crane holding input without a rope geometry: x = {x!r}, "
                         f"x_hold = {xh!r} (need 0 < L1, L2 spanning the triangle A-P-B)")
    kp, kd = CRANE_HOLD_GAINS
    u = np.asarray(CraneModel(params).static_input(x), dtype=np.float64)
    u[0] += kp * (x[0] - xh[0]) + kd * x[3]
    u[1] += kp * ((x[1] + x[2]) - (xh[1] + xh[2])) + kd * (x[4] + x[5])
    return np.clip(u, CRANE_LIMITS[0], CRANE_LIMITS[1])


@njit(cache=True)
def _initial_input_rows(rows, idx, p, fk, fp):
    """:func:`_crane_initial_input` in one compiled pass: the flatness torques minus the
    friction at the planned winch speeds."""
    u = _feedforward_rows(rows, idx, p)
    for i in range(rows.shape[0]):
        w1 = rows[i, idx[3]] / p[RHO1]
        w2 = (rows[i, idx[4]] + rows[i, idx[5]]) / p[RHO2]
        u[i, 0] -= fk(w1, fp, 0)[0]
        u[i, 1] -= fk(w2, fp, 1)[0]
    return u


@njit(cache=True)
def _crane_initial_input_kernel(x0, rows, idx, p, fk, fp, out):
    """:func:`_crane_initial_input` as the spec's ``initial_input_kernel`` (``idx``: the
    positions of :data:`CRANE_FEEDFORWARD_COLUMNS`)."""
    out[:, :] = _initial_input_rows(rows, idx, p, fk, fp)


#: ``columns -> idx`` of :data:`CRANE_FEEDFORWARD_COLUMNS` and ``fk -> bound kernel``:
#: the controller calls the initial approximation every sample with the same columns and
#: friction kernel.
_COLUMN_INDEX: dict[tuple, np.ndarray] = {}
_BOUND_INITIAL_INPUT: dict[object, object] = {}


def _feedforward_index(columns) -> np.ndarray:
    key = tuple(columns)
    idx = _COLUMN_INDEX.get(key)
    if idx is None:
        c = {name: i for i, name in enumerate(key)}
        missing = [n for n in CRANE_FEEDFORWARD_COLUMNS if n not in c]
        if missing:
            raise ValueError(f"the crane's feedforward needs the reference columns {missing}")
        idx = np.array([c[n] for n in CRANE_FEEDFORWARD_COLUMNS], dtype=np.int64)
        if len(_COLUMN_INDEX) < 64:
            _COLUMN_INDEX[key] = idx
    return idx


def _crane_initial_input(params: CraneParams, fk, fp, x0, rows, columns) -> np.ndarray:
    """Flatness torques of the planned move from ``params``, minus the friction torques at
    the planned winch speeds (friction acts with the motor torque)."""
    idx = _feedforward_index(columns)
    # fresh, writable, C-ordered float64 copies: the bound kernel does not check its
    # argument types (a read-only view would be another type)
    rows = np.array(np.atleast_2d(rows), dtype=np.float64, order="C")
    fp = np.array(fp, dtype=np.float64, order="C")
    args = (rows, idx, params.as_array(), fk, fp)
    fn = _BOUND_INITIAL_INPUT.get(fk)
    if fn is None:  # specialised to the friction kernel, without per-call dispatch
        fn = _BOUND_INITIAL_INPUT[fk] = bind(_initial_input_rows, *args, label="crane")
    return fn(*args)


def _crane_estimate_state(params: CraneParams, y, x_guess=None) -> np.ndarray:
    """``L1``, ``dL1`` from ``y``; ``L2``, ``dL2`` (not measured apart from ``L3``) from
    ``x_guess`` (the planned state) when given, else the rest geometry and 0."""
    y = np.asarray(y, dtype=np.float64)
    x = np.zeros(6)
    x[0] = y[0]
    x[3] = y[2]
    if x_guess is not None:
        guess = np.asarray(x_guess, dtype=np.float64)
        x[1] = guess[1]
        x[4] = guess[4]
    else:
        x[1] = crane_rest_split(y[0], y[1], params)
    x[2] = y[1] - x[1]
    x[5] = y[3] - x[4]
    if not x[2] > 0:
        raise ValueError(f"x_guess gives L3 = {x[2]:g} m <= 0 for the measured L2 + L3")
    return x


def _crane_constraint_excess(params: CraneParams, states, errors) -> np.ndarray:
    """Per-step excess of the pushing-rope margin over 0.98 (<= 0: satisfied)."""
    states = np.atleast_2d(states)
    return (states[:, 0] ** 2 + states[:, 1] ** 2) / params.l**2 - 0.98


def _build_spec():
    from nmpc_gym.plants.spec import PlantKernels, PlantSpec

    return PlantSpec(
        name="crane",
        description="small 2D cable crane, eq. (12)-(16), with winch friction",
        params_cls=CraneParams,
        state_names=CraneModel.state_names,
        state_units=("m", "m", "m", "m/s", "m/s", "m/s"),
        input_names=CraneModel.input_names,
        input_units=("N*m", "N*m"),
        output_names=CraneModel.output_names,
        output_units=("m", "m", "m/s", "m/s"),
        tracked_names=("x", "z"),
        tracked_units=("m", "m"),
        u_low=CRANE_LIMITS[0],
        u_high=CRANE_LIMITS[1],
        kernels=PlantKernels(
            rhs=crane_plant_rhs_into, rhs_jac=crane_plant_rhs_jacobians_into, step=crane_plant_step,
            track=_crane_track,
            measure=_crane_measure, penalty=_crane_penalty,
            friction_acting=_crane_friction_acting, status=_crane_status,
            observe=_crane_observe,
        ),
        work_size=CRANE_WORK,
        n_penalty=1,
        termination_reasons=CRANE_STATE_REASONS + ("load_out_of_workspace",),
        plant_friction=default_winch_friction,
        controller_friction=lambda: default_winch_friction(0.02),
        safe_input=_crane_safe_input,
        initial_input=_crane_initial_input,
        initial_input_kernel=_crane_initial_input_kernel,
        initial_input_columns=CRANE_FEEDFORWARD_COLUMNS,
        estimate_state=_crane_estimate_state,
        # the 1:80 model's ropes are at most about 1 m long and move at cm/s: beyond 5 m or
        # 10 m/s a state is an artefact of a singular geometry (L1 -> 0), not a crane
        state_bounds=(5.0, 5.0, 5.0, 10.0, 10.0, 10.0),
        state_guess_columns=("L1", "L2", "L3", "dL1", "dL2", "dL3"),
        penalty_limit_description="pushing-rope margin (L1^2 + L2^2) / l^2 (pushes at 1)",
        constraint=("pushing_rope_margin", "-", "(L1^2 + L2^2) / l^2 >= 0.98 (pushes at 1)"),
        constraint_excess=_crane_constraint_excess,
        # rope lengths 1e5, rates 1e3: `nmpc-gym tune --stage weights` on the
        # default scenario's training seeds 1000-1007 (reports/tuning_weights.json; the
        # first release's 1e4 / 1e2, scale 0.1 there, let the load drift where the ropes'
        # geometry magnifies small rope-length errors, e.g. L1 of a few cm)
        nmpc_defaults=dict(
            horizon=10,
            output_weight=(1e6, 1e6), terminal_output_weight=(1e6, 1e6),
            state_weight=(1e5, 1e5, 1e5, 1e3, 1e3, 1e3),
            terminal_state_weight=(1e5, 1e5, 1e5, 1e3, 1e3, 1e3),
            input_weight=(1e2, 1e2), penalty_weight=1e4, penalty_limit=0.98,
        ),
        estimator_defaults=dict(
            q_state=(1e-5, 1e-4, 1e-4, 1e-3, 3e-4, 3e-4), q_disturbance=(1e-4, 1e-4),
            q_disturbance_rate=(3e-4, 3e-4), r=(1e-4, 1e-4, 2e-3, 2e-3),
            p0_state=(1e-3, 5e-3, 5e-3, 0.01, 0.01, 0.01), p0_disturbance=(1e-3, 1.5e-3),
            p0_disturbance_rate=(2e-4, 3e-4), n_sub=1, disturbance_model="constant_plus_linear",
        ),
        # the load mass is what a crane does not know (a new load every lift); R adapts
        # with a memory of about 1 / 0.005 samples = 1 s, from a cautious start at 8x the
        # documented noise (chosen by `nmpc-gym tune` on the default scenario's
        # training seeds 1000-1007, with the state weights above; reports/tuning.json)
        adaptive_estimator=dict(
            estimated_params=("m",), q_params=(1e-3,), p0_params=(0.05,),
            param_bounds=((0.03, 0.4),), adaptive_noise=0.005, noise_bounds=(0.5, 10.0),
            initial_noise_scale=8.0,
        ),
        symbolic="nmpc_gym.plants.casadi_forms:crane",
    )


#: The crane's plant description (registered as ``"crane"``).
CRANE_SPEC = _build_spec()

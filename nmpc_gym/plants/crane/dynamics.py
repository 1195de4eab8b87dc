"""The crane's dynamics (:mod:`nmpc_gym.plants.crane.model`): eq. (16) without friction
and its exact Jacobians (eq. 7), the rope tensions, the plant with winch friction (its
``rhs``, ``rhs_jac`` and RK4 ``step`` kernels), the physical-state test and the other
compiled kernels of the plant description (signatures in :mod:`nmpc_gym.plants.spec`).

The kernels take plain float64 arrays: the state (6,), the input (2,), the parameters
``p = CraneParams.as_array()`` (9,) and, for the plant, the winch friction model's kernel
and array ``fk, fp`` (:func:`nmpc_gym.models.friction.friction_arrays`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym.models.friction import friction_torque
from nmpc_gym.plants.crane._generated import (
    gen_A_b,
    gen_A_b_derivatives,
    gen_A_b_derivatives_into,
    gen_A_b_into,
    gen_kinematics,
    gen_position_into,
)
from nmpc_gym.plants.crane.kinematics import crane_winch_velocity, winch_speeds
from nmpc_gym.plants.crane.params import L_, RHO1, RHO2, G, M

__all__ = [
    "CRANE_STATE_REASONS",
    "CRANE_WORK",
    "crane_f",
    "crane_jacobians",
    "crane_plant_rhs",
    "crane_plant_rhs_into",
    "crane_plant_rhs_jacobians_into",
    "crane_plant_step",
    "crane_state_code",
    "crane_tensions",
]


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
def _adjugate3(A):
    """Adjugate entries (row-major) and determinant of a 3x3 matrix, as scalars."""
    return _adjugate9(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1],
                      A[2, 2])


@njit(cache=True, no_cfunc_wrapper=True)
def _inv3(a):
    """Inverse of a 3x3 matrix (adjugate over determinant)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22, det = _adjugate3(a)
    inv = np.empty((3, 3))
    inv[0, 0], inv[0, 1], inv[0, 2] = c00 / det, c01 / det, c02 / det
    inv[1, 0], inv[1, 1], inv[1, 2] = c10 / det, c11 / det, c12 / det
    inv[2, 0], inv[2, 1], inv[2, 2] = c20 / det, c21 / det, c22 / det
    return inv


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


#: Reasons :meth:`CraneModel.check_state` can return, indexed by :func:`crane_state_code`
#: minus one:
#:
#: - ``"geometry_infeasible"``: a non-positive rope length, or the triangle A-P-B does not
#:   exist (``|L1 - L2| >= l`` or ``L1 + L2 <= l``), or the model is not finite there;
#: - ``"rope_pushing"``: rope L1 would have to push, ``T1 <= 0``, i.e. ``gamma >= pi/2``,
#:   i.e. ``L1^2 + L2^2 >= l^2``;
#: - ``"rope_slack"``: rope L2/L3 would have to push, ``T3 <= 0`` (needs the input).
CRANE_STATE_REASONS = ("geometry_infeasible", "rope_pushing", "rope_slack")


@njit(cache=True, no_cfunc_wrapper=True)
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


#: Scratch of the crane's kernels: A (9), dA (27), db/dL (9), db/d dL (9), b (3) where the
#: generated kernels write them (``gen_A_b_derivatives_into``'s layout, 57 floats), the rest
#: unused.
CRANE_WORK = 65


#: The tracked output: load position (x, z) of eq. (13) and its Jacobian (generated).
_crane_track = gen_position_into


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
def _crane_friction_acting(x, ud, p, fk, fp, out):
    w1, w2 = winch_speeds(x, p)
    out[0] = fk(w1, fp, 0)[0]
    out[1] = fk(w2, fp, 1)[0]


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True)
def _crane_status(x, ud, p, fk, fp, limits):
    """Codes of :data:`CRANE_STATE_REASONS` plus 4 (``load_out_of_workspace``: the load
    outside the box ``limits = (x_min, x_max, z_min, z_max)``); the slack-rope test uses
    T3 with the torques acting, friction included."""
    return _crane_check(x, ud, p, fk, fp, limits, np.empty(2))


@njit(cache=True, no_cfunc_wrapper=True)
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

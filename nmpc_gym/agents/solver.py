"""Compiled solver of the NMPC's finite-horizon optimal control problem (paper, eq. 1-4).

The problem, for a horizon of ``N`` samples of length ``T``::

    min_U  sum_{i=0}^{N-1} L_i(x_i, u_i) + Phi(x_N)
    s.t.   x_{i+1} = phi(x_i, u_i) = x_i + T f_c(x_i, w(x_i, u_i + d_i))      (eq. 4)
           u_lo <= u_i <= u_hi,  x_0 given

with the output-tracking cost of Section 1 plus state penalties::

    2 L_i = |y_d,i - g(x_i)|^2_Q + |x_i - x_d,i|^2_S + |u_i - u_r,i|^2_R + |r_pen(x_i)|^2
    2 Phi = |y_d,N - g(x_N)|^2_QN + |x_N - x_d,N|^2_SN + |r_pen(x_N)|^2

(``Q``, ``S``, ``R`` diagonal; ``r_pen`` the residuals of the state-constraint penalties).
``f_c`` is the plant model's dynamics, ``w`` adds the controller's estimate of the input
disturbance ``d_i`` and its friction model (``fp``) the way the plant does (the models'
``*_plant_rhs``), so the optimised ``u`` is the input to apply: friction and disturbance
compensation are fed forward into every control of the horizon, the first included
(design step 5).

The inner loops run without heap allocation: the functions below :func:`solve_ocp` write
into work arrays it allocates once per solve (``cw`` crane scratch, ``f``/``Fx``/``Fu``
dynamics and Jacobians, ...), passed explicitly: bundling them in a tuple would make
every call copy and reference-count all of them.

Methods (``method`` argument):

- ``METHOD_GRADIENT`` (0): projected steepest descent;
- ``METHOD_CG`` (1): the paper's method, projected nonlinear conjugate gradients
  (Polak-Ribiere+ on the free variables, restart with steepest descent when the direction
  is not a descent direction, when its line search fails, and every ``N * n_u``
  iterations);
- ``METHOD_GAUSS_NEWTON`` (2, default): projected Gauss-Newton (Bertsekas' projected Newton
  with the Gauss-Newton Hessian of the condensed problem): the bounds that are active with
  the gradient pushing outwards are fixed, the Newton system is solved on the free
  variables only, and the step is projected.

All three compute the gradient by the adjoint recursion of eq. (3)::

    lambda_N = dPhi/dx_N,  lambda_i = dL_i/dx_i + A_i^T lambda_{i+1},
    dJ/du_i = dL_i/du_i + B_i^T lambda_{i+1}

and use a projected backtracking line search with the sufficient-decrease rule
``J(U(a)) <= J(U) + sigma g^T (U(a) - U)``.

Plants (``plant`` argument): :data:`PLANT_ARM`, :data:`PLANT_CRANE`,
:data:`PLANT_MOBILE_ROBOT`, and :data:`PLANT_LINEAR` (``f_c = A x + B u`` with
``p = (A.ravel(), B.ravel())``, for tests against LQR).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym.models._crane_generated import gen_position_into
from nmpc_gym.models.arm import _alphas, arm_plant_accel, arm_plant_rhs_jacobians_into
from nmpc_gym.models.crane import crane_plant_rhs_into, crane_plant_rhs_jacobians_into
from nmpc_gym.models.mobile_robot import (
    robot_realised_speed,
    robot_realised_speed_and_derivative,
)

PLANT_ARM = 0
PLANT_CRANE = 1
PLANT_MOBILE_ROBOT = 2
PLANT_LINEAR = 3

METHOD_GRADIENT = 0
METHOD_CG = 1
METHOD_GAUSS_NEWTON = 2
METHODS = {"gradient": METHOD_GRADIENT, "cg": METHOD_CG, "gauss-newton": METHOD_GAUSS_NEWTON}

STATUS_CONVERGED = 0
STATUS_MAX_ITERATIONS = 1
STATUS_TIME_BUDGET = 2
STATUS_FAILED = 3
STATUS_STALLED = 4
STATUS_NAMES = ("converged", "max-iterations", "time-budget", "failed", "stalled")

ARMIJO_SIGMA = 1e-4
#: LLVM fast-math flags for the dense accumulations: reassociation and contraction (FMA)
#: only; NaN and inf keep their IEEE meaning, so failed evaluations are still detected.
_FAST = {"reassoc", "contract", "nsz", "arcp"}
MAX_BACKTRACKS = 30


# ------------------------------------------------------------------------- plant pieces
CRANE_WORK = 65  # A (9), b (3), dA (27), db/dL (9), db/d dL (9), position (2), d pos/dL (6)


@njit(cache=True, inline="always")
def _rhs(plant, x, ud, p, fp, cw, f):
    """Continuous dynamics with the controller's friction at ``ud = u + d``, into ``f``."""
    if plant == PLANT_ARM:
        a1, a2, a3, a4, a5 = _alphas(p)
        f[0] = x[2]
        f[1] = x[3]
        f[2], f[3] = arm_plant_accel(x[0], x[1], x[2], x[3], ud[0], ud[1],
                                     a1, a2, a3, a4, a5, fp)
    elif plant == PLANT_CRANE:
        crane_plant_rhs_into(x, ud, p, fp, cw[0:9].reshape((3, 3)), cw[9:12], f)
    elif plant == PLANT_MOBILE_ROBOT:
        v = robot_realised_speed(ud[0], fp, 0)
        w = robot_realised_speed(ud[1], fp, 1)
        f[0] = v * math.cos(x[2])
        f[1] = v * math.sin(x[2])
        f[2] = w
    else:
        nx = x.shape[0]
        nu = ud.shape[0]
        for i in range(nx):
            acc = 0.0
            for j in range(nx):
                acc += p[i * nx + j] * x[j]
            for j in range(nu):
                acc += p[nx * nx + i * nu + j] * ud[j]
            f[i] = acc


@njit(cache=True, inline="always")
def _rhs_jac(plant, x, ud, p, fp, cw, f, Fx, Fu):
    """Dynamics into ``f`` and their exact Jacobians into ``Fx``, ``Fu``."""
    if plant == PLANT_ARM:
        arm_plant_rhs_jacobians_into(x, ud, p, fp, f, Fx, Fu)
    elif plant == PLANT_CRANE:
        crane_plant_rhs_jacobians_into(
            x, ud, p, fp, cw[0:9].reshape((3, 3)), cw[9:12], cw[12:39].reshape((3, 3, 3)),
            cw[39:48].reshape((3, 3)), cw[48:57].reshape((3, 3)), f, Fx, Fu,
        )
    elif plant == PLANT_MOBILE_ROBOT:
        v, dv = robot_realised_speed_and_derivative(ud[0], fp, 0)
        w, dw = robot_realised_speed_and_derivative(ud[1], fp, 1)
        c, s_ = math.cos(x[2]), math.sin(x[2])
        f[0], f[1], f[2] = v * c, v * s_, w
        Fx[:, :] = 0.0
        Fx[0, 2] = -v * s_
        Fx[1, 2] = v * c
        Fu[:, :] = 0.0
        Fu[0, 0] = c * dv
        Fu[1, 0] = s_ * dv
        Fu[2, 1] = dw
    else:
        nx = x.shape[0]
        nu = ud.shape[0]
        _rhs(plant, x, ud, p, fp, cw, f)
        for i in range(nx):
            for j in range(nx):
                Fx[i, j] = p[i * nx + j]
            for j in range(nu):
                Fu[i, j] = p[nx * nx + i * nu + j]


@njit(cache=True, inline="always")
def _euler_into(plant, x, u, d, p, fp, T, cw, ud, f, out):
    """``out = x + T f(x, u + d)`` (eq. 4)."""
    for k in range(u.shape[0]):
        ud[k] = u[k] + d[k]
    _rhs(plant, x, ud, p, fp, cw, f)
    for i in range(x.shape[0]):
        out[i] = x[i] + T * f[i]


@njit(cache=True, inline="always")
def _euler_jac_into(plant, x, u, d, p, fp, T, cw, ud, f, Fx, Fu, out, A, B):
    """Euler step into ``out`` and its Jacobians ``A = I + T Fx``, ``B = T Fu``."""
    for k in range(u.shape[0]):
        ud[k] = u[k] + d[k]
    _rhs_jac(plant, x, ud, p, fp, cw, f, Fx, Fu)
    nx = x.shape[0]
    for i in range(nx):
        out[i] = x[i] + T * f[i]
        for j in range(nx):
            A[i, j] = T * Fx[i, j]
        A[i, i] += 1.0
        for j in range(u.shape[0]):
            B[i, j] = T * Fu[i, j]


@njit(cache=True)
def euler_step(plant, x, u, d, p, fp, T):
    """Prediction model of eq. (4): ``x + T f_c(x, w(x, u + d))``."""
    out = np.empty(x.shape[0])
    _euler_into(plant, x, u, d, p, fp, T, np.empty(CRANE_WORK), np.empty(u.shape[0]),
                np.empty(x.shape[0]), out)
    return out


@njit(cache=True)
def euler_step_jacobians(plant, x, u, d, p, fp, T):
    """``(x_next, A, B)`` with ``A = d x_next / dx``, ``B = d x_next / du`` (exact)."""
    nx, nu = x.shape[0], u.shape[0]
    out = np.empty(nx)
    A = np.empty((nx, nx))
    B = np.empty((nx, nu))
    _euler_jac_into(plant, x, u, d, p, fp, T, np.empty(CRANE_WORK), np.empty(nu),
                    np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)), out, A, B)
    return out, A, B


@njit(cache=True, inline="always")
def _output_into(plant, x, p, cw, y, C):
    """Tracked output ``g(x)`` into ``y`` and ``C = dg/dx`` (``C`` has ``ny`` rows)."""
    ny = y.shape[0]
    nx = x.shape[0]
    C[:, :] = 0.0
    if plant == PLANT_CRANE:
        pos = cw[57:59]
        jac = cw[59:65].reshape((2, 3))
        gen_position_into(x, p, pos, jac)
        y[0] = pos[0]
        y[1] = pos[1]
        for i in range(2):
            for j in range(3):
                C[i, j] = jac[i, j]
    else:
        for i in range(min(ny, nx)):
            y[i] = x[i]
            C[i, i] = 1.0


@njit(cache=True)
def output_map(plant, x, p, ny):
    """Tracked output ``g(x)`` and its Jacobian ``C = dg/dx``: arm ``q``, crane the load
    position (eq. 13), robot ``(x, y)``, linear the first ``ny`` states."""
    y = np.empty(ny)
    C = np.empty((ny, x.shape[0]))
    _output_into(plant, x, p, np.empty(CRANE_WORK), y, C)
    return y, C


@njit(cache=True, inline="always")
def _penalty_into(plant, x, p, pen, r, J):
    """Penalty residuals into ``r`` (2,) and their Jacobian into ``J`` (2, nx)."""
    r[0] = 0.0
    r[1] = 0.0
    J[:, :] = 0.0
    weight = pen[0]
    if weight <= 0.0:
        return
    sw = math.sqrt(weight)
    if plant == PLANT_ARM:
        lim = pen[1]
        for j in range(2):
            v = x[2 + j]
            if v > lim:
                r[j] = sw * (v - lim)
                J[j, 2 + j] = sw
            elif v < -lim:
                r[j] = sw * (v + lim)
                J[j, 2 + j] = sw
    elif plant == PLANT_CRANE:
        l2 = p[2] * p[2]
        c = (x[0] * x[0] + x[1] * x[1] - pen[1] * l2) / l2
        if c > 0.0:
            r[0] = sw * c
            J[0, 0] = sw * 2.0 * x[0] / l2
            J[0, 1] = sw * 2.0 * x[1] / l2


@njit(cache=True)
def penalty_residuals(plant, x, p, pen):
    """Residuals ``r`` of the state-constraint penalties (cost ``|r|^2 / 2``) and ``dr/dx``.

    ``pen = (weight, limit)``: arm: joint speeds beyond ``limit`` [rad/s]; crane: the
    pushing-rope margin ``L1^2 + L2^2 - limit * l^2`` (``limit`` < 1) beyond zero, in
    units of ``l^2``; robot and linear plants: none. Zero weight switches them off."""
    r = np.empty(2)
    J = np.empty((2, x.shape[0]))
    _penalty_into(plant, x, p, pen, r, J)
    return r, J


# ------------------------------------------------------------------------- cost, gradient
@njit(cache=True, inline="always")
def _state_cost(plant, x, i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp):
    """State part of the stage cost at stage ``i``."""
    _output_into(plant, x, p, cw, y, C)
    c = 0.0
    for k in range(y.shape[0]):
        e = y[k] - Yd[i, k]
        c += q[k] * e * e
    for k in range(x.shape[0]):
        e = x[k] - Xd[i, k]
        c += s[k] * e * e
    _penalty_into(plant, x, p, pen, rp, Jp)
    c += rp[0] * rp[0] + rp[1] * rp[1]
    return 0.5 * c


@njit(cache=True, inline="always")
def _state_cost_grad_add(plant, x, i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp, g):
    """``g += d(state part of the stage cost)/dx`` at stage ``i``."""
    nx = x.shape[0]
    _output_into(plant, x, p, cw, y, C)
    for k in range(y.shape[0]):
        e = q[k] * (y[k] - Yd[i, k])
        for j in range(nx):
            g[j] += C[k, j] * e
    for k in range(nx):
        g[k] += s[k] * (x[k] - Xd[i, k])
    _penalty_into(plant, x, p, pen, rp, Jp)
    for k in range(2):
        if rp[k] != 0.0:
            for j in range(nx):
                g[j] += Jp[k, j] * rp[k]


@njit(cache=True)
def _total_cost(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                cw, ud, f, X, y, C, rp, Jp):
    N, nu = U.shape
    X[0] = x0
    for i in range(N):
        _euler_into(plant, X[i], U[i], D[i], p, fp, T, cw, ud, f, X[i + 1])
    c = 0.0
    for i in range(N):
        c += _state_cost(plant, X[i], i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp)
        for k in range(nu):
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
    c += _state_cost(plant, X[N], N, p, Yd, Xd, qN, sN, pen, cw, y, C, rp, Jp)
    return c


@njit(cache=True)
def simulate(plant, x0, U, D, p, fp, T):
    """States ``X`` (N+1, nx) of the prediction model under ``U`` (N, nu)."""
    X = np.empty((U.shape[0] + 1, x0.shape[0]))
    X[0] = x0
    cw, ud, f = np.empty(CRANE_WORK), np.empty(U.shape[1]), np.empty(x0.shape[0])
    for i in range(U.shape[0]):
        _euler_into(plant, X[i], U[i], D[i], p, fp, T, cw, ud, f, X[i + 1])
    return X


@njit(cache=True)
def total_cost(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``J(U)`` of the module docstring (the constant ``L_0(x_0)`` state part included)."""
    nx, ny = x0.shape[0], q.shape[0]
    return _total_cost(
        plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(CRANE_WORK),
        np.empty(U.shape[1]), np.empty(nx), np.empty((U.shape[0] + 1, nx)), np.empty(ny),
        np.empty((ny, nx)), np.empty(2), np.empty((2, nx)),
    )


@njit(cache=True)
def _cost_and_gradient(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                       cw, ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, lam, tmp, G):
    N, nu = U.shape
    nx = x0.shape[0]
    X[0] = x0
    for i in range(N):
        _euler_jac_into(plant, X[i], U[i], D[i], p, fp, T, cw, ud, f, Fx, Fu, X[i + 1],
                        As[i], Bs[i])
    c = 0.0
    for i in range(N):
        c += _state_cost(plant, X[i], i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp)
        for k in range(nu):
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
    c += _state_cost(plant, X[N], N, p, Yd, Xd, qN, sN, pen, cw, y, C, rp, Jp)
    lam[:] = 0.0
    _state_cost_grad_add(plant, X[N], N, p, Yd, Xd, qN, sN, pen, cw, y, C, rp, Jp, lam)
    for i in range(N - 1, -1, -1):
        # dH_i/du_i = R (u_i - u_r,i) + B_i^T lambda_{i+1}
        for k in range(nu):
            acc = r[k] * (U[i, k] - Ur[i, k])
            for j in range(nx):
                acc += Bs[i, j, k] * lam[j]
            G[i, k] = acc
        # lambda_i = dL_i/dx_i + A_i^T lambda_{i+1}
        for j in range(nx):
            acc = 0.0
            for m in range(nx):
                acc += As[i, m, j] * lam[m]
            tmp[j] = acc
        _state_cost_grad_add(plant, X[i], i, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp, tmp)
        lam[:] = tmp
    return c


@njit(cache=True)
def cost_and_gradient(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(J, dJ/dU)`` by forward simulation and the costate recursion of eq. (3)."""
    N, nu = U.shape
    nx, ny = x0.shape[0], q.shape[0]
    G = np.empty((N, nu))
    c = _cost_and_gradient(
        plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(CRANE_WORK),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu)), np.empty(ny),
        np.empty((ny, nx)), np.empty(2), np.empty((2, nx)), np.empty(nx), np.empty(nx), G,
    )
    return c, G


@njit(cache=True, fastmath=_FAST)
def _gauss_newton_system(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                         cw, ud, f, Fx, Fu, X, A, B, y, C, rp, Jp, Sx, Jr, res, JU, col,
                         g, H):
    N, nu = U.shape
    nx = x0.shape[0]
    ny = q.shape[0]
    n = N * nu
    H[:, :] = 0.0
    g[:] = 0.0
    Sx[:, :] = 0.0
    X[0] = x0
    c = _state_cost(plant, x0, 0, p, Yd, Xd, q, s, pen, cw, y, C, rp, Jp)
    for i in range(1, N + 1):
        _euler_jac_into(plant, X[i - 1], U[i - 1], D[i - 1], p, fp, T, cw, ud, f, Fx, Fu,
                        X[i], A, B)
        cols = i * nu
        # Sx^T <- Sx^T A^T + [0 .. B .. 0]^T (stored transposed, rows = decision
        # variables, so that the inner loops run over contiguous memory); only the first
        # cols rows are non-zero
        for a_ in range(cols - nu):
            for j in range(nx):
                acc = 0.0
                for k in range(nx):
                    acc += A[j, k] * Sx[a_, k]
                col[j] = acc
            for j in range(nx):
                Sx[a_, j] = col[j]
        for k in range(nu):
            for j in range(nx):
                Sx[cols - nu + k, j] = B[j, k]
        x = X[i]
        wq = q if i < N else qN
        ws = s if i < N else sN
        # stage curvature W = C^T Q C + S + Jp^T Jp and gradient v (in x), then
        # H += Sx^T W Sx and g += Sx^T v on the first cols columns
        W, v = Jr[:nx], res[:nx]
        _output_into(plant, x, p, cw, y, C)
        _penalty_into(plant, x, p, pen, rp, Jp)
        for j in range(nx):
            e = ws[j] * (x[j] - Xd[i, j])
            c += 0.5 * e * (x[j] - Xd[i, j])
            v[j] = e
            for k in range(nx):
                W[j, k] = 0.0
            W[j, j] = ws[j]
        for k in range(ny):
            e = y[k] - Yd[i, k]
            c += 0.5 * wq[k] * e * e
            if wq[k] != 0.0:
                for j in range(nx):
                    cj = C[k, j]
                    if cj != 0.0:
                        v[j] += cj * wq[k] * e
                        for l_ in range(nx):
                            W[j, l_] += cj * wq[k] * C[k, l_]
        for k in range(2):
            if rp[k] != 0.0:
                c += 0.5 * rp[k] * rp[k]
                for j in range(nx):
                    v[j] += Jp[k, j] * rp[k]
                    for l_ in range(nx):
                        W[j, l_] += Jp[k, j] * Jp[k, l_]
        Tm = JU  # (W Sx)^T
        for b_ in range(cols):
            for j in range(nx):
                acc = 0.0
                for l_ in range(nx):
                    acc += W[j, l_] * Sx[b_, l_]
                Tm[b_, j] = acc
        for a_ in range(cols):
            acc = 0.0
            for j in range(nx):
                acc += Sx[a_, j] * v[j]
            g[a_] += acc
            for b_ in range(a_, cols):
                acc = 0.0
                for j in range(nx):
                    acc += Sx[a_, j] * Tm[b_, j]
                H[a_, b_] += acc
    for i in range(N):
        for k in range(nu):
            a_ = i * nu + k
            e = U[i, k] - Ur[i, k]
            c += 0.5 * r[k] * e * e
            g[a_] += r[k] * e
            H[a_, a_] += r[k]
    for a_ in range(n):
        for b_ in range(a_):
            H[a_, b_] = H[b_, a_]
    return c


@njit(cache=True)
def gauss_newton_system(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(J, g, H)``: cost, gradient and Gauss-Newton Hessian of the condensed problem in
    the flattened variables ``U.ravel()``, from forward sensitivities ``dx_i/dU``."""
    N, nu = U.shape
    nx, ny = x0.shape[0], q.shape[0]
    n = N * nu
    m = ny + nx + 2
    g = np.empty(n)
    H = np.empty((n, n))
    c = _gauss_newton_system(
        plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, np.empty(CRANE_WORK),
        np.empty(nu), np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu)),
        np.empty((N + 1, nx)), np.empty((nx, nx)), np.empty((nx, nu)), np.empty(ny),
        np.empty((ny, nx)), np.empty(2), np.empty((2, nx)), np.empty((n, nx)),
        np.empty((m, nx)), np.empty(m), np.empty((n, nx)), np.empty(nx), g, H,
    )
    return c, g, H


# ------------------------------------------------------------------------- optimisation
@njit(cache=True)
def _project_into(U, lo, hi, out):
    for i in range(U.shape[0]):
        for k in range(U.shape[1]):
            out[i, k] = min(max(U[i, k], lo[k]), hi[k])


@njit(cache=True)
def projected_gradient_norm(U, G, lo, hi):
    """Norm of ``P(U - G) - U``: zero exactly at a point satisfying the KKT conditions of
    the box-constrained problem."""
    acc = 0.0
    for i in range(U.shape[0]):
        for k in range(U.shape[1]):
            v = min(max(U[i, k] - G[i, k], lo[k]), hi[k]) - U[i, k]
            acc += v * v
    return math.sqrt(acc)


@njit(cache=True)
def _cholesky_solve(H, b, L, out):
    """Solve ``H x = b`` (SPD ``H``, first ``len(b)`` rows/cols) into ``out``; False if
    ``H`` is not positive definite."""
    n = b.shape[0]
    for j in range(n):
        acc = H[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 0.0:
            return False
        L[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = H[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / L[j, j]
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= L[i, k] * out[k]
        out[i] = acc / L[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for k in range(i + 1, n):
            acc -= L[k, i] * out[k]
        out[i] = acc / L[i, i]
    return True


@njit(cache=True)
def _evaluate(gn, plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw, ud, f,
              Fx, Fu, X, As, Bs, y, C, rp, Jp, Sx, Jr, res, JU, lam, tmp, gv, H, G):
    """Cost and gradient ``G`` (and for Gauss-Newton ``gv = G.ravel()`` and ``H``)."""
    if gn:
        c = _gauss_newton_system(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN,
                                 pen, cw, ud, f, Fx, Fu, X, As[0], Bs[0], y, C, rp, Jp, Sx,
                                 Jr, res, JU, tmp, gv, H)
        N, nu = U.shape
        for i in range(N):
            for k in range(nu):
                G[i, k] = gv[i * nu + k]
        return c
    return _cost_and_gradient(plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                              cw, ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, lam, tmp, G)


@njit(cache=True)
def solve_ocp(plant, method, x0, U0, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, lo, hi,
              max_iter, tol_grad, tol_cost, mu0):
    """Minimise the OCP from the warm start ``U0``.

    Returns ``(U, status, iterations, cost, projected_gradient_norm)``; ``status`` is one
    of ``STATUS_*`` (``STATUS_TIME_BUDGET`` is set by the Python caller). Converged: the
    projected gradient norm is below ``tol_grad``, or (Gauss-Newton only) an iteration
    decreased the cost, or the model predicts a decrease, by less than ``tol_cost``
    relatively. A first-order method whose steepest-descent step no longer decreases the
    cost while the gradient is above ``tol_grad`` reports ``STATUS_STALLED`` (a conjugate
    direction that fails is first replaced by steepest descent). ``mu0`` is the initial
    Levenberg damping added to the Gauss-Newton Hessian relative to its largest diagonal
    entry (increased tenfold whenever a factorisation or a step fails).
    """
    N, nu = U0.shape
    nx = x0.shape[0]
    ny = q.shape[0]
    n = N * nu
    m_res = ny + nx + 2
    cw, ud, f = np.empty(CRANE_WORK), np.empty(nu), np.empty(nx)
    Fx, Fu = np.empty((nx, nx)), np.empty((nx, nu))
    X, As, Bs = np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu))
    y, C, rp, Jp = np.empty(ny), np.empty((ny, nx)), np.empty(2), np.empty((2, nx))
    Sx, Jr, res, JU = np.empty((n, nx)), np.empty((m_res, nx)), np.empty(m_res), \
        np.empty((n, nx))
    lam, tmp = np.empty(nx), np.empty(nx)
    U = np.empty((N, nu))
    Un = np.empty((N, nu))
    G = np.empty((N, nu))
    Gprev = np.zeros((N, nu))
    Dir = np.zeros((N, nu))
    Dprev = np.zeros((N, nu))
    gv = np.empty(n)
    gv2 = np.empty(n)
    H = np.empty((n, n))
    H2 = np.empty((n, n))
    Hf = np.empty((n, n))
    L = np.empty((n, n))
    bf = np.empty(n)
    step = np.empty(n)
    idx = np.empty(n, dtype=np.int64)
    free = np.empty((N, nu), dtype=np.bool_)
    _project_into(U0, lo, hi, U)
    gn = method == METHOD_GAUSS_NEWTON

    J = _evaluate(gn, plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw, ud,
                  f, Fx, Fu, X, As, Bs, y, C, rp, Jp, Sx, Jr, res, JU, lam, tmp, gv, H, G)
    if not math.isfinite(J):
        return U, STATUS_FAILED, 0, J, math.inf
    gnorm = projected_gradient_norm(U, G, lo, hi)
    alpha = 1.0
    mu = mu0
    it = 0
    restart = True  # the next CG direction is steepest descent
    while it < max_iter:
        if gnorm <= tol_grad:
            return U, STATUS_CONVERGED, it, J, gnorm
        it += 1
        beta = 0.0
        # directions: zero on bounds that are active and pushed outwards
        for i in range(N):
            for k in range(nu):
                eps = 1e-10 * (1.0 + abs(hi[k] - lo[k]))
                free[i, k] = not (
                    (U[i, k] <= lo[k] + eps and G[i, k] > 0.0)
                    or (U[i, k] >= hi[k] - eps and G[i, k] < 0.0)
                )
                Dir[i, k] = 0.0
        if gn:
            m = 0
            for i in range(N):
                for k in range(nu):
                    if free[i, k]:
                        idx[m] = i * nu + k
                        m += 1
            scale = 0.0
            for a_ in range(n):
                scale = max(scale, H[a_, a_])
            ok = False
            for _ in range(8):
                for a_ in range(m):
                    bf[a_] = -gv[idx[a_]]
                    for b_ in range(m):
                        Hf[a_, b_] = H[idx[a_], idx[b_]]
                    Hf[a_, a_] += mu * scale + 1e-300
                ok = _cholesky_solve(Hf, bf[:m], L, step)
                if ok:
                    break
                mu = max(mu * 10.0, 1e-12)
            if not ok:
                return U, STATUS_FAILED, it, J, gnorm
            # decrease the Gauss-Newton model predicts for the full step: when it is below
            # the cost tolerance the iterate is converged (no trial evaluation needed)
            predicted = 0.0
            for a_ in range(m):
                Dir[idx[a_] // nu, idx[a_] % nu] = step[a_]
                predicted -= gv[idx[a_]] * step[a_]
                acc = 0.0
                for b_ in range(m):
                    acc += H[idx[a_], idx[b_]] * step[b_]
                predicted -= 0.5 * step[a_] * acc
            if predicted <= tol_cost * max(abs(J), 1e-300):
                return U, STATUS_CONVERGED, it, J, gnorm
            alpha0 = 1.0
        else:
            # Polak-Ribiere+ on the free components; restart every N*nu iterations
            if method == METHOD_CG and not restart and (it - 1) % n != 0:
                num = 0.0
                den = 0.0
                for i in range(N):
                    for k in range(nu):
                        if free[i, k]:
                            num += G[i, k] * (G[i, k] - Gprev[i, k])
                            den += Gprev[i, k] * Gprev[i, k]
                beta = max(0.0, num / den) if den > 0.0 else 0.0
            restart = False
            slope = 0.0
            for i in range(N):
                for k in range(nu):
                    if free[i, k]:
                        Dir[i, k] = -G[i, k] + beta * Dprev[i, k]
                    slope += G[i, k] * Dir[i, k]
            if slope >= 0.0:  # not a descent direction: restart with steepest descent
                beta = 0.0
                for i in range(N):
                    for k in range(nu):
                        Dir[i, k] = -G[i, k] if free[i, k] else 0.0
            alpha0 = min(2.0 * alpha, 1e12) if alpha > 0.0 else 1.0
        # projected backtracking line search with sufficient decrease; Gauss-Newton tries
        # the full step first and evaluates the whole system there (reused if accepted)
        a = alpha0
        found = False
        trial_system = False
        Jn = J
        for bt in range(MAX_BACKTRACKS):
            dec = 0.0
            for i in range(N):
                for k in range(nu):
                    Un[i, k] = min(max(U[i, k] + a * Dir[i, k], lo[k]), hi[k])
                    dec += G[i, k] * (Un[i, k] - U[i, k])
            if gn and bt == 0:
                Jn = _gauss_newton_system(plant, x0, Un, D, p, fp, T, Yd, Xd, Ur, q, s, r,
                                          qN, sN, pen, cw, ud, f, Fx, Fu, X, As[0], Bs[0], y,
                                          C, rp, Jp, Sx, Jr, res, JU, tmp, gv2, H2)
                trial_system = True
            else:
                Jn = _total_cost(plant, x0, Un, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN,
                                 pen, cw, ud, f, X, y, C, rp, Jp)
                trial_system = False
            if math.isfinite(Jn) and Jn <= J + ARMIJO_SIGMA * dec:
                found = True
                break
            a *= 0.5
        if not found:
            if gn and mu < 1e6:
                mu = max(mu * 10.0, 1e-8)
                continue
            if not gn and beta > 0.0:  # a conjugate direction failed: try steepest descent
                restart = True
                continue
            status = STATUS_CONVERGED if gnorm <= tol_grad else STATUS_STALLED
            return U, status, it, J, gnorm
        alpha = a
        decrease = J - Jn
        Gprev[:, :] = G
        Dprev[:, :] = Dir
        U[:, :] = Un
        if gn:
            mu = max(mu / 10.0, mu0)
        if trial_system:
            gv, gv2 = gv2, gv
            H, H2 = H2, H
            J = Jn
            for i in range(N):
                for k in range(nu):
                    G[i, k] = gv[i * nu + k]
        else:
            J = _evaluate(gn, plant, x0, U, D, p, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw,
                          ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, Sx, Jr, res, JU, lam, tmp,
                          gv, H, G)
        gnorm = projected_gradient_norm(U, G, lo, hi)
        if decrease <= tol_cost * max(abs(J), 1e-300):
            # Gauss-Newton: a full model step that no longer decreases the cost is the
            # optimum; first-order methods may only have stalled
            if gn or gnorm <= tol_grad:
                return U, STATUS_CONVERGED, it, J, gnorm
            if beta > 0.0:
                restart = True
                continue
            return U, STATUS_STALLED, it, J, gnorm
    status = STATUS_CONVERGED if gnorm <= tol_grad else STATUS_MAX_ITERATIONS
    return U, status, it, J, gnorm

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
disturbance ``d_i`` and its friction model (kernel ``fk``, array ``fp``) the way the plant
does (the spec's ``rhs`` kernel), so the optimised ``u`` is the input to apply: friction
and disturbance compensation are fed forward into every control of the horizon, the first included
(design step 5).

The cost, gradient and Gauss-Newton system are evaluated by :mod:`nmpc_gym.agents.ocp_eval`
(its public functions are re-exported here); :func:`solve_ocp` allocates their work
arrays once per solve.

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

Plants (``plant`` argument): an :class:`OCPPlant` -- the compiled kernels of a
:class:`~nmpc_gym.models.spec.PlantSpec` (:func:`ocp_plant`) or of any plant with the same
kernel signatures (the tests use a linear plant). Numba compiles the solver once per plant
and friction model type, so only the plant in use is compiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym.agents.ocp_eval import (  # noqa: F401  (the public API is re-exported)
    OCPPlant,
    _cost_and_gradient,
    _gauss_newton_system,
    _total_cost,
    cost_and_gradient,
    euler_step,
    euler_step_jacobians,
    gauss_newton_system,
    ocp_plant,
    output_map,
    penalty_residuals,
    simulate,
    total_cost,
)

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
MAX_BACKTRACKS = 30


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
def _evaluate(gn, plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw, ud, f,
              Fx, Fu, X, As, Bs, y, C, rp, Jp, Sx, Jr, res, JU, lam, tmp, gv, H, G):
    """Cost and gradient ``G`` (and for Gauss-Newton ``gv = G.ravel()`` and ``H``)."""
    if gn:
        c = _gauss_newton_system(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN,
                                 pen, cw, ud, f, Fx, Fu, X, As[0], Bs[0], y, C, rp, Jp, Sx,
                                 Jr, res, JU, tmp, gv, H)
        N, nu = U.shape
        for i in range(N):
            for k in range(nu):
                G[i, k] = gv[i * nu + k]
        return c
    return _cost_and_gradient(plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen,
                              cw, ud, f, Fx, Fu, X, As, Bs, y, C, rp, Jp, lam, tmp, G)


@njit(cache=True)
def _free_set(U, G, lo, hi, free, Dir):
    """Mark the free variables (not on a bound the gradient pushes against) and zero the
    direction."""
    N, nu = U.shape
    for i in range(N):
        for k in range(nu):
            eps = 1e-10 * (1.0 + abs(hi[k] - lo[k]))
            free[i, k] = not (
                (U[i, k] <= lo[k] + eps and G[i, k] > 0.0)
                or (U[i, k] >= hi[k] - eps and G[i, k] < 0.0)
            )
            Dir[i, k] = 0.0


@njit(cache=True)
def _gauss_newton_direction(H, gv, free, mu, idx, Hf, bf, L, step, Dir):
    """Projected Gauss-Newton step on the free variables into ``Dir``, with Levenberg
    damping ``mu`` (raised tenfold while the factorisation fails). Returns ``(ok, decrease
    the model predicts for the full step, mu)``."""
    N, nu = Dir.shape
    n = N * nu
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
        return False, 0.0, mu
    predicted = 0.0
    for a_ in range(m):
        Dir[idx[a_] // nu, idx[a_] % nu] = step[a_]
        predicted -= gv[idx[a_]] * step[a_]
        acc = 0.0
        for b_ in range(m):
            acc += H[idx[a_], idx[b_]] * step[b_]
        predicted -= 0.5 * step[a_] * acc
    return True, predicted, mu


@njit(cache=True)
def _first_order_direction(conjugate, free, G, Gprev, Dprev, Dir):
    """Steepest descent or (``conjugate``) Polak-Ribiere+ on the free components into
    ``Dir``; a direction that does not descend is replaced by steepest descent. Returns
    the conjugation coefficient beta (0 for steepest descent)."""
    N, nu = G.shape
    beta = 0.0
    if conjugate:
        num = 0.0
        den = 0.0
        for i in range(N):
            for k in range(nu):
                if free[i, k]:
                    num += G[i, k] * (G[i, k] - Gprev[i, k])
                    den += Gprev[i, k] * Gprev[i, k]
        beta = max(0.0, num / den) if den > 0.0 else 0.0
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
    return beta


@njit(cache=True)
def solve_ocp(plant, method, x0, U0, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, lo, hi,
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
    m_res = ny + nx + plant.n_penalty
    cw, ud, f = np.empty(plant.work_size), np.empty(nu), np.empty(nx)
    Fx, Fu = np.empty((nx, nx)), np.empty((nx, nu))
    X, As, Bs = np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu))
    npen = plant.n_penalty
    y, C, rp, Jp = np.empty(ny), np.empty((ny, nx)), np.empty(npen), np.empty((npen, nx))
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

    J = _evaluate(gn, plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw, ud,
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
        _free_set(U, G, lo, hi, free, Dir)
        beta = 0.0
        if gn:
            ok, predicted, mu = _gauss_newton_direction(H, gv, free, mu, idx, Hf, bf, L, step,
                                                        Dir)
            if not ok:
                return U, STATUS_FAILED, it, J, gnorm
            # the Gauss-Newton model's decrease for the full step below the cost tolerance:
            # the iterate is converged (no trial evaluation needed)
            if predicted <= tol_cost * max(abs(J), 1e-300):
                return U, STATUS_CONVERGED, it, J, gnorm
            alpha0 = 1.0
        else:
            conjugate = method == METHOD_CG and not restart and (it - 1) % n != 0
            beta = _first_order_direction(conjugate, free, G, Gprev, Dprev, Dir)
            restart = False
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
                Jn = _gauss_newton_system(plant, x0, Un, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r,
                                          qN, sN, pen, cw, ud, f, Fx, Fu, X, As[0], Bs[0], y,
                                          C, rp, Jp, Sx, Jr, res, JU, tmp, gv2, H2)
                trial_system = True
            else:
                Jn = _total_cost(plant, x0, Un, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN,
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
            J = _evaluate(gn, plant, x0, U, D, p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen, cw,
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

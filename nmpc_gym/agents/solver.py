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
  variables only, and the step is projected. The system is never formed: the model is
  kept stage by stage (Euler Jacobians ``A_i``, ``B_i``, state curvatures ``W_i``,
  :func:`gauss_newton_stages`) and the step comes from a backward Riccati recursion on the
  free controls and a forward rollout, ``O(N n_x^3)`` instead of the condensed ``O(N^2 n_x^2
  n_u + (N n_u)^3)``; it is the condensed system's step (tests against
  :func:`gauss_newton_system` solved densely).

All three compute the gradient by the adjoint recursion of eq. (3)::

    lambda_N = dPhi/dx_N,  lambda_i = dL_i/dx_i + A_i^T lambda_{i+1},
    dJ/du_i = dL_i/du_i + B_i^T lambda_{i+1}

and use a projected backtracking line search with the sufficient-decrease rule
``J(U(a)) <= J(U) + sigma g^T (U(a) - U)``.

The problem's data arrive as records (:mod:`nmpc_gym.agents.records`): the prediction
model (``PredictionModel``), the references (``Tracking``), the weights (``OCPWeights``),
the input bounds (``InputBounds``) and the solver's options (``SolverOptions``); the
result is an ``OCPSolution`` whose ``status`` is a
:class:`~nmpc_gym.agents.status.SolverStatus`.

Plants (``plant`` argument): an :class:`OCPPlant` -- the compiled kernels of a
:class:`~nmpc_gym.plants.spec.PlantSpec` (:func:`ocp_plant`) or of any plant with the same
kernel signatures (the tests use a linear plant). Numba compiles the solver once per plant
and friction model type, so only the plant in use is compiled.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym._numba import ignore_literals
from nmpc_gym.agents.ocp_eval import (  # noqa: F401  (the public API is re-exported)
    _FAST,
    _cost_and_gradient,
    _gauss_newton_stages,
    _total_cost,
    cost_and_gradient,
    gauss_newton_stages,
    gauss_newton_system,
    total_cost,
)
from nmpc_gym.agents.ocp_model import (  # noqa: F401  (the public API is re-exported)
    OCPPlant,
    _check_dims,
    _copy2,
    euler_step,
    euler_step_jacobians,
    make_ocp_plant,
    ocp_plant,
    output_map,
    penalty_residuals,
    simulate,
)
from nmpc_gym.agents.records import (  # noqa: F401  (re-exported: the solver's inputs)
    InputBounds,
    OCPSolution,
    OCPWeights,
    PredictionModel,
    SolverOptions,
    Tracking,
)
from nmpc_gym.agents.status import SolverStatus

METHOD_GRADIENT = 0
METHOD_CG = 1
METHOD_GAUSS_NEWTON = 2
METHODS = {"gradient": METHOD_GRADIENT, "cg": METHOD_CG, "gauss-newton": METHOD_GAUSS_NEWTON}

#: The labels of the :class:`~nmpc_gym.agents.status.SolverStatus` codes, by value.
STATUS_NAMES = tuple(s.label for s in SolverStatus)

ARMIJO_SIGMA = 1e-4
MAX_BACKTRACKS = 30


# ------------------------------------------------------------------------- optimisation
@njit(cache=True, no_cfunc_wrapper=True)
def _project_into(U, lo, hi, out):
    for i in range(U.shape[0]):
        for k in range(U.shape[1]):
            out[i, k] = min(max(U[i, k], lo[k]), hi[k])


@njit(cache=True, no_cfunc_wrapper=True)
def projected_gradient_norm(U, G, lo, hi):
    """Norm of ``P(U - G) - U``: zero exactly at a point satisfying the KKT conditions of
    the box-constrained problem."""
    acc = 0.0
    for i in range(U.shape[0]):
        for k in range(U.shape[1]):
            v = min(max(U[i, k] - G[i, k], lo[k]), hi[k]) - U[i, k]
            acc += v * v
    return math.sqrt(acc)


@njit(cache=True, no_cfunc_wrapper=True)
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


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _propagate_curvature(plant, As, Ws, i, P, PA, Pn):
    """``Pn = W_i + A_i^T P A_i`` through ``PA = P A_i`` (inner loops over contiguous rows)."""
    nx = len(plant.x_slots)
    for j in range(nx):
        for k in range(nx):
            PA[j, k] = 0.0
            Pn[j, k] = Ws[i, j, k]
    for j in range(nx):
        for l_ in range(nx):
            c = P[j, l_]
            for k in range(nx):
                PA[j, k] += c * As[i, l_, k]
    for l_ in range(nx):
        for j in range(nx):
            c = As[i, l_, j]
            for k in range(nx):
                Pn[j, k] += c * PA[l_, k]


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def _times_b(plant, Bs, i, P, BtP):
    """``BtP = B_i^T P`` (``P`` symmetric)."""
    nx, nu = len(plant.x_slots), len(plant.u_slots)
    for k in range(nu):
        for j in range(nx):
            BtP[k, j] = 0.0
    for l_ in range(nx):
        for k in range(nu):
            c = Bs[i, l_, k]
            for j in range(nx):
                BtP[k, j] += c * P[l_, j]


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
def _hessian_scale(plant, As, Bs, Ws, r, P, Pn, PA, BtP):
    """Largest diagonal entry of the condensed Gauss-Newton Hessian
    ``Sx^T blockdiag(Ws) Sx + R`` without forming it: ``H[(i,k),(i,k)] = r_k + b^T Pbar_{i+1}
    b`` (``b`` column ``k`` of ``B_i``) with ``Pbar_N = W_N``, ``Pbar_i = W_i + A_i^T
    Pbar_{i+1} A_i`` (the cost-to-go curvature with no later control)."""
    N, nx, nu = Bs.shape[0], len(plant.x_slots), len(plant.u_slots)
    scale = 0.0
    _copy2(Ws[N], P)
    for i in range(N - 1, -1, -1):
        _times_b(plant, Bs, i, P, BtP)
        for k in range(nu):
            acc = r[k]
            for j in range(nx):
                acc += BtP[k, j] * Bs[i, j, k]
            scale = max(scale, acc)
        if i > 0:
            _propagate_curvature(plant, As, Ws, i, P, PA, Pn)
            for j in range(nx):
                for k in range(nx):
                    P[j, k] = Pn[j, k]
    return scale


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
def _riccati_pass(plant, As, Bs, Ws, vs, U, Ur, r, fidx, nf, delta, P, Pn, pv, pvn, PA, BtP, Quu,
                  Qux, qu, z, Ks, ks):
    """Backward Riccati recursion of the Gauss-Newton model on the free controls (``nf[i]``
    of them at stage ``i``, indices ``fidx[i]``), Levenberg damping ``delta`` on their
    diagonal: feedback ``Ks[i]``, feedforward ``ks[i]`` (first ``nf[i]`` rows). False if a
    stage's ``Quu`` (so the damped reduced Hessian) is not positive definite.

    The stage is written out in the loop, not an inlined function: numba would count a
    reference to each of its array arguments at every stage (two atomic updates each, its
    pruning of them fails in this loop), more than the stage's arithmetic costs."""
    N, nx = Bs.shape[0], len(plant.x_slots)
    _copy2(Ws[N], P)
    for j in range(nx):
        pv[j] = vs[N, j]
    for i in range(N - 1, -1, -1):
        m = nf[i]
        _times_b(plant, Bs, i, P, BtP)
        # Quu = R + B^T P B (+ delta), qu = R (u - u_r) + B^T p, Qux = B^T P A on the free
        # controls; Quu = L L^T in place (lower triangle)
        for a_ in range(m):
            ka = fidx[i, a_]
            acc = r[ka] * (U[i, ka] - Ur[i, ka])
            for j in range(nx):
                acc += Bs[i, j, ka] * pv[j]
            qu[a_] = acc
            for b_ in range(a_ + 1):
                kb = fidx[i, b_]
                acc = 0.0
                for j in range(nx):
                    acc += BtP[ka, j] * Bs[i, j, kb]
                Quu[a_, b_] = acc
            Quu[a_, a_] += r[ka] + delta
            if i > 0:
                for j in range(nx):
                    Qux[a_, j] = 0.0
                for l_ in range(nx):
                    c = BtP[ka, l_]
                    for j in range(nx):
                        Qux[a_, j] += c * As[i, l_, j]
        for a_ in range(m):
            acc = Quu[a_, a_]
            for b_ in range(a_):
                acc -= Quu[a_, b_] * Quu[a_, b_]
            if not acc > 0.0:
                return False
            Quu[a_, a_] = math.sqrt(acc)
            for c_ in range(a_ + 1, m):
                acc = Quu[c_, a_]
                for b_ in range(a_):
                    acc -= Quu[c_, b_] * Quu[a_, b_]
                Quu[c_, a_] = acc / Quu[a_, a_]
        # ks = -Quu^-1 qu, Ks = -Quu^-1 Qux (column by column, through z)
        for col in range(nx + 1 if i > 0 else 1):
            for a_ in range(m):
                acc = -(qu[a_] if col == 0 else Qux[a_, col - 1])
                for b_ in range(a_):
                    acc -= Quu[a_, b_] * z[b_]
                z[a_] = acc / Quu[a_, a_]
            for a_ in range(m - 1, -1, -1):
                acc = z[a_]
                for b_ in range(a_ + 1, m):
                    acc -= Quu[b_, a_] * z[b_]
                z[a_] = acc / Quu[a_, a_]
            for a_ in range(m):
                if col == 0:
                    ks[i, a_] = z[a_]
                else:
                    Ks[i, a_, col - 1] = z[a_]
        if i > 0:
            # P_i = W_i + A^T P A + Qux^T K, p_i = v_i + A^T p + Qux^T k
            _propagate_curvature(plant, As, Ws, i, P, PA, Pn)
            for j in range(nx):
                pvn[j] = vs[i, j]
            for l_ in range(nx):
                c = pv[l_]
                for j in range(nx):
                    pvn[j] += As[i, l_, j] * c
            for a_ in range(m):
                c = ks[i, a_]
                for j in range(nx):
                    q_ = Qux[a_, j]
                    pvn[j] += q_ * c
                    for k in range(nx):
                        Pn[j, k] += q_ * Ks[i, a_, k]
            for j in range(nx):
                pv[j] = pvn[j]
                for k in range(nx):
                    P[j, k] = Pn[j, k]
    return True


@njit(cache=True, no_cfunc_wrapper=True, fastmath=_FAST)
def _riccati_rollout(plant, As, Bs, Ws, G, r, fidx, nf, Ks, ks, dx, dxn, Dir):
    """Forward pass: the step ``Dir`` (zero on the fixed controls) and the decrease the
    undamped Gauss-Newton model predicts for it, ``-(g^T s + s^T H s / 2)``."""
    N, nx, nu = Bs.shape[0], len(plant.x_slots), len(plant.u_slots)
    for j in range(nx):
        dx[j] = 0.0
    lin = 0.0
    quad = 0.0
    for i in range(N):
        for a_ in range(nf[i]):
            acc = ks[i, a_]
            if i > 0:  # dx_0 = 0 (and Ks[0] is not computed)
                for j in range(nx):
                    acc += Ks[i, a_, j] * dx[j]
            k = fidx[i, a_]
            Dir[i, k] = acc
            lin += G[i, k] * acc
            quad += r[k] * acc * acc
        for j in range(nx):
            acc = 0.0
            for l_ in range(nx):
                acc += As[i, j, l_] * dx[l_]
            for k in range(nu):
                acc += Bs[i, j, k] * Dir[i, k]
            dxn[j] = acc
        for j in range(nx):
            acc = 0.0
            for l_ in range(nx):
                acc += Ws[i + 1, j, l_] * dxn[l_]
            quad += dxn[j] * acc
        for j in range(nx):
            dx[j] = dxn[j]
    return -lin - 0.5 * quad


@njit(cache=True, no_cfunc_wrapper=True)
def _gauss_newton_direction(plant, As, Bs, Ws, vs, G, U, Ur, r, free, mu, scale, fidx, nf, P, Pn,
                            pv, pvn, PA, BtP, Quu, Qux, qu, z, Ks, ks, dx, dxn, Dir):
    """Projected Gauss-Newton step on the free variables into ``Dir`` by the Riccati
    recursion (the same step as the condensed system's, ``(H_ff + delta I) s = -g_f``,
    in ``O(N nx^3)``), with Levenberg damping ``delta = mu * scale`` (``mu`` raised
    tenfold while a factorisation fails); ``scale < 0``: compute it, the largest diagonal
    entry of this model's Hessian. Returns ``(ok, decrease the model predicts for the full
    step, mu, scale)``."""
    N, nu = U.shape[0], len(plant.u_slots)
    for i in range(N):
        m = 0
        for k in range(nu):
            if free[i, k]:
                fidx[i, m] = k
                m += 1
        nf[i] = m
    if scale < 0.0:
        scale = _hessian_scale(plant, As, Bs, Ws, r, P, Pn, PA, BtP)
    ok = False
    for _ in range(8):
        ok = _riccati_pass(plant, As, Bs, Ws, vs, U, Ur, r, fidx, nf, mu * scale + 1e-300, P,
                           Pn, pv, pvn, PA, BtP, Quu, Qux, qu, z, Ks, ks)
        if ok:
            break
        mu = max(mu * 10.0, 1e-12)
    if not ok:
        return False, 0.0, mu, scale
    return (True, _riccati_rollout(plant, As, Bs, Ws, G, r, fidx, nf, Ks, ks, dx, dxn, Dir), mu,
            scale)


def gauss_newton_step(plant, As, Bs, Ws, vs, G, U, Ur, r, free, mu):
    """``(ok, step, predicted decrease, mu)`` of :func:`_gauss_newton_direction` for the
    stage-wise model of :func:`gauss_newton_stages` (for tests and benchmarks)."""
    N, nx, nu = Bs.shape[0], len(plant.x_slots), len(plant.u_slots)
    Dir = np.zeros((N, nu))
    _check_dims(plant, As.shape[1], Bs.shape[2], -1)
    ok, predicted, mu, _ = _gauss_newton_direction(
        plant, As, Bs, Ws, vs, G, U, Ur, r, np.asarray(free, dtype=np.bool_), mu, -1.0,
        np.empty((N, nu), dtype=np.int64), np.empty(N, dtype=np.int64), np.empty((nx, nx)),
        np.empty((nx, nx)), np.empty(nx), np.empty(nx), np.empty((nx, nx)), np.empty((nu, nx)),
        np.empty((nu, nu)), np.empty((nu, nx)), np.empty(nu), np.empty(nu), np.empty((N, nu, nx)),
        np.empty((N, nu)), np.empty(nx), np.empty(nx), Dir)
    return ok, Dir, predicted, mu


@njit(cache=True, no_cfunc_wrapper=True)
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


@ignore_literals  # _solution(U, status, 0, ...) and (U, status, it, ...): one specialisation
@njit(cache=True, no_cfunc_wrapper=True)
def _solution(U, status, iterations, cost, gradient_norm):
    """The fields of an :class:`~nmpc_gym.agents.records.OCPSolution` as a plain tuple,
    the status as an int: what :func:`solve_ocp` hands to Python (a NamedTuple or enum
    member boxed from compiled code costs about 1 us per call, a few per cent of a
    solve; ``OCPSolution(*result)`` names the fields)."""
    return U, status.value, iterations, cost, gradient_norm


@njit(cache=True, no_cfunc_wrapper=True)
def solve_ocp(plant, x0, U0, D, model, ref, wts, bounds, opts):
    """Minimise the OCP from the warm start ``U0`` (N, nu), for the initial state ``x0``
    and the disturbance ``D`` (N, nu), with the prediction model ``model``
    (:class:`~nmpc_gym.agents.records.PredictionModel`), the references ``ref``
    (:class:`~nmpc_gym.agents.records.Tracking`), the weights ``wts``
    (:class:`~nmpc_gym.agents.records.OCPWeights`), the input bounds ``bounds``
    (:class:`~nmpc_gym.agents.records.InputBounds`) and the options ``opts``
    (:class:`~nmpc_gym.agents.records.SolverOptions`).

    Returns the fields of an :class:`~nmpc_gym.agents.records.OCPSolution` ``(U,
    status, iterations, cost, projected_gradient_norm)`` as a plain tuple (see
    :func:`_solution`); ``status`` is a :class:`~nmpc_gym.agents.status.SolverStatus`
    code (``TIME_BUDGET`` is set by the Python
    caller). Converged: the projected gradient norm is below ``tol_grad``, or
    (Gauss-Newton only) an iteration decreased the cost, or the model predicts a
    decrease, by less than ``tol_cost`` relatively. A first-order method whose
    steepest-descent step no longer decreases the cost while the gradient is above
    ``tol_grad`` reports ``STALLED`` (a conjugate direction that fails is first replaced
    by steepest descent). ``mu0`` is the initial Levenberg damping added to the
    Gauss-Newton Hessian relative to its largest diagonal entry at the first iterate
    (increased tenfold whenever a factorisation or a step fails; the scale is not
    recomputed at later iterates, whose Hessians differ little).
    """
    _check_dims(plant, x0.shape[0], U0.shape[1], wts.q.shape[0])
    r, lo, hi, Ur = wts.r, bounds.lo, bounds.hi, ref.Ur
    method, max_iter, tol_grad = opts.method, opts.max_iter, opts.tol_grad
    tol_cost, mu0 = opts.tol_cost, opts.mu0
    N, nu = U0.shape[0], len(plant.u_slots)
    nx, ny = len(plant.x_slots), len(plant.y_slots)
    n = N * nu
    cw, ud, f = np.empty(plant.work_size), np.empty(nu), np.empty(nx)
    Fx, Fu = np.empty((nx, nx)), np.empty((nx, nu))
    X, As, Bs = np.empty((N + 1, nx)), np.empty((N, nx, nx)), np.empty((N, nx, nu))
    npen = plant.n_penalty
    y, C, rp, Jp = np.empty(ny), np.empty((ny, nx)), np.empty(npen), np.empty((npen, nx))
    lam, tmp = np.empty(nx), np.empty(nx)
    U = np.empty((N, nu))
    Un = np.empty((N, nu))
    G = np.empty((N, nu))
    Gprev = np.zeros((N, nu))
    Dir = np.zeros((N, nu))
    Dprev = np.zeros((N, nu))
    free = np.empty((N, nu), dtype=np.bool_)
    gn = method == METHOD_GAUSS_NEWTON
    # Gauss-Newton: the stage-wise model at the iterate (As, Bs, Ws, vs, G) and at the
    # trial point (As2, ..., G2; swapped in when the trial is accepted), Riccati work
    m_gn = N if gn else 0
    As2, Bs2 = np.empty((m_gn, nx, nx)), np.empty((m_gn, nx, nu))
    Ws, vs = np.zeros((m_gn + 1, nx, nx)), np.zeros((m_gn + 1, nx))
    Ws2, vs2 = np.zeros((m_gn + 1, nx, nx)), np.zeros((m_gn + 1, nx))
    G2 = np.empty((N, nu))
    fidx, nf = np.empty((N, nu), dtype=np.int64), np.empty(N, dtype=np.int64)
    P, Pn, PA = np.empty((nx, nx)), np.empty((nx, nx)), np.empty((nx, nx))
    pv, pvn, BtP = np.empty(nx), np.empty(nx), np.empty((nu, nx))
    Quu, Qux, qu, z = np.empty((nu, nu)), np.empty((nu, nx)), np.empty(nu), np.empty(nu)
    Ks, ks = np.empty((m_gn, nu, nx)), np.empty((m_gn, nu))
    dx, dxn = np.empty(nx), np.empty(nx)
    _project_into(U0, lo, hi, U)

    if gn:
        J = _gauss_newton_stages(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As,
                                 Bs, y, C, rp, Jp, Ws, vs, lam, tmp, G)
    else:
        J = _cost_and_gradient(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As, Bs,
                               y, C, rp, Jp, lam, tmp, G)
    if not math.isfinite(J):
        return _solution(U, SolverStatus.FAILED, 0, J, math.inf)
    gnorm = projected_gradient_norm(U, G, lo, hi)
    alpha = 1.0
    mu = mu0
    scale = -1.0  # the Levenberg damping's scale: set by the first Gauss-Newton direction
    it = 0
    restart = True  # the next CG direction is steepest descent
    while it < max_iter:
        if gnorm <= tol_grad:
            return _solution(U, SolverStatus.CONVERGED, it, J, gnorm)
        it += 1
        _free_set(U, G, lo, hi, free, Dir)
        beta = 0.0
        if gn:
            ok, predicted, mu, scale = _gauss_newton_direction(
                plant, As, Bs, Ws, vs, G, U, Ur, r, free, mu, scale, fidx, nf, P, Pn, pv, pvn,
                PA, BtP, Quu, Qux, qu, z, Ks, ks, dx, dxn, Dir)
            if not ok:
                return _solution(U, SolverStatus.FAILED, it, J, gnorm)
            # the Gauss-Newton model's decrease for the full step below the cost tolerance:
            # the iterate is converged (no trial evaluation needed)
            if predicted <= tol_cost * max(abs(J), 1e-300):
                return _solution(U, SolverStatus.CONVERGED, it, J, gnorm)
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
                Jn = _gauss_newton_stages(plant, x0, Un, D, model, ref, wts, cw, ud, f, Fx, Fu,
                                          X, As2, Bs2, y, C, rp, Jp, Ws2, vs2, lam, tmp, G2)
                trial_system = True
            else:
                Jn = _total_cost(plant, x0, Un, D, model, ref, wts, cw, ud, f, X, y, C, rp, Jp,
                                 tmp)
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
            status = SolverStatus.CONVERGED if gnorm <= tol_grad else SolverStatus.STALLED
            return _solution(U, status, it, J, gnorm)
        alpha = a
        decrease = J - Jn
        _copy2(G, Gprev)
        _copy2(Dir, Dprev)
        _copy2(Un, U)
        if gn:
            mu = max(mu / 10.0, mu0)
        if trial_system:
            As, As2 = As2, As
            Bs, Bs2 = Bs2, Bs
            Ws, Ws2 = Ws2, Ws
            vs, vs2 = vs2, vs
            G, G2 = G2, G
            J = Jn
        elif gn:
            J = _gauss_newton_stages(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As,
                                     Bs, y, C, rp, Jp, Ws, vs, lam, tmp, G)
        else:
            J = _cost_and_gradient(plant, x0, U, D, model, ref, wts, cw, ud, f, Fx, Fu, X, As,
                                   Bs, y, C, rp, Jp, lam, tmp, G)
        gnorm = projected_gradient_norm(U, G, lo, hi)
        if decrease <= tol_cost * max(abs(J), 1e-300):
            # Gauss-Newton: a full model step that no longer decreases the cost is the
            # optimum; first-order methods may only have stalled
            if gn or gnorm <= tol_grad:
                return _solution(U, SolverStatus.CONVERGED, it, J, gnorm)
            if beta > 0.0:
                restart = True
                continue
            return _solution(U, SolverStatus.STALLED, it, J, gnorm)
    status = SolverStatus.CONVERGED if gnorm <= tol_grad else SolverStatus.MAX_ITERATIONS
    return _solution(U, status, it, J, gnorm)

"""The OCP solver: adjoint gradient, Jacobians of the prediction model, LQR optimum."""

import numpy as np
import pytest

from nmpc_gym.agents import solver as S
from nmpc_gym.agents.records import (
    InputBounds,
    OCPWeights,
    PredictionModel,
    SolverOptions,
    Tracking,
)
from nmpc_gym.agents.solver import make_ocp_plant, ocp_plant
from nmpc_gym.agents.status import SolverStatus
from nmpc_gym.models.friction import friction_arrays, no_friction, regressor
from nmpc_gym.plants.arm.model import ArmModel, ArmParams, default_arm_friction
from nmpc_gym.plants.crane.feedforward import crane_feedforward
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.crane.params import default_winch_friction
from nmpc_gym.plants.crane.reference import CraneMove
from nmpc_gym.plants.mobile_robot.model import MobileRobotParams, default_drive_friction
from tests.helpers import central_difference_jacobian
from tests.linear_plant import linear_penalty, linear_rhs, linear_rhs_jac, linear_track

ARM, CRANE, ROBOT = ocp_plant("arm"), ocp_plant("crane"), ocp_plant("mobile_robot")


# --------------------------------------------------------------------------------------
# a linear test plant, dx/dt = A x + B u with (A, B) in p, y = the first ny states,
# built from its own kernels (the signatures of a plant description's kernels)
# --------------------------------------------------------------------------------------
#: the linear plant of the LQR tests: 3 states (all tracked), 2 inputs
LINEAR = make_ocp_plant(linear_rhs, linear_rhs_jac, linear_track, linear_penalty, 1, 1, 3, 2, 3)
LIN_FK, LIN_FP = no_friction(2)


# --------------------------------------------------------------------------------------
# the compiled functions called with a problem's data listed flat (params, friction and
# sample time, the references, the weights; bounds and options for the solver): the
# records built here, per call, as the controller builds them
# --------------------------------------------------------------------------------------
def ocp_records(p, fk, fp, T, Yd, Xd, Ur, q, s, r, qN, sN, pen):
    """``(model, tracking, weights)`` of flat problem data."""
    return (PredictionModel(p, fk, fp, float(T)), Tracking(Yd, Xd, Ur),
            OCPWeights(q, s, r, qN, sN, pen))


def total_cost(plant, x0, U, D, *data):
    return S.total_cost(plant, x0, U, D, *ocp_records(*data))


def cost_and_gradient(plant, x0, U, D, *data):
    return S.cost_and_gradient(plant, x0, U, D, *ocp_records(*data))


def gauss_newton_system(plant, x0, U, D, *data):
    return S.gauss_newton_system(plant, x0, U, D, *ocp_records(*data))


def gauss_newton_stages(plant, x0, U, D, *data):
    return S.gauss_newton_stages(plant, x0, U, D, *ocp_records(*data))


def simulate(plant, x0, U, D, p, fk, fp, T):
    return S.simulate(plant, x0, U, D, PredictionModel(p, fk, fp, float(T)))


def euler_step(plant, x, u, d, p, fk, fp, T):
    return S.euler_step(plant, x, u, d, PredictionModel(p, fk, fp, float(T)))


def euler_step_jacobians(plant, x, u, d, p, fk, fp, T):
    return S.euler_step_jacobians(plant, x, u, d, PredictionModel(p, fk, fp, float(T)))


def solve_ocp(plant, method, x0, U0, D, *rest):
    """``S.solve_ocp`` of the flat data, then ``lo, hi, max_iter, tol_grad, tol_cost,
    mu0``."""
    data, (lo, hi, max_iter, tol_grad, tol_cost, mu0) = rest[:13], rest[13:]
    return S.solve_ocp(plant, x0, U0, D, *ocp_records(*data), InputBounds(lo, hi),
                       SolverOptions(int(method), int(max_iter), float(tol_grad),
                                     float(tol_cost), float(mu0)))


def fkp(model):
    """``{"fk": kernel, "fp": array}`` of a friction model."""
    fk, fp = friction_arrays(model)
    return {"fk": fk, "fp": fp}


def arm_problem(rng, N=8, penalty=True):
    T = 0.025
    x0 = np.array([0.3, -0.4, 7.4, -7.3])  # fast: the speed penalty (limit 7) is active
    U = rng.uniform(-150, 150, size=(N, 2)) * np.array([1.0, 0.5])
    Yd = rng.uniform(-1, 1, size=(N + 1, 2))
    Xd = np.zeros((N + 1, 4))
    Xd[:, 2:] = rng.uniform(-1, 1, size=(N + 1, 2))
    return dict(
        plant=ARM, x0=x0, U=U, D=rng.normal(size=(N, 2)), p=ArmParams().as_array(),
        **fkp(default_arm_friction(0.05)), T=T, Yd=Yd, Xd=Xd,
        Ur=rng.normal(size=(N, 2)), q=np.array([1e4, 1e4]), s=np.array([0, 0, 10.0, 10.0]),
        r=np.array([1e-4, 1e-4]), qN=np.array([2e4, 2e4]), sN=np.array([0, 0, 20.0, 20.0]),
        pen=np.array([1e3 if penalty else 0.0, 5.0]),  # active on several stages
        lo=np.array([-200.0, -100.0]), hi=np.array([200.0, 100.0]),
    )


def crane_problem(rng, N=8, penalty=True):
    P = CraneParams()
    move = CraneMove(P, (0.18, -0.20), (0.12, -0.35), 1.0)
    t = 0.3 + 0.002 * np.arange(N + 1)
    ref = move.sample(t)
    u_ff = crane_feedforward(P, ref[:N], move.columns)  # the flatness torques
    x0 = ref[0, 2:8] + rng.normal(scale=[1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2])
    U = u_ff + rng.normal(scale=2e-3, size=(N, 2))
    return dict(
        plant=CRANE, x0=x0, U=U, D=rng.normal(scale=1e-3, size=(N, 2)), p=P.as_array(),
        **fkp(default_winch_friction(0.02)), T=0.002, Yd=ref[:, :2].copy(),
        Xd=ref[:, 2:8].copy(), Ur=u_ff, q=np.array([1e6, 1e6]),
        s=np.array([1e4, 1e4, 1e4, 1e2, 1e2, 1e2]), r=np.array([1e2, 1e2]),
        qN=np.array([1e6, 1e6]), sN=np.array([1e4, 1e4, 1e4, 1e2, 1e2, 1e2]),
        # limit 0.5: the pushing-rope margin penalty is active at this state
        pen=np.array([1e4 if penalty else 0.0, 0.5]),
        lo=np.array([-0.025, -0.025]), hi=np.array([0.035, 0.075]),
    )


def robot_problem(rng, N=8, penalty=False):
    T = 0.02
    Yd = np.column_stack([0.5 * T * np.arange(N + 1), 0.01 * np.arange(N + 1)])
    Xd = np.zeros((N + 1, 3))
    Xd[:, 2] = 0.1
    return dict(
        plant=ROBOT, x0=np.array([0.01, -0.02, 0.05]),
        U=rng.uniform([0.2, -1.0], [0.8, 1.0], size=(N, 2)), D=rng.normal(scale=0.02, size=(N, 2)),
        p=MobileRobotParams().as_array(), **fkp(default_drive_friction(0.08)), T=T,
        Yd=Yd, Xd=Xd, Ur=np.tile([0.5, 0.0], (N, 1)), q=np.array([1e4, 1e4]),
        s=np.array([0, 0, 1e2]), r=np.array([1.0, 1.0]), qN=np.array([1e4, 1e4]),
        sN=np.array([0, 0, 1e2]), pen=np.zeros(2), lo=np.array([-1.0, -2.0]),
        hi=np.array([1.0, 2.0]),
    )


PROBLEMS = {"arm": arm_problem, "crane": crane_problem, "mobile_robot": robot_problem}
COST_ARGS = ("plant", "x0", "U", "D", "p", "fk", "fp", "T", "Yd", "Xd", "Ur", "q", "s", "r", "qN",
             "sN", "pen")


def cost_args(pr, U=None):
    return tuple(pr[k] if (k != "U" or U is None) else U for k in COST_ARGS)


def fd_gradient(pr, h):
    U = pr["U"]
    G = np.empty_like(U)
    for i in range(U.shape[0]):
        for k in range(U.shape[1]):
            Up, Um = U.copy(), U.copy()
            step = h * max(1.0, abs(U[i, k]))
            Up[i, k] += step
            Um[i, k] -= step
            G[i, k] = (total_cost(*cost_args(pr, Up)) - total_cost(*cost_args(pr, Um))) / (
                2 * step
            )
    return G


@pytest.mark.parametrize("plant", sorted(PROBLEMS))
@pytest.mark.parametrize("penalty", [False, True])
@pytest.mark.parametrize("at_bounds", [False, True])
def test_adjoint_gradient_matches_finite_differences(plant, penalty, at_bounds):
    rng = np.random.default_rng(3)
    pr = PROBLEMS[plant](rng, penalty=penalty)
    if at_bounds:  # some controls sit on their bounds (the gradient is that of the cost)
        pr["U"][::2, 0] = pr["lo"][0]
        pr["U"][1::3, 1] = pr["hi"][1]
    if penalty and plant != "mobile_robot":
        X = simulate(*cost_args(pr)[:8])
        active = [np.any(S.penalty_residuals(pr["plant"], x, pr["p"], pr["pen"])[0]) for x in X[1:]]
        assert any(active), "the penalty must be active somewhere in this test"
    J, G = cost_and_gradient(*cost_args(pr))
    assert J == pytest.approx(total_cost(*cost_args(pr)), rel=1e-13)
    h = 1e-6 if plant != "crane" else 1e-7
    Gfd = fd_gradient(pr, h)
    np.testing.assert_allclose(G, Gfd, rtol=2e-5, atol=2e-5 * np.abs(Gfd).max())
    # the Gauss-Newton system carries the same gradient
    Jg, g, H = gauss_newton_system(*cost_args(pr))
    assert Jg == pytest.approx(J, rel=1e-12)
    np.testing.assert_allclose(g, G.ravel(), rtol=1e-9, atol=1e-12 * np.abs(G).max())
    np.testing.assert_allclose(H, H.T)
    assert np.linalg.eigvalsh(H).min() > -1e-9 * np.abs(H).max()


def _dense_step(H, g, free, mu):
    """The projected Gauss-Newton step of the condensed system, solved densely:
    ``(H_ff + mu max(diag H) I) s = -g_f``, zero on the fixed variables, and the decrease
    the undamped model predicts for it."""
    f = free.ravel()
    Hff = H[np.ix_(f, f)]
    s = np.linalg.solve(Hff + mu * H.diagonal().max() * np.eye(f.sum()), -g[f])
    step = np.zeros(g.size)
    step[f] = s
    return step.reshape(free.shape), -g[f] @ s - 0.5 * s @ Hff @ s


@pytest.mark.parametrize("plant", sorted(PROBLEMS))
@pytest.mark.parametrize("fixed", ["none", "some", "whole stages"])
@pytest.mark.parametrize("mu", [1e-9, 1e-2, 10.0])
def test_riccati_step_is_the_condensed_gauss_newton_step(plant, fixed, mu):
    """The solver's Riccati recursion on the stage-wise model solves the same damped,
    reduced Gauss-Newton system as the condensed Hessian (formed by forward sensitivities
    and solved densely here), with the same predicted decrease; the stage-wise model's
    cost and gradient are the condensed system's."""
    rng = np.random.default_rng(21)
    pr = PROBLEMS[plant](rng, N=10)
    J, g, H = gauss_newton_system(*cost_args(pr))
    Js, G, X, As, Bs, Ws, vs = gauss_newton_stages(*cost_args(pr))
    assert Js == pytest.approx(J, rel=1e-12)
    np.testing.assert_allclose(G.ravel(), g, rtol=1e-9, atol=1e-12 * np.abs(g).max())
    np.testing.assert_allclose(X, simulate(*cost_args(pr)[:8]), rtol=1e-12, atol=1e-14)
    free = np.ones(pr["U"].shape, dtype=bool)
    if fixed == "some":
        free[::3, 0] = False
        free[1::4, 1] = False
    elif fixed == "whole stages":
        free[2] = free[7] = free[9] = False
    ok, step, predicted, mu_used = S.gauss_newton_step(pr["plant"], As, Bs, Ws, vs, G,
                                                        pr["U"], pr["Ur"], pr["r"], free, mu)
    assert ok and mu_used == mu
    ref, ref_predicted = _dense_step(H, g, free, mu)
    np.testing.assert_array_equal(step[~free], 0.0)
    np.testing.assert_allclose(step, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())
    assert predicted == pytest.approx(ref_predicted, rel=1e-8)
    assert predicted > 0.0


def test_riccati_step_raises_the_damping_of_a_singular_system():
    """Without input weights and state curvature the Gauss-Newton Hessian is singular:
    the factorisation fails at zero damping and succeeds once the damping is raised
    (tenfold steps from 1e-12), giving the damped dense step."""
    rng = np.random.default_rng(4)
    pr = robot_problem(rng, N=6)
    pr["r"] = np.zeros(2)
    pr["q"], pr["qN"] = np.zeros(2), np.array([1.0, 1.0])
    pr["s"], pr["sN"] = np.zeros(3), np.zeros(3)
    J, g, H = gauss_newton_system(*cost_args(pr))
    assert np.linalg.matrix_rank(H) < H.shape[0]
    _, G, X, As, Bs, Ws, vs = gauss_newton_stages(*cost_args(pr))
    free = np.ones(pr["U"].shape, dtype=bool)
    ok, step, predicted, mu = S.gauss_newton_step(pr["plant"], As, Bs, Ws, vs, G, pr["U"],
                                                  pr["Ur"], pr["r"], free, 0.0)
    assert ok and 1e-12 <= mu <= 1e-5
    # the system is ill-conditioned (damping ~1e-12 relative): compare residuals of the
    # damped equations, not steps
    Hd = H + mu * H.diagonal().max() * np.eye(H.shape[0])
    ref, _ = _dense_step(H, g, free, mu)
    for s_ in (step.ravel(), ref.ravel()):
        assert np.linalg.norm(Hd @ s_ + g) <= 1e-6 * np.linalg.norm(g)


def test_arrays_of_another_plant_are_refused():
    """The compiled loops run over the plant's dimensions: arrays of other sizes raise
    ``ValueError`` instead of reading past their ends."""
    rng = np.random.default_rng(0)
    pr = arm_problem(rng)
    args = list(cost_args(pr))
    with pytest.raises(ValueError, match="number of states"):
        total_cost(ROBOT, *args[1:])
    with pytest.raises(ValueError, match="number of states"):
        solve_ocp(CRANE, 2, *args[1:], pr["lo"], pr["hi"], 5, 1e-4, 1e-9, 1e-9)
    wide = pr["U"][:, [0, 1, 1]].copy()
    with pytest.raises(ValueError, match="number of inputs"):
        euler_step(ARM, pr["x0"], wide[0], wide[0], *args[4:8])
    with pytest.raises(ValueError, match="tracked outputs"):
        gauss_newton_system(ARM, *args[1:11], np.ones(3), *args[12:])
    with pytest.raises(ValueError, match="positive integer"):
        make_ocp_plant(linear_rhs, linear_rhs_jac, linear_track, linear_penalty, 1, 1, 0, 2, 3)


@pytest.mark.parametrize("plant", sorted(PROBLEMS))
def test_prediction_model_jacobians_match_finite_differences(plant):
    rng = np.random.default_rng(5)
    pr = PROBLEMS[plant](rng)
    x, u, d = pr["x0"], pr["U"][0], pr["D"][0]
    args = (pr["plant"],)
    fr = (pr["p"], pr["fk"], pr["fp"], pr["T"])
    xn, A, B = euler_step_jacobians(*args, x, u, d, *fr)
    # the same step to rounding: the Jacobian kernel computes f by its own formula, and
    # code compiled in another order may round it apart by an ulp (README "Compilation")
    np.testing.assert_allclose(xn, euler_step(*args, x, u, d, *fr), rtol=1e-14, atol=0)
    fx = lambda z: euler_step(*args, z, u, d, *fr)  # noqa: E731
    fu = lambda w: euler_step(*args, x, w, d, *fr)  # noqa: E731
    eps = 1e-7 if plant == "crane" else 1e-6
    np.testing.assert_allclose(A, central_difference_jacobian(fx, x, eps), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(B, central_difference_jacobian(fu, u, eps), rtol=1e-5, atol=1e-9)


def test_prediction_model_is_euler_on_the_plant_model():
    """Eq. (4) on the shared plant physics: x + T f(x, u + d - h_f) for the arm."""
    rng = np.random.default_rng(0)
    pr = arm_problem(rng)
    model = ArmModel()
    fr = default_arm_friction(0.05)
    x, u, d = pr["x0"], pr["U"][0], pr["D"][0]
    # the friction torque by the regressor of eq. (18), independent of the kernels
    h = (regressor(x[2:], fr) * fr.theta()).sum(-1)
    expected = x + pr["T"] * model.f(x, u + d - h)
    np.testing.assert_allclose(
        euler_step(ARM, x, u, d, pr["p"], pr["fk"], pr["fp"], pr["T"]), expected, rtol=1e-13
    )
    crane = CraneModel()
    prc = crane_problem(rng)
    x, u = prc["x0"], prc["U"][0]
    np.testing.assert_allclose(
        euler_step(CRANE, x, u, np.zeros(2), prc["p"], *no_friction(2), 0.002),
        x + 0.002 * crane.f(x, u), rtol=1e-12,
    )


def lqr_problem(rng, nx=3, nu=2, N=12):
    Ac = rng.normal(scale=0.5, size=(nx, nx))
    Bc = rng.normal(size=(nx, nu))
    T = 0.05
    return Ac, Bc, T, N


def riccati_solution(Ad, Bd, Q, R, QN, x0, N):
    """Finite-horizon discrete LQR by the backward Riccati recursion (independent truth)."""
    P = QN
    K = []
    for _ in range(N):
        k = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ k)
        K.append(k)
    K = K[::-1]
    x = x0.copy()
    U = []
    for i in range(N):
        u = -K[i] @ x
        U.append(u)
        x = Ad @ x + Bd @ u
    return np.array(U), 0.5 * x0 @ P @ x0


@pytest.mark.parametrize("method", ["gauss-newton", "cg", "gradient"])
def test_linear_quadratic_problem_reaches_the_lqr_solution(method):
    rng = np.random.default_rng(11)
    nx, nu = 3, 2
    Ac, Bc, T, N = lqr_problem(rng, nx, nu)
    q = rng.uniform(1, 5, size=nx)
    r = rng.uniform(0.5, 2, size=nu)
    qN = rng.uniform(1, 5, size=nx)
    x0 = rng.normal(size=nx)
    Ad, Bd = np.eye(nx) + T * Ac, T * Bc
    U_lqr, J_lqr = riccati_solution(Ad, Bd, np.diag(q), np.diag(r), np.diag(qN), x0, N)
    p = np.concatenate([Ac.ravel(), Bc.ravel()])
    zeros = np.zeros
    args = (LINEAR, S.METHODS[method], x0, zeros((N, nu)), zeros((N, nu)), p, LIN_FK, LIN_FP,
            T, zeros((N + 1, nx)),
            zeros((N + 1, nx)), zeros((N, nu)), q, zeros(nx), r, qN, zeros(nx), zeros(2),
            np.full(nu, -1e6), np.full(nu, 1e6))
    iters = {"gauss-newton": 20, "cg": 2000, "gradient": 20000}[method]
    # first-order methods cannot reduce the gradient far below sqrt(machine eps) * |g0|
    tol = 1e-11 if method == "gauss-newton" else 1e-6
    U, status, it, J, gnorm = solve_ocp(*args, iters, tol, 0.0, 1e-12)
    assert SolverStatus(status).label == "converged", (it, gnorm)
    tol_u = 1e-8 if method == "gauss-newton" else 1e-6
    np.testing.assert_allclose(U, U_lqr, rtol=tol_u, atol=tol_u)
    assert J == pytest.approx(J_lqr, rel=1e-10)
    if method == "gauss-newton":
        assert it <= 2  # a quadratic problem: one Newton step


def box_problem():
    """A linear-quadratic problem whose optimum saturates several inputs:
    ``(x0, N, nu, lo, hi, the solver arguments from p to pen, the generator after its
    draws)``."""
    rng = np.random.default_rng(2)
    nx, nu = 3, 2
    Ac, Bc, T, N = lqr_problem(rng, nx, nu)
    q, r, qN = np.ones(nx) * 10, np.ones(nu) * 0.1, np.ones(nx) * 10
    x0 = np.array([2.0, -1.0, 1.5])
    p = np.concatenate([Ac.ravel(), Bc.ravel()])
    lo, hi = np.array([-0.5, -0.3]), np.array([0.4, 0.3])
    z = np.zeros
    common = (p, LIN_FK, LIN_FP, T, z((N + 1, nx)), z((N + 1, nx)),
              z((N, nu)), q, z(nx), r, qN, z(nx), z(2))
    return x0, N, nu, lo, hi, common, rng


def test_active_bounds_give_the_projected_optimum():
    """With tight bounds the solution satisfies the box KKT conditions and beats every
    feasible perturbation."""
    x0, N, nu, lo, hi, common, rng = box_problem()
    z = np.zeros
    U, status, it, J, gnorm = solve_ocp(LINEAR, 2, x0, z((N, nu)), z((N, nu)),
                                          *common, lo, hi, 50, 1e-10, 0.0, 1e-12)
    assert SolverStatus(status).label == "converged"
    active = (np.isclose(U, lo) | np.isclose(U, hi)).sum()
    assert active >= 3
    cost = lambda V: total_cost(LINEAR, x0, V, z((N, nu)), *common)  # noqa: E731
    for _ in range(200):
        V = np.clip(U + rng.normal(scale=0.05, size=U.shape), lo, hi)
        assert cost(V) >= J - 1e-12
    _, G = cost_and_gradient(LINEAR, x0, U, z((N, nu)), *common)
    assert S.projected_gradient_norm(U, G, lo, hi) < 1e-8


def test_methods_agree_on_the_arm():
    """The paper's conjugate gradients and the default reach the same optimum on a
    well-conditioned arm problem (both from the same start)."""
    rng = np.random.default_rng(4)
    pr = arm_problem(rng, N=6, penalty=False)
    pr["q"] = np.array([10.0, 10.0])
    pr["qN"] = pr["q"]
    pr["r"] = np.array([1e-3, 1e-3])
    pr["x0"] = np.array([0.3, -0.4, 0.5, -0.5])
    args = cost_args(pr)
    out = {}
    for m, iters in (("gauss-newton", 50), ("cg", 5000)):
        U, status, it, J, gnorm = solve_ocp(
            pr["plant"], S.METHODS[m], *args[1:], pr["lo"], pr["hi"], iters, 1e-9, 0.0, 1e-12
        )
        out[m] = J
    assert out["cg"] == pytest.approx(out["gauss-newton"], rel=1e-6)


def test_non_finite_problem_reports_failure():
    rng = np.random.default_rng(0)
    pr = robot_problem(rng)
    pr["x0"] = np.array([np.nan, 0.0, 0.0])
    args = cost_args(pr)
    U, status, it, J, gnorm = solve_ocp(pr["plant"], 2, *args[1:], pr["lo"], pr["hi"], 10,
                                          1e-6, 1e-9, 1e-9)
    assert SolverStatus(status).label == "failed"


def _ill_conditioned_lqr():
    rng = np.random.default_rng(11)
    nx, nu = 3, 2
    Ac, Bc, T, N = lqr_problem(rng, nx, nu)
    q = rng.uniform(1, 5, size=nx)
    r = rng.uniform(0.5, 2, size=nu) * 1e-3
    qN = rng.uniform(1, 5, size=nx)
    x0 = rng.normal(size=nx)
    Ad, Bd = np.eye(nx) + T * Ac, T * Bc
    U_lqr, J_lqr = riccati_solution(Ad, Bd, np.diag(q), np.diag(r), np.diag(qN), x0, N)
    z = np.zeros
    args = (x0, z((N, nu)), z((N, nu)), np.concatenate([Ac.ravel(), Bc.ravel()]),
            LIN_FK, LIN_FP, T, z((N + 1, nx)), z((N + 1, nx)),
            z((N, nu)), q, z(nx), r, qN, z(nx), z(2), np.full(nu, -1e6), np.full(nu, 1e6))
    return args, J_lqr


@pytest.mark.parametrize("method", ["gradient", "cg", "gauss-newton"])
def test_default_stopping_rules_never_call_a_stall_converged(method):
    """With the default tolerances (tol_grad 1e-4, tol_cost 1e-9) a solve that says
    "converged" is at the optimum; first-order methods that stop early say "stalled" or
    "max-iterations"."""
    args, J_lqr = _ill_conditioned_lqr()
    U, status, it, J, gnorm = solve_ocp(LINEAR, S.METHODS[method], *args, 300,
                                          1e-4, 1e-9, 1e-9)
    name = SolverStatus(status).label
    if method == "gauss-newton":
        assert name == "converged"
        assert J == pytest.approx(J_lqr, rel=1e-9)
    if name == "converged":
        assert gnorm <= 1e-4 or method == "gauss-newton"
    else:
        assert name in ("stalled", "max-iterations")
        assert gnorm > 1e-4


@pytest.mark.parametrize("method", ["gradient", "cg"])
def test_first_order_methods_reach_the_box_optimum(method):
    x0, N, nu, lo, hi, common, rng = box_problem()
    z = np.zeros
    U_gn, _, _, J_gn, _ = solve_ocp(LINEAR, 2, x0, z((N, nu)), z((N, nu)), *common,
                                      lo, hi, 50, 1e-12, 0.0, 1e-12)
    U, status, it, J, gnorm = solve_ocp(LINEAR, S.METHODS[method], x0, z((N, nu)),
                                          z((N, nu)), *common, lo, hi, 20000, 1e-8, 0.0,
                                          1e-12)
    assert SolverStatus(status).label == "converged", (it, gnorm)
    assert J == pytest.approx(J_gn, rel=1e-9)
    np.testing.assert_allclose(U, U_gn, atol=1e-6)


def test_robot_friction_value_and_derivative_agree_near_zero():
    """The realised-speed map and its derivative describe the same function, also where
    friction stops the drive (the solver's value and Jacobian paths must agree)."""
    from nmpc_gym.plants.mobile_robot.model import (
        robot_realised_speed,
        robot_realised_speed_and_derivative,
    )

    for eps in (0.0, 0.005, 0.08):
        fk, fp = friction_arrays(default_drive_friction(eps))
        for w in np.concatenate([np.linspace(-0.1, 0.1, 201), [-1e-4, 1e-4, 0.5, -0.7]]):
            for j in range(2):
                v, dv = robot_realised_speed_and_derivative(w, fk, fp, j)
                assert v == robot_realised_speed(w, fk, fp, j)
                assert abs(v) <= abs(w) and v * w >= 0  # never adds or reverses speed
                h = 1e-7
                if abs(abs(w) - 0.0) > 1e-6:
                    fd = (robot_realised_speed(w + h, fk, fp, j)
                          - robot_realised_speed(w - h, fk, fp, j))
                    if abs(fd / (2 * h) - dv) > 1e-4:
                        # only at the kink where friction starts to stop the drive
                        vp = robot_realised_speed(w + 1e-3, fk, fp, j)
                        vm = robot_realised_speed(w - 1e-3, fk, fp, j)
                        assert vp == 0.0 or vm == 0.0, (eps, w, j, fd / (2 * h), dv)


def test_solver_takes_a_takagi_sugeno_friction_model():
    """The prediction model evaluates the friction model it is given by its kernel: with a
    Takagi-Sugeno model the Euler step subtracts that model's friction (numpy formula),
    and the adjoint gradient still matches finite differences."""
    from tests.helpers import random_takagi_sugeno, takagi_sugeno_torque

    rng = np.random.default_rng(8)
    pr = arm_problem(rng, N=5)
    ts = random_takagi_sugeno(seed=4, n_joints=2, scale=2.0, odd=True)
    pr.update(fkp(ts))
    x, u, d = pr["x0"], pr["U"][0], pr["D"][0]
    expected = x + pr["T"] * ArmModel().f(x, u + d - takagi_sugeno_torque(ts, x[2:]))
    np.testing.assert_allclose(
        euler_step(ARM, x, u, d, pr["p"], pr["fk"], pr["fp"], pr["T"]), expected, rtol=1e-13
    )
    J, G = cost_and_gradient(*cost_args(pr))
    Gfd = fd_gradient(pr, 1e-6)
    np.testing.assert_allclose(G, Gfd, rtol=2e-5, atol=2e-5 * np.abs(Gfd).max())

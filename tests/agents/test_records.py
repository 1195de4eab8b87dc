"""The records that carry the compiled controller's data and the named status codes."""

import numpy as np
import pytest

from nmpc_gym.agents import solver as S
from nmpc_gym.agents.ekf import ExtendedKalmanFilter
from nmpc_gym.agents.ekf_kernels import _update_kernel
from nmpc_gym.agents.records import (
    InputBounds,
    OCPWeights,
    PredictionModel,
    SolverOptions,
    Tracking,
    problem_records,
)
from nmpc_gym.agents.status import SetupOutcome, SolverStatus, UpdateCode
from nmpc_gym.envs._kernels import HEADER, N_HEADER, EnvConstants, pack_static
from nmpc_gym.envs.status import StepCode, termination_reason
from nmpc_gym.models.friction import no_friction
from tests.linear_plant import linear_penalty, linear_rhs, linear_rhs_jac, linear_track

#: 2 states (both tracked), 1 input
LINEAR = S.make_ocp_plant(linear_rhs, linear_rhs_jac, linear_track, linear_penalty, 1, 1, 2, 1,
                          2)


def _problem(rng, N=5):
    Ac = rng.normal(scale=0.5, size=(2, 2))
    Bc = rng.normal(size=(2, 1))
    fk, fp = no_friction(1)
    model = PredictionModel(np.concatenate([Ac.ravel(), Bc.ravel()]), fk, fp, 0.1)
    ref = Tracking(rng.normal(size=(N + 1, 2)), rng.normal(size=(N + 1, 2)),
                   rng.normal(size=(N, 1)))
    wts = OCPWeights(np.array([2.0, 3.0]), np.array([0.5, 0.25]), np.array([0.1]),
                     np.array([4.0, 5.0]), np.array([1.0, 2.0]), np.zeros(2))
    return Ac, Bc, model, ref, wts


def test_total_cost_of_the_records_is_the_cost_of_the_equations():
    """``total_cost`` reads each field of the records where the cost of the module
    docstring puts it: the Euler rollout of the linear plant and the weighted sums."""
    rng = np.random.default_rng(1)
    Ac, Bc, model, ref, wts = _problem(rng)
    N = ref.Ur.shape[0]
    x0, U, D = rng.normal(size=2), rng.normal(size=(N, 1)), rng.normal(size=(N, 1))
    x, J = x0.copy(), 0.0
    for i in range(N + 1):
        q, s = (wts.q, wts.s) if i < N else (wts.qN, wts.sN)
        J += 0.5 * (q @ (x - ref.Yd[i]) ** 2 + s @ (x - ref.Xd[i]) ** 2)
        if i < N:
            J += 0.5 * wts.r @ (U[i] - ref.Ur[i]) ** 2
            x = x + model.T * (Ac @ x + Bc @ (U[i] + D[i]))
    assert S.total_cost(LINEAR, x0, U, D, model, ref, wts) == pytest.approx(J, rel=1e-12)
    X = S.simulate(LINEAR, x0, U, D, model)
    np.testing.assert_allclose(X[-1], x, rtol=1e-12)


def test_records_built_per_call_reuse_the_compiled_specialisation():
    """A record of the same field types (new arrays, other values) is the same numba type:
    no new specialisation of the solver."""
    rng = np.random.default_rng(2)
    _, _, model, ref, wts = _problem(rng)
    N = ref.Ur.shape[0]
    bounds = InputBounds(np.array([-1.0]), np.array([1.0]))
    opts = SolverOptions(S.METHODS["gauss-newton"], 20, 1e-8, 1e-12, 1e-9)
    x0 = rng.normal(size=2)
    first = S.solve_ocp(LINEAR, x0, np.zeros((N, 1)), np.zeros((N, 1)), model, ref, wts, bounds,
                        opts)
    n = len(S.solve_ocp.overloads)
    _, _, model2, ref2, wts2 = _problem(np.random.default_rng(3))
    again = S.solve_ocp(LINEAR, x0, np.zeros((N, 1)), np.zeros((N, 1)),
                        model2._replace(T=0.05), ref2, wts2,
                        InputBounds(np.array([-2.0]), np.array([2.0])),
                        opts._replace(max_iter=5))
    assert len(S.solve_ocp.overloads) == n
    # the fields of an OCPSolution as a plain tuple (no NamedTuple boxed per call), the
    # status a SolverStatus code
    first, again = S.OCPSolution(*first), S.OCPSolution(*again)
    assert type(first.status) is int and SolverStatus(again.status) in SolverStatus
    assert first.status == SolverStatus.CONVERGED
    assert np.all(np.abs(first.U) <= 1.0)


def test_solver_status_labels():
    assert [s.label for s in SolverStatus] == list(S.STATUS_NAMES)
    assert SolverStatus(3).label == "failed"
    assert SolverStatus.MAX_ITERATIONS.label == "max-iterations"
    assert len({int(c) for c in UpdateCode}) == len(UpdateCode)
    assert SetupOutcome.READY == 0


def test_update_kernel_returns_named_codes():
    x, P, H, R = np.zeros(2), np.eye(2), np.eye(2), np.eye(2)
    code, *_ = _update_kernel(x, P, np.ones(2), np.zeros(2), H, R, 0.0, False)
    assert code is UpdateCode.UPDATED
    code, *_ = _update_kernel(x, P, np.array([np.nan, 0.0]), np.zeros(2), H, R, 0.0, False)
    assert code is UpdateCode.NONFINITE_MEASUREMENT
    code, *_ = _update_kernel(x, P, np.full(2, 100.0), np.zeros(2), H, R, 1.0, False)
    assert code is UpdateCode.REJECTED_OUTLIER
    code, *_ = _update_kernel(x, P, np.full(2, 100.0), np.zeros(2), H, R, 1.0, True)
    assert code is UpdateCode.FORCED
    code, *_ = _update_kernel(x, P, np.ones(2), np.zeros(2), H, -10.0 * R, 0.0, False)
    assert code is UpdateCode.NOT_POSITIVE_DEFINITE
    ekf = ExtendedKalmanFilter(lambda x, u: (x, np.eye(2)), lambda x: (x, np.eye(2)),
                               np.zeros(2), np.eye(2), np.eye(2), np.eye(2))
    assert ekf.update(np.array([np.nan, 1.0])).status == "rejected_nonfinite"


def test_problem_records_name_what_is_missing():
    with pytest.raises(ValueError, match=r"lacks the entries \['hi', 'lo'\]"):
        problem_records({k: None for k in ("p", "fk", "fp", "T", "Yd", "Xd", "Ur", "q", "s",
                                           "r", "qN", "sN", "pen")})


def test_termination_reason_of_step_codes():
    reasons = ("joint_limit", "reference_lost", "numerical_divergence")
    assert termination_reason(reasons, StepCode.RUNNING) is None
    assert termination_reason(reasons, 2.0) == "reference_lost"
    assert termination_reason(reasons, 3) == "numerical_divergence"
    with pytest.raises(ValueError, match="no termination"):
        termination_reason(reasons, StepCode.REFUSED_ACTION)
    with pytest.raises(ValueError, match="1..3"):
        termination_reason(reasons, 4)


def test_pack_static_lays_out_the_constants():
    c = EnvConstants(nu=2, ny=3, n_track=2, limits=np.array([7.0]), work_size=4, code_lost=2,
                     code_diverged=3, dt=0.01, n_sub=5, preview=4, effort_weight=0.1,
                     cost_cap=9.0, termination_penalty=50.0, max_tracking_error=0.5,
                     u_low=np.array([-1.0, -2.0]), u_high=np.array([1.0, 2.0]),
                     noise_std=np.array([0.1, 0.2, 0.3]), error_scale=np.array([1.0, 2.0]),
                     reward_scale=np.array([3.0, 4.0]), state_bounds=np.array([10.0, 20.0]),
                     p=np.array([0.5, 0.6, 0.7]), reward_mode=1, n_features=6)
    static = pack_static(c)
    head = dict(zip(HEADER, static[:N_HEADER]))
    assert head["code_lost"] == 2 and head["code_diverged"] == 3 and head["n_limits"] == 1
    assert head["nx"] == 2 and head["n_features"] == 6 and head["dt"] == 0.01
    o = N_HEADER
    np.testing.assert_array_equal(static[o:o + 4], [-1.0, -2.0, 1.0, 2.0])
    np.testing.assert_array_equal(static[o + 4:o + 10], 0.0)  # the episode's disturbance
    np.testing.assert_array_equal(static[-3:], c.p)
    assert static.size == N_HEADER + 5 * 2 + 2 * 2 + 3 + 1 + 2 + 3
    with pytest.raises(TypeError, match="EnvConstants"):
        pack_static(tuple(c))

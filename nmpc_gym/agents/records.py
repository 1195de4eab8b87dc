"""Records that carry the compiled controller's data: the optimal control problem's
prediction model, references, weights, input bounds and solver options, its solution,
and the EKF's model, state, settings and work arrays.

They are :class:`typing.NamedTuple` classes: numba passes them to compiled code as
heterogeneous tuples (fields by name, no copy), the types of their fields are the
record's numba type, so a record built per call with fields of the same types (float64
C-contiguous arrays of the same dimensions, ``int``, ``float``, ``bool``, the same
compiled functions) reuses the compiled specialisation, also from numba's disk cache.
Arrays are float64 and C-contiguous unless said otherwise; ``N`` is the horizon, ``nx``,
``nu``, ``ny`` the plant's numbers of states, inputs and tracked outputs, ``nz`` the
EKF's augmented state and ``m`` the measurement's size.

Work arrays of the solver's inner functions, called several times per solve, stay
positional arguments: unpacking a record costs reference-count updates per array and
call.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "ControlSetup",
    "FilterModel",
    "FilterSettings",
    "FilterState",
    "FilterWork",
    "FusedStep",
    "InputBounds",
    "OCPSolution",
    "OCPWeights",
    "PredictionModel",
    "SetupInputs",
    "SolverOptions",
    "Tracking",
    "problem_records",
]


# ------------------------------------------------------------------ optimal control problem
class PredictionModel(NamedTuple):
    """The prediction model of eq. (4): the plant's params, its friction model and the
    sample time."""

    p: np.ndarray
    """The plant's packed params (``PlantSpec`` ``params.as_array()``)."""
    fk: Any
    """The friction model's compiled kernel (:mod:`nmpc_gym.models.friction`)."""
    fp: np.ndarray
    """The friction model's array (2-D, as ``friction_arrays`` gives it)."""
    T: float
    """Sample time [s], the Euler step."""


class Tracking(NamedTuple):
    """The references of one problem."""

    Yd: np.ndarray
    """Tracked-output references ``y_d,i``, shape (N + 1, ny), the plant's output units."""
    Xd: np.ndarray
    """State references ``x_d,i``, shape (N + 1, nx) (zero where ``S`` is zero)."""
    Ur: np.ndarray
    """Input references ``u_r,i`` that ``R`` weighs ``u_i`` against, shape (N, nu), the
    plant's input units (zeros where ``R`` weighs ``u`` itself)."""


class OCPWeights(NamedTuple):
    """The diagonal weights of the cost (see :mod:`nmpc_gym.agents.solver`); units: the
    inverse squares of the weighted quantities' units."""

    q: np.ndarray
    """``Q``: tracked-output error weights, shape (ny,)."""
    s: np.ndarray
    """``S``: state error weights, shape (nx,)."""
    r: np.ndarray
    """``R``: input weights, shape (nu,)."""
    qN: np.ndarray
    """``Q_N``: terminal output weights, shape (ny,)."""
    sN: np.ndarray
    """``S_N``: terminal state weights, shape (nx,)."""
    pen: np.ndarray
    """``(weight, limit)`` of the plant's state-constraint penalty, shape (2,) (zero
    weight: off; the limit's meaning is the plant's, see ``penalty_residuals``)."""


class InputBounds(NamedTuple):
    """The box of the inputs, the plant's input units."""

    lo: np.ndarray
    """Lower limits, shape (nu,)."""
    hi: np.ndarray
    """Upper limits, shape (nu,), ``lo <= hi``."""


class SolverOptions(NamedTuple):
    """Options of :func:`~nmpc_gym.agents.solver.solve_ocp`."""

    method: int
    """``METHOD_GRADIENT`` (0), ``METHOD_CG`` (1) or ``METHOD_GAUSS_NEWTON`` (2)."""
    max_iter: int
    """Iteration cap (>= 0)."""
    tol_grad: float
    """Converged when the projected gradient norm is below this."""
    tol_cost: float
    """Converged (Gauss-Newton) or stalled (first-order) when an iteration decreases the
    cost by less than this, relatively."""
    mu0: float
    """Initial Levenberg damping of the Gauss-Newton Hessian, relative to its largest
    diagonal entry."""


class OCPSolution(NamedTuple):
    """What :func:`~nmpc_gym.agents.solver.solve_ocp` returns."""

    U: np.ndarray
    """The controls, shape (N, nu)."""
    status: int
    """A :class:`~nmpc_gym.agents.status.SolverStatus`."""
    iterations: int
    """Iterations done."""
    cost: float
    """The cost ``J(U)``."""
    gradient_norm: float
    """The projected gradient norm at ``U``."""


def problem_records(problem: dict) -> tuple[PredictionModel, Tracking, OCPWeights,
                                            InputBounds]:
    """``(model, tracking, weights, bounds)`` of a problem dict (the keys of
    :meth:`NMPCPolicy.problem_data <nmpc_gym.agents.nmpc.NMPCPolicy.problem_data>`)."""
    missing = sorted({"p", "fk", "fp", "T", "Yd", "Xd", "Ur", "q", "s", "r", "qN", "sN",
                      "pen", "lo", "hi"} - set(problem))
    if missing:
        raise ValueError(f"the problem lacks the entries {missing}")
    P = problem
    return (PredictionModel(P["p"], P["fk"], P["fp"], float(P["T"])),
            Tracking(P["Yd"], P["Xd"], P["Ur"]),
            OCPWeights(P["q"], P["s"], P["r"], P["qN"], P["sN"], P["pen"]),
            InputBounds(P["lo"], P["hi"]))


# ------------------------------------------------------------------ extended Kalman filter
class FilterModel(NamedTuple):
    """The EKF's augmented model (:class:`~nmpc_gym.agents.augmented.AugmentedModel`)
    as the compiled fused step takes it."""

    rhs_jac: Any
    """The plant's compiled ``rhs_jac`` kernel (dynamics and Jacobians)."""
    rhs: Any
    """The plant's compiled ``rhs`` kernel."""
    measure: Any
    """The plant's compiled ``measure`` kernel (measurement and its Jacobian)."""
    p: np.ndarray
    """The filter model's packed params (nominal; estimated ones are in the state)."""
    fk: Any
    """The filter model's friction kernel."""
    fp: np.ndarray
    """The filter model's friction array."""
    fmask: np.ndarray
    """Which entries of ``fp`` the estimated friction scale multiplies (0/1), ``fp``'s
    shape."""
    dt: float
    """Sample time [s]."""
    n_sub: int
    """Euler substeps per sample."""
    nx: int
    """The plant's number of states."""
    order: int
    """The disturbance model: 0 none, 1 constant, 2 constant plus linear."""
    pidx: np.ndarray
    """Per estimated parameter, its index into ``p`` (-1: the friction scale), int64."""


class FilterState(NamedTuple):
    """The EKF's estimate."""

    z: np.ndarray
    """The augmented state estimate, shape (nz,)."""
    P: np.ndarray
    """Its covariance, shape (nz, nz)."""


class FilterSettings(NamedTuple):
    """The EKF's noise, gate and box."""

    lo: np.ndarray
    """Lower bounds of the estimate, shape (nz,) (``-inf``: free)."""
    hi: np.ndarray
    """Upper bounds of the estimate, shape (nz,) (``inf``: free)."""
    Q: np.ndarray
    """Process noise covariance, shape (nz, nz)."""
    R: np.ndarray
    """Measurement noise covariance, shape (m, m)."""
    threshold: float
    """NIS gate threshold (0: no gate)."""
    force: bool
    """Accept an outlier (with an inflated covariance): the rejections in a row reached
    ``max_rejections``."""


class FilterWork(NamedTuple):
    """The fused step's work arrays."""

    w: np.ndarray
    """The plant's work array (``work_size`` floats)."""
    ym: np.ndarray
    """Measurement, shape (m,)."""
    Hx: np.ndarray
    """The plant's measurement Jacobian, shape (m, nx)."""
    H: np.ndarray
    """The augmented measurement Jacobian (zeros outside the plant's columns), shape
    (m, nz)."""


class FusedStep(NamedTuple):
    """The result of the EKF's fused predict and update
    (:func:`~nmpc_gym.agents.augmented._fused_step`)."""

    finite: bool
    """Whether the prediction is finite (if not, the rest is the previous estimate)."""
    code: int
    """The update's :class:`~nmpc_gym.agents.status.UpdateCode`."""
    nis: float
    """The normalised innovation squared (NaN where not computed)."""
    z_pred: np.ndarray
    """The predicted (projected) estimate, shape (nz,)."""
    P_pred: np.ndarray
    """Its covariance, shape (nz, nz)."""
    z_new: np.ndarray
    """The updated estimate (before the projection onto the box), shape (nz,)."""
    P_new: np.ndarray
    """Its covariance, shape (nz, nz)."""
    innovation: np.ndarray
    """``y - g(z_pred)``, shape (m,)."""
    H: np.ndarray
    """The measurement Jacobian at ``z_pred``, shape (m, nz)."""


# ------------------------------------------------------------------ NMPC per-sample set-up
class SetupInputs(NamedTuple):
    """What the NMPC's set-up (:func:`~nmpc_gym.agents.control_step.control_setup`) takes
    beside the EKF's step."""

    rows: np.ndarray
    """The reference preview's first N + 1 rows, shape (N + 1, n_ref)."""
    init_idx: np.ndarray
    """Columns of ``rows`` the initial approximation reads, int64."""
    ty: np.ndarray
    """Columns of the tracked outputs, shape (ny,), int64."""
    sx: np.ndarray
    """States with a reference column, int64."""
    tx: np.ndarray
    """Their columns in ``rows``, ``sx``'s shape, int64."""
    U_prev: np.ndarray
    """The previous solution, shape (N, nu) (any (N, k) array when ``has_prev`` is
    false)."""
    has_prev: bool
    """Whether ``U_prev`` holds a previous solution."""
    ramp: np.ndarray
    """The time ahead of each horizon step [s], shape (N, 1)."""
    deviation: bool
    """Whether ``R`` weighs ``u - u_r`` (else ``u`` itself)."""
    compensate: bool
    """Whether the disturbance estimate enters the prediction model."""


class ControlSetup(NamedTuple):
    """The result of :func:`~nmpc_gym.agents.control_step.control_setup`: the EKF's
    step and, where ``outcome`` is ``SetupOutcome.READY``, the solver's inputs."""

    step: FusedStep
    """The EKF's fused step."""
    outcome: int
    """A :class:`~nmpc_gym.agents.status.SetupOutcome`."""
    x0: np.ndarray
    """The initial state, shape (nx,)."""
    D: np.ndarray
    """The disturbance over the horizon, shape (N, nu)."""
    Ur: np.ndarray
    """The initial approximation minus the disturbance, shape (N, nu)."""
    U0: np.ndarray
    """The warm start (shifted previous solution, clipped to the bounds), shape (N, nu)."""
    Yd: np.ndarray
    """Tracked-output references, shape (N + 1, ny)."""
    Xd: np.ndarray
    """State references, shape (N + 1, nx)."""
    Ur_cost: np.ndarray
    """What ``R`` weighs ``u`` against: ``Ur``, or zeros, shape (N, nu)."""

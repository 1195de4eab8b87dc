"""Named status codes of the compiled controller: the solver's result, the EKF update's
outcome and the outcome of the NMPC's per-sample set-up.

They are :class:`enum.IntEnum` members, so the compiled code (numba treats ``IntEnum``
members as integer constants) and Python share one definition; each code's meaning is
documented here only. Reports print a code by its :attr:`label` (the solver's) or its
name.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["SetupOutcome", "SolverStatus", "UpdateCode"]


class SolverStatus(IntEnum):
    """How :func:`~nmpc_gym.agents.solver.solve_ocp` (and the NMPC's solve) ended."""

    CONVERGED = 0
    """The projected gradient norm is below ``tol_grad``, or (Gauss-Newton) an iteration
    decreased the cost, or the model predicts a decrease, by less than ``tol_cost``
    relatively."""
    MAX_ITERATIONS = 1
    """The iteration cap was reached before convergence."""
    TIME_BUDGET = 2
    """The wall-time budget ran out (set by the Python caller, which keeps the clock)."""
    FAILED = 3
    """The cost is not finite at the warm start, or no Gauss-Newton step could be
    computed (the NMPC also reports a solve that could not be set up this way)."""
    STALLED = 4
    """A first-order method's steepest-descent step no longer decreases the cost while
    the projected gradient is above ``tol_grad``."""

    @property
    def label(self) -> str:
        """The name in reports and ``last_stats``: lower case, words joined by ``-``
        (``"max-iterations"``)."""
        return self.name.lower().replace("_", "-")


class UpdateCode(IntEnum):
    """The outcome of the EKF's measurement update (the compiled ``_update_kernel``)."""

    UPDATED = 0
    """The measurement was used."""
    REJECTED_OUTLIER = 1
    """The NIS exceeded the gate: the measurement was rejected, the estimate unchanged."""
    FORCED = 2
    """An outlier accepted after ``max_rejections`` consecutive rejections, with the
    prior covariance inflated by ``nis / threshold``."""
    NOT_POSITIVE_DEFINITE = 3
    """The innovation covariance ``H P H^T + R`` is not positive definite (the filter
    raises)."""
    NONFINITE_MEASUREMENT = 4
    """The measurement has a NaN or infinite entry: rejected, the estimate unchanged."""
    NONFINITE_PREDICTION = 5
    """The predicted measurement ``g(x)`` is not finite (the filter raises)."""
    NONFINITE_RESULT = 6
    """The updated estimate or covariance is not finite (the filter raises)."""


class SetupOutcome(IntEnum):
    """The outcome of the NMPC's compiled per-sample set-up
    (:func:`~nmpc_gym.agents.control_step.control_setup`)."""

    READY = 0
    """The EKF step succeeded and the problem is set up."""
    FILTER_FAILED = 1
    """The EKF's step failed (a non-finite prediction, or an update the filter raises
    for): nothing set up, the caller restarts the filter."""
    NONFINITE_ESTIMATE = 2
    """The estimate the filter keeps is not finite: nothing set up."""

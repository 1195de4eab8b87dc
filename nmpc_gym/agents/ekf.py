"""A generic discrete-time extended Kalman filter (Sections 1-4 of the paper).

The paper estimates the unmeasured part of the state (joint velocities, rope lengths)
together with the input disturbances "reduced on the system input" by an extended Kalman
filter for the augmented state. This module holds the filter itself, independent of the
plant; the augmented plant models are in :mod:`nmpc_gym.agents.estimation`.

Model (``n`` states, ``m`` outputs)::

    x_{k+1} = phi(x_k, u_k) + w_k,     w_k ~ N(0, Q)
    y_k     = g(x_k) + v_k,            v_k ~ N(0, R)

The user supplies ``transition(x, u) -> (phi(x, u), F)`` with ``F = d phi / d x`` and
``measurement(x) -> (g(x), H)`` with ``H = d g / d x`` (exact Jacobians).

Predict::

    x^-  = phi(x^+, u)
    P^-  = F P^+ F^T + Q

Update with the innovation ``nu = y - g(x^-)``::

    S    = H P^- H^T + R
    K    = P^- H^T S^-1
    NIS  = nu^T S^-1 nu
    x^+  = x^- + K nu
    P^+  = (I - K H) P^- (I - K H)^T + K R K^T        (Joseph form)

The Joseph form equals the textbook ``(I - K H) P^-`` in exact arithmetic but keeps ``P``
symmetric positive semi-definite under round-off; ``P`` is also symmetrised,
``P <- (P + P^T) / 2``, after every predict and update.

Robustness:

- A measurement with a NaN or infinite entry is rejected (status ``"rejected_nonfinite"``)
  and the estimate is left unchanged.
- Innovation gate: with ``gate = p`` (default 0.9999) a measurement whose NIS exceeds
  ``chi2.ppf(p, m)`` (the NIS is chi-square with ``m`` degrees of freedom for a consistent
  filter) is rejected as an outlier (status ``"rejected_outlier"``), again without changing
  the estimate. ``gate=None`` disables the gate.
- So that a real jump of the plant (or an initial estimate far outside ``P``) is not
  ignored forever, after ``max_rejections`` consecutive outliers (default 10) the next
  outlier is accepted anyway: ``P^-`` is first inflated by ``alpha = NIS / threshold``
  (so that the inflated NIS is at most the threshold) and the ordinary update follows
  (status ``"ok"``, ``forced=True``). Any accepted update resets the count.
- If a prediction or an update produces non-finite numbers a :class:`FloatingPointError`
  is raised and the previous estimate is kept.
- ``bounds = (lo, hi)`` (optional) projects the estimate onto a box after every predict
  and update (e.g. a physical parameter estimated as a state: a load mass stays in its
  documented range); ``-inf``/``inf`` leave an entry free.

Adaptive measurement noise (optional, ``adaptive_noise = beta``): measurement noise that
is larger than ``R`` says makes the filter chase it. After every accepted update the
diagonal of ``R`` is matched to the post-fit residual ``eps = y - g(x^+)`` with
exponential forgetting (residual-based covariance matching, Akhlaghi, Zhou and Huang,
"Adaptive adjustment of noise covariance in Kalman filter for dynamic state
estimation", IEEE PES GM 2017)::

    R_ii <- (1 - beta) R_ii + beta (eps_i^2 + (H^+ P^+ H^+T)_ii)

which is unbiased for a consistent filter (``E[eps eps^T] = R - H P^+ H^T``) and keeps
``R`` positive definite. So that ``R`` adapts within a few samples after a reset rather
than after ``1 / beta``, the weight of the ``k``-th sample since the reset is
``max(beta, 1 / (k + 1))`` (the initial ``R`` counting as one sample: a running mean
at first, exponential forgetting later). A measurement rejected by the gate (noise that
is larger than ``R`` says looks like an outlier until ``R`` has adapted, which would
otherwise keep ``R`` from ever adapting) updates ``R`` from its innovation instead,
``R_ii <- (1 - beta) R_ii + beta min(nu_i^2 - (H P^- H^T)_ii, c R_ii)`` (at least
``R_ii`` times the lower bound), each sample's contribution capped at ``c = `` the gate
threshold times ``R_ii``, so that one real outlier moves ``R`` by at most a factor
``1 + beta c``. ``beta`` sets the memory (about ``1 / beta`` samples); each
standard deviation ``sqrt(R_ii)`` is kept within ``noise_bounds = (lo, hi)`` times its
initial value, so a transient (a model error that the residual also contains) cannot
drive ``R`` to zero or to infinity. Off-diagonal entries of ``R`` are kept.

The numerical core runs in small compiled kernels (:mod:`nmpc_gym.agents.ekf_kernels`:
Cholesky factorisation of ``S``, no SciPy in the hot path; the gate threshold is computed
once).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from nmpc_gym.agents.ekf_kernels import (
    _as_real_array,
    _as_state,
    _predict_kernel,
    _update_kernel,
    check_covariance,
)
from nmpc_gym.agents.status import UpdateCode
from nmpc_gym.validation import check_int, check_number

__all__ = ["ExtendedKalmanFilter", "UpdateResult"]

TransitionFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
MeasurementFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of :meth:`ExtendedKalmanFilter.update`.

    ``status`` is ``"ok"`` (measurement used), ``"rejected_nonfinite"`` (NaN/inf entry,
    estimate unchanged) or ``"rejected_outlier"`` (NIS above the gate, estimate unchanged).
    """

    status: str
    """``"ok"``, ``"rejected_nonfinite"`` or ``"rejected_outlier"``."""
    nis: float
    """Normalised innovation squared ``nu^T S^-1 nu`` (NaN for a non-finite measurement)."""
    innovation: np.ndarray
    """Innovation ``nu = y - g(x^-)``, shape (m,)."""
    forced: bool = False
    """True when an outlier was accepted after ``max_rejections`` consecutive rejections
    (with the prior covariance inflated by ``nis / threshold``)."""

    @property
    def accepted(self) -> bool:
        """Whether the measurement changed the estimate."""
        return self.status == "ok"


# --------------------------------------------------------------------------------------
# the filter
# --------------------------------------------------------------------------------------
class ExtendedKalmanFilter:
    """Discrete-time extended Kalman filter with Joseph-form update and innovation gate.

    See the module docstring for the equations.

    Parameters
    ----------
    transition:
        ``transition(x, u) -> (x_next, F)``: the discrete-time model ``phi`` and its exact
        Jacobian ``F = d phi / d x`` (shapes ``(n,)`` and ``(n, n)``).
    measurement:
        ``measurement(x) -> (y, H)``: the output map ``g`` and ``H = d g / d x`` (shapes
        ``(m,)`` and ``(m, n)``). The filter never modifies the returned arrays.
    x0:
        Initial estimate, shape ``(n,)``.
    P0:
        Initial covariance, shape ``(n, n)``, symmetric positive semi-definite.
    Q:
        Process noise covariance, shape ``(n, n)``, symmetric positive semi-definite.
    R:
        Measurement noise covariance, shape ``(m, m)``, symmetric positive definite.
    gate:
        Probability ``p`` in (0, 1) of the chi-square innovation gate (threshold
        ``chi2.ppf(p, m)`` on the NIS); ``None`` disables the gate.
    max_rejections:
        Number of consecutive rejected outliers after which the next outlier is accepted
        with an inflated covariance (>= 0; 0 accepts every outlier, inflating ``P``).
    bounds:
        ``(lo, hi)``, each shape ``(n,)``, ``lo <= hi`` (``-inf``/``inf`` allowed): the box
        the estimate is projected onto after every step; ``None``: no bounds.
    adaptive_noise:
        Forgetting factor ``beta`` in (0, 1) of the measurement-noise adaptation (see the
        module docstring); ``None``: ``R`` stays fixed.
    noise_bounds:
        ``(lo, hi)`` with ``0 < lo <= 1 <= hi``: the range of the adapted standard
        deviations as multiples of the initial ones.

    Raises
    ------
    TypeError
        If ``transition`` or ``measurement`` is not callable, or an array holds
        non-real entries.
    ValueError
        If a shape does not match, a covariance is not symmetric positive
        (semi-)definite, ``gate`` is not in (0, 1), or the callables return arrays of
        the wrong shape at ``x0``.
    """

    def __init__(
        self,
        transition: TransitionFn,
        measurement: MeasurementFn,
        x0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
        gate: float | None = 0.9999,
        max_rejections: int = 10,
        bounds: tuple[ArrayLike, ArrayLike] | None = None,
        adaptive_noise: float | None = None,
        noise_bounds: tuple[float, float] = (0.5, 10.0),
    ):
        if not callable(transition):
            raise TypeError(f"transition must be callable, got {type(transition).__name__}")
        if not callable(measurement):
            raise TypeError(f"measurement must be callable, got {type(measurement).__name__}")
        x0 = _as_state("x0", x0)
        n = x0.shape[0]
        self._n = n
        self._transition = transition
        self._measurement = measurement
        y, H = self._call_measurement(x0)
        m = y.shape[0]
        self._m = m
        self._Q = check_covariance("Q", Q, n, definite=False)
        self._R = check_covariance("R", R, m, definite=True)
        if gate is None:
            self._gate = None
            self._threshold = 0.0
        else:
            self._gate = check_number("gate", gate, minimum=0.0, exclusive_minimum=True,
                                      maximum=math.nextafter(1.0, 0.0))
            self._threshold = float(chi2.ppf(self._gate, m))
        self.max_rejections = check_int("max_rejections", max_rejections, minimum=0)
        self._bounds = None
        if bounds is not None:
            if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
                raise TypeError(f"bounds must be a pair (lo, hi) of arrays or None, got "
                                f"{bounds!r}")
            lo = _as_real_array("bounds[0]", bounds[0])
            hi = _as_real_array("bounds[1]", bounds[1])
            if lo.shape != (n,) or hi.shape != (n,):
                raise ValueError(f"bounds must be two arrays of shape ({n},), got "
                                 f"{lo.shape} and {hi.shape}")
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
                raise ValueError("bounds need lo <= hi in every entry (no NaN)")
            self._bounds = (lo, hi)
        if adaptive_noise is None:
            self._beta = 0.0
        else:
            self._beta = check_number("adaptive_noise", adaptive_noise, minimum=0.0,
                                      exclusive_minimum=True,
                                      maximum=math.nextafter(1.0, 0.0))
        if not isinstance(noise_bounds, (tuple, list)) or len(noise_bounds) != 2:
            raise TypeError(f"noise_bounds must be a pair (lo, hi), got {noise_bounds!r}")
        nlo = check_number("noise_bounds[0]", noise_bounds[0], minimum=0.0,
                           exclusive_minimum=True, maximum=1.0)
        nhi = check_number("noise_bounds[1]", noise_bounds[1], minimum=1.0)
        self.noise_bounds = (nlo, nhi)
        self._R0 = self._R.copy()
        r0 = np.diag(self._R0)
        self._r_lo = nlo * nlo * r0
        self._r_hi = nhi * nhi * r0
        self.reset(x0, P0)

    # ------------------------------------------------------------------ helpers
    def _call_measurement(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y, H = self._measurement(x)
        y = np.asarray(y, dtype=np.float64)
        H = np.asarray(H, dtype=np.float64)
        if y.ndim != 1 or y.size == 0:
            raise ValueError(f"measurement(x) must return y of shape (m,), got {y.shape}")
        if H.shape != (y.shape[0], x.shape[0]):
            raise ValueError(
                f"measurement(x) must return H of shape ({y.shape[0]}, {x.shape[0]}), "
                f"got {H.shape}"
            )
        return y, H

    # ------------------------------------------------------------------ state
    @property
    def x(self) -> np.ndarray:
        """The current estimate (a copy), shape (n,)."""
        return self._x.copy()

    @property
    def P(self) -> np.ndarray:
        """The current covariance (a copy), shape (n, n)."""
        return self._P.copy()

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(lo, hi)`` of the estimate (copies), or None."""
        return None if self._bounds is None else (self._bounds[0].copy(),
                                                  self._bounds[1].copy())

    @property
    def adaptive_noise(self) -> float | None:
        """The forgetting factor of the noise adaptation, or None when ``R`` is fixed."""
        return self._beta if self._beta > 0.0 else None

    @property
    def R0(self) -> np.ndarray:
        """The initial measurement noise covariance (a copy; ``R`` adapts from it)."""
        return self._R0.copy()

    @property
    def Q(self) -> np.ndarray:
        """Process noise covariance (a copy)."""
        return self._Q.copy()

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance (a copy; the adapted one with ``adaptive_noise``)."""
        return self._R.copy()

    @property
    def dim_x(self) -> int:
        """State dimension n."""
        return self._n

    @property
    def dim_y(self) -> int:
        """Measurement dimension m."""
        return self._m

    @property
    def gate(self) -> float | None:
        """Gate probability, or None when the gate is off."""
        return self._gate

    @property
    def gate_threshold(self) -> float:
        """NIS threshold ``chi2.ppf(gate, m)`` (``inf`` when the gate is off)."""
        return self._threshold if self._gate is not None else math.inf

    @property
    def consecutive_rejections(self) -> int:
        """Number of outliers rejected in a row since the last accepted measurement."""
        return self._rejections

    def reset(self, x0: ArrayLike, P0: ArrayLike) -> None:
        """Restart from estimate ``x0`` (shape (n,)) and covariance ``P0`` (shape (n, n),
        symmetric positive semi-definite); the outlier count is cleared and an adapted
        ``R`` returns to its initial value."""
        x0 = _as_state("x0", x0, self._n)
        P0 = check_covariance("P0", P0, self._n, definite=False)
        self._x = self._project(x0)
        self._P = P0
        self._rejections = 0
        self._R = self._R0.copy()
        self._n_adapted = 0

    def _project(self, x: np.ndarray) -> np.ndarray:
        if self._bounds is None:
            return x
        return np.minimum(np.maximum(x, self._bounds[0]), self._bounds[1])

    # ------------------------------------------------------------------ filter steps
    def predict(self, u: object) -> None:
        """Time update with input ``u``: ``x <- phi(x, u)``, ``P <- F P F^T + Q``.

        Raises
        ------
        FloatingPointError
            If the prediction is not finite (the previous estimate is kept).
        ValueError
            If ``transition`` returns arrays of the wrong shape.
        """
        x_next, F = self._transition(self._x, u)
        n = self._n
        if type(x_next) is not np.ndarray or x_next.dtype != np.float64:
            x_next = np.asarray(x_next, dtype=np.float64)
        if type(F) is not np.ndarray or F.dtype != np.float64:
            F = np.asarray(F, dtype=np.float64)
        if x_next.shape != (n,) or F.shape != (n, n):
            raise ValueError(
                f"transition(x, u) must return shapes ({n},) and ({n}, {n}), got "
                f"{x_next.shape} and {F.shape}"
            )
        P, finite = _predict_kernel(x_next, self._P, F, self._Q)
        if not finite:
            raise FloatingPointError(
                "EKF prediction is not finite (the transition diverged or was evaluated "
                "outside its domain); the previous estimate is kept"
            )
        self._x = self._project(x_next.copy())
        self._P = P

    def update(self, y: ArrayLike) -> UpdateResult:
        """Measurement update with ``y`` (shape (m,)); see the module docstring.

        Returns
        -------
        UpdateResult
            Status, NIS and innovation. Rejected measurements leave the estimate unchanged.

        Raises
        ------
        ValueError
            If ``y`` does not have shape (m,).
        FloatingPointError
            If the innovation covariance is not positive definite or the update is not
            finite (the previous estimate is kept).
        """
        if type(y) is not np.ndarray or y.dtype != np.float64:
            y = _as_real_array("y", y)
        if y.shape != (self._m,):
            raise ValueError(f"y must have shape ({self._m},), got {y.shape}")
        y_pred, H = self._measurement(self._x)
        if type(y_pred) is not np.ndarray or y_pred.dtype != np.float64:
            y_pred = np.asarray(y_pred, dtype=np.float64)
        if type(H) is not np.ndarray or H.dtype != np.float64:
            H = np.asarray(H, dtype=np.float64)
        force = self._rejections >= self.max_rejections
        code, nis, xn, Pn, v = _update_kernel(
            self._x, self._P, y, y_pred, H, self._R, self._threshold, force
        )
        return self._finish_update(code, nis, xn, Pn, v, H, y)

    def _finish_update(self, code, nis, xn, Pn, v, H, y) -> UpdateResult:
        """Apply the result of ``_update_kernel`` (the shared tail of :meth:`update`);
        ``code`` is an :class:`~nmpc_gym.agents.status.UpdateCode`."""
        if code in (UpdateCode.UPDATED, UpdateCode.REJECTED_OUTLIER, UpdateCode.FORCED):
            if code == UpdateCode.REJECTED_OUTLIER:
                self._rejections += 1
                if self._beta > 0.0:
                    self._adapt_noise_rejected(v, H)
                return UpdateResult("rejected_outlier", nis, v)
            self._x = self._project(xn)
            self._P = Pn
            self._rejections = 0
            if self._beta > 0.0:
                self._adapt_noise(y)
            return UpdateResult("ok", nis, v, code == UpdateCode.FORCED)
        if code == UpdateCode.NONFINITE_MEASUREMENT:
            return UpdateResult("rejected_nonfinite", math.nan, v)
        if code == UpdateCode.NONFINITE_PREDICTION:
            raise FloatingPointError("the predicted measurement g(x) is not finite")
        if code == UpdateCode.NOT_POSITIVE_DEFINITE:
            raise FloatingPointError(
                "innovation covariance H P H^T + R is not positive definite; the previous "
                "estimate is kept"
            )
        raise FloatingPointError("EKF update is not finite; the previous estimate is kept")

    def _adapt_noise(self, y: np.ndarray) -> None:
        """Residual-based covariance matching of ``diag(R)`` (module docstring)."""
        y_post, H = self._measurement(self._x)
        H = np.asarray(H, dtype=np.float64)
        eps = y - np.asarray(y_post, dtype=np.float64)
        if not np.all(np.isfinite(eps)):
            return
        hph = np.einsum("ij,jk,ik->i", H, self._P, H)
        self._blend_noise(eps * eps + hph)

    def _adapt_noise_rejected(self, v: np.ndarray, H: np.ndarray) -> None:
        """Innovation-based, capped update of ``diag(R)`` after a gated measurement."""
        hph = np.einsum("ij,jk,ik->i", H, self._P, H)
        sample = np.minimum(np.maximum(v * v - hph, self._r_lo),
                            self._threshold * np.diag(self._R))
        self._blend_noise(sample)

    def _blend_noise(self, sample: np.ndarray) -> None:
        """``diag(R) <- (1 - b) diag(R) + b sample`` with the sample's weight ``b`` (a
        running mean at first, ``beta`` later), kept within the noise bounds."""
        self._n_adapted += 1
        b = max(self._beta, 1.0 / (self._n_adapted + 1))
        r = (1.0 - b) * np.diag(self._R) + b * sample
        np.fill_diagonal(self._R, np.minimum(np.maximum(r, self._r_lo), self._r_hi))

    def step(self, u: object, y: ArrayLike) -> UpdateResult:
        """``predict(u)`` followed by ``update(y)``."""
        self.predict(u)
        return self.update(y)

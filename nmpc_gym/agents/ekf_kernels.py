"""The compiled kernels of the extended Kalman filter (:mod:`nmpc_gym.agents.ekf`) and the
checks of its input matrices.

The kernels are the filter's numerical core, shared with the fused estimator step of
:mod:`nmpc_gym.agents.estimation`: the covariance prediction ``F P F^T + Q``, the Cholesky
factor and solves of the innovation covariance, the normalised innovation squared and the
gated Joseph-form update; :func:`filter_continues` and :func:`estimate_unchanged` read an
update's :class:`~nmpc_gym.agents.status.UpdateCode`. :func:`check_covariance` checks a
covariance given by a user (shape, finite, symmetric, positive (semi-)definite).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from nmpc_gym.agents.status import UpdateCode

__all__ = ["check_covariance", "estimate_unchanged", "filter_continues"]

#: Relative tolerance of the symmetry and definiteness checks of the covariances.
_COV_RTOL = 1e-9


# --------------------------------------------------------------------------------------
# compiled kernels
# --------------------------------------------------------------------------------------
@njit(cache=True, no_cfunc_wrapper=True)
def _all_finite(a):
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True, no_cfunc_wrapper=True)
def _predict_kernel(x_next, P, F, Q):
    """``(F P F^T + Q`` symmetrised, whether it and ``x_next`` are finite)``."""
    Pn = F @ P @ F.T + Q
    Pn = 0.5 * (Pn + Pn.T)
    return Pn, _all_finite(x_next) and _all_finite(Pn)


@njit(cache=True, no_cfunc_wrapper=True)
def _cholesky(S):
    """Lower Cholesky factor of a small SPD matrix; ``ok=False`` if not positive definite."""
    m = S.shape[0]
    L = np.zeros((m, m))
    for j in range(m):
        acc = S[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 0.0:
            return L, False
        ljj = math.sqrt(acc)
        L[j, j] = ljj
        for i in range(j + 1, m):
            acc = S[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
    return L, True


@njit(cache=True, no_cfunc_wrapper=True)
def _chol_solve(L, B):
    """``S^-1 B`` for ``S = L L^T`` (forward and back substitution), ``B`` shape (m, k)."""
    m, k = B.shape
    Y = B.copy()
    for c in range(k):
        for i in range(m):
            acc = Y[i, c]
            for j in range(i):
                acc -= L[i, j] * Y[j, c]
            Y[i, c] = acc / L[i, i]
        for i in range(m - 1, -1, -1):
            acc = Y[i, c]
            for j in range(i + 1, m):
                acc -= L[j, i] * Y[j, c]
            Y[i, c] = acc / L[i, i]
    return Y


@njit(cache=True, no_cfunc_wrapper=True)
def _nis(L, v):
    """``v^T S^-1 v = |L^-1 v|^2``."""
    m = v.shape[0]
    w = np.empty(m)
    out = 0.0
    for i in range(m):
        acc = v[i]
        for j in range(i):
            acc -= L[i, j] * w[j]
        w[i] = acc / L[i, i]
        out += w[i] * w[i]
    return out


@njit(cache=True, no_cfunc_wrapper=True)
def _update_kernel(x, P, y, y_pred, H, R, threshold, force):
    """Gated Joseph-form update.

    Returns ``(code, nis, x_new, P_new, innovation)``, ``code`` an
    :class:`~nmpc_gym.agents.status.UpdateCode`."""
    v = y - y_pred
    if not _all_finite(y):
        return UpdateCode.NONFINITE_MEASUREMENT, np.nan, x, P, v
    if not _all_finite(v):
        return UpdateCode.NONFINITE_PREDICTION, np.nan, x, P, v
    PHt = P @ H.T
    S = H @ PHt + R
    S = 0.5 * (S + S.T)
    L, ok = _cholesky(S)
    if not ok:
        return UpdateCode.NOT_POSITIVE_DEFINITE, np.nan, x, P, v
    nis = _nis(L, v)
    code = UpdateCode.UPDATED
    Pp = P
    if threshold > 0.0 and nis > threshold:
        if not force:
            return UpdateCode.REJECTED_OUTLIER, nis, x, P, v
        code = UpdateCode.FORCED
        alpha = nis / threshold
        Pp = alpha * P
        PHt = Pp @ H.T
        S = H @ PHt + R
        S = 0.5 * (S + S.T)
        L, ok = _cholesky(S)
        if not ok:
            return UpdateCode.NOT_POSITIVE_DEFINITE, nis, x, P, v
    # K = P H^T S^-1 = (S^-1 H P)^T  (S and P symmetric)
    K = _chol_solve(L, PHt.T.copy()).T.copy()
    xn = x + K @ v
    n = x.shape[0]
    IKH = np.eye(n) - K @ H
    Pn = IKH @ Pp @ IKH.T + K @ R @ K.T
    Pn = 0.5 * (Pn + Pn.T)
    if not (_all_finite(xn) and _all_finite(Pn)):
        return UpdateCode.NONFINITE_RESULT, nis, x, P, v
    return code, nis, xn, Pn, v


@njit(cache=True, no_cfunc_wrapper=True)
def filter_continues(code):
    """Whether the filter goes on after an update with this
    :class:`~nmpc_gym.agents.status.UpdateCode` (the others raise)."""
    return (code == UpdateCode.UPDATED or code == UpdateCode.REJECTED_OUTLIER
            or code == UpdateCode.FORCED or code == UpdateCode.NONFINITE_MEASUREMENT)


@njit(cache=True, no_cfunc_wrapper=True)
def estimate_unchanged(code):
    """Whether an update with this :class:`~nmpc_gym.agents.status.UpdateCode` left the
    estimate as predicted (a rejected measurement)."""
    return code == UpdateCode.REJECTED_OUTLIER or code == UpdateCode.NONFINITE_MEASUREMENT


# --------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------
def _as_real_array(name: str, value: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged input
        raise TypeError(f"{name} must be array-like of real numbers: {exc}") from None
    if arr.dtype == object or not (
        np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.bool_)
    ):
        raise TypeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real, got dtype {arr.dtype}")
    return np.array(arr, dtype=np.float64)


def _as_state(name: str, value: ArrayLike, n: int | None = None) -> np.ndarray:
    arr = _as_real_array(name, value)
    if arr.ndim != 1 or arr.size == 0 or (n is not None and arr.shape != (n,)):
        want = f"({n},)" if n is not None else "(n,) with n >= 1"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def check_covariance(name: str, value: ArrayLike, n: int, definite: bool) -> np.ndarray:
    """``value`` as a float64 ``(n, n)`` covariance, else a clear error.

    The matrix must be finite, symmetric (to a relative ``1e-9``) and positive
    semi-definite, or positive definite with ``definite=True``; it is returned exactly
    symmetrised, ``(C + C^T) / 2``.

    Raises
    ------
    TypeError
        If the entries are not real numbers.
    ValueError
        If the shape is not ``(n, n)``, an entry is not finite, or the matrix is not
        symmetric or not positive (semi-)definite.
    """
    c = _as_real_array(name, value)
    if c.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{name} must be finite")
    scale = float(np.max(np.abs(c))) if c.size else 0.0
    if np.max(np.abs(c - c.T), initial=0.0) > _COV_RTOL * max(scale, 1e-300):
        raise ValueError(f"{name} must be symmetric")
    c = 0.5 * (c + c.T)
    eig = np.linalg.eigvalsh(c)
    tol = _COV_RTOL * max(scale, 1e-300) * n
    if definite and not eig[0] > 0.0:
        raise ValueError(
            f"{name} must be positive definite, smallest eigenvalue is {eig[0]:.3g}"
        )
    if eig[0] < -tol:
        raise ValueError(
            f"{name} must be positive semi-definite, smallest eigenvalue is {eig[0]:.3g}"
        )
    return c

"""Least-squares identification of the linear-in-parameters friction of eq. (17)-(18).

For one joint with measured velocities ``v_k`` and friction torques ``h_k``
(``k = 1..n``) eq. (18) reads ``h_k = xi_F(v_k)^T theta_F + e_k``, linear in the six
parameters ``theta_F = (F_c-, F_v-, F_s-, F_c+, F_v+, F_s+)`` once the Stribeck velocity
``v_s`` (and the exponent ``delta = 2`` of the Gaussian form) is fixed. With the regressor
matrix ``X`` (rows ``xi_F(v_k)^T``, :func:`~nmpc_gym.models.friction.regressor`, exact
switch ``mu``) the estimate and its covariance are the ordinary least-squares ones::

    theta_hat = (X^T X)^-1 X^T h
    sigma^2   = |h - X theta_hat|^2 / (n - 6)
    cov       = sigma^2 (X^T X)^-1,      standard errors = sqrt(diag(cov))

Choice of ``v_s``: either given (known from a data sheet or a previous fit) or chosen
per joint by a grid search: the value of a logarithmic grid with the smallest residual
sum of squares (the problem is linear for each grid value). The covariance is then the
one conditional on the chosen ``v_s`` (it does not include the uncertainty of ``v_s``).

The standard errors assume independent residuals of equal variance. Samples taken close
together in one velocity plateau of an experiment are correlated (smoothing filters,
slow disturbances), so for such data they are optimistic; :func:`fit_linear_friction`
gives exact coverage for independent noise (see the tests).

Pure NumPy; no environment is imported here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nmpc_gym.models.friction import LinearFrictionParams, regressor

__all__ = ["LinearFrictionFit", "fit_joint", "fit_linear_friction"]

#: Default grid of Stribeck velocities searched when none is given [joint units].
DEFAULT_STRIBECK_GRID = tuple(float(x) for x in np.geomspace(0.01, 1.0, 41))
#: Parameter names in the order of the rows and columns of the covariance.
PARAMETER_NAMES = ("F_c-", "F_v-", "F_s-", "F_c+", "F_v+", "F_s+")


def _check_samples(v, h, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(v, dtype=np.float64)
        h = np.asarray(h, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}velocities and torques must be numeric arrays") from None
    if v.ndim != 1 or h.ndim != 1:
        raise ValueError(
            f"{name}velocities and torques must be 1-D, got shapes {v.shape} and {h.shape}"
        )
    if v.shape != h.shape:
        raise ValueError(
            f"{name}velocities and torques need one entry per sample, got {v.size} and {h.size}"
        )
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(h))):
        raise ValueError(f"{name}velocities and torques must be finite (no NaN or inf)")
    return v, h


def _design(v: np.ndarray, stribeck_velocity: float) -> np.ndarray:
    p = LinearFrictionParams(*([(0.0,)] * 6), stribeck_velocity=(stribeck_velocity,))
    return regressor(v[:, None], p)[:, 0, :]


def _solve(X: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """theta, RSS and (X^T X)^-1, or raise on a rank-deficient design."""
    G = X.T @ X
    rank = np.linalg.matrix_rank(X)
    if rank < X.shape[1]:
        raise ValueError(
            f"the friction regressors are rank deficient (rank {rank} < {X.shape[1]}): the "
            "data needs at least three distinct velocities in each direction (v > 0 and v < 0)"
        )
    Ginv = np.linalg.inv(G)
    theta = np.linalg.lstsq(X, h, rcond=None)[0]
    r = h - X @ theta
    return theta, float(r @ r), Ginv


@dataclass(frozen=True)
class LinearFrictionFit:
    """Result of :func:`fit_linear_friction` for ``n`` joints.

    ``theta``, ``standard_errors`` and ``covariance`` follow :data:`PARAMETER_NAMES`
    (the column order of :meth:`LinearFrictionParams.theta`).
    """

    params: LinearFrictionParams
    """The fitted model (negative estimates, if any, clipped to 0; see ``clipped``)."""
    theta: np.ndarray
    """Unconstrained least-squares estimates, shape (n, 6)."""
    covariance: np.ndarray
    """Covariance of ``theta`` per joint, shape (n, 6, 6) (conditional on ``v_s``)."""
    standard_errors: np.ndarray
    """Square roots of the covariance diagonals, shape (n, 6)."""
    residual_std: np.ndarray
    """Residual standard deviation sigma per joint, shape (n,)."""
    rmse: np.ndarray
    """Root-mean-square residual per joint, shape (n,)."""
    n_samples: tuple[int, ...]
    """Samples used per joint."""
    clipped: np.ndarray
    """Which entries of ``theta`` were negative and clipped in ``params``, shape (n, 6)."""

    @property
    def n_joints(self) -> int:
        return self.params.n_joints


def fit_joint(
    v, h, stribeck_velocity: float | None = None, grid: Sequence[float] = DEFAULT_STRIBECK_GRID
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Least-squares fit of eq. (17) for one joint.

    Parameters
    ----------
    v, h:
        Velocities and friction torques, 1-D of equal length.
    stribeck_velocity:
        Fixed ``v_s``; ``None`` searches ``grid`` for the smallest residual.
    grid:
        Candidate Stribeck velocities (all > 0).

    Returns
    -------
    theta, covariance, sigma, v_s
        Estimates (6,), their covariance (6, 6), the residual standard deviation and the
        Stribeck velocity used.
    """
    v, h = _check_samples(v, h)
    if v.size <= 6:
        raise ValueError(f"need more than 6 samples to fit 6 parameters, got {v.size}")
    if stribeck_velocity is not None:
        candidates = [float(stribeck_velocity)]
    else:
        candidates = [float(x) for x in np.atleast_1d(np.asarray(grid, dtype=np.float64))]
        if not candidates:
            raise ValueError("the Stribeck velocity grid is empty")
    for vs in candidates:
        if not (np.isfinite(vs) and vs > 0):
            raise ValueError(f"Stribeck velocities must be finite and > 0, got {vs}")
    best = None
    for vs in candidates:
        theta, rss, Ginv = _solve(_design(v, vs), h)
        if best is None or rss < best[1]:
            best = (theta, rss, Ginv, vs)
    theta, rss, Ginv, vs = best
    sigma2 = rss / (v.size - 6)
    return theta, sigma2 * Ginv, float(np.sqrt(sigma2)), vs


def fit_linear_friction(
    velocities: Sequence,
    torques: Sequence,
    stribeck_velocity: float | Sequence[float] | None = None,
    *,
    grid: Sequence[float] = DEFAULT_STRIBECK_GRID,
    smoothing_velocity: float = 0.0,
) -> LinearFrictionFit:
    """Fit eq. (17)-(18) to each joint's data.

    Parameters
    ----------
    velocities, torques:
        One 1-D array per joint (lists of equal length ``n_joints``): the measured
        velocities and friction torques of that joint.
    stribeck_velocity:
        ``v_s`` per joint (a number for all joints, a sequence, or ``None`` for the grid
        search of the module docstring).
    grid:
        The candidate ``v_s`` of the grid search.
    smoothing_velocity:
        ``eps`` of the returned params (0: the exact switch that the fit assumes; a
        controller may ask for its smoothed switch here).

    Returns
    -------
    LinearFrictionFit

    Raises
    ------
    ValueError
        For empty, non-finite or mismatched data, or too few distinct velocities.
    """
    if isinstance(velocities, np.ndarray) and velocities.ndim == 1:
        raise ValueError("velocities must hold one 1-D array per joint (a list of arrays)")
    vs_list, hs_list = list(velocities), list(torques)
    if len(vs_list) == 0:
        raise ValueError("no joints given: velocities is empty")
    if len(vs_list) != len(hs_list):
        raise ValueError(
            f"velocities has {len(vs_list)} joints but torques has {len(hs_list)}"
        )
    n = len(vs_list)
    if stribeck_velocity is None or np.ndim(stribeck_velocity) == 0:
        vs_given = [stribeck_velocity] * n
    else:
        vs_given = list(stribeck_velocity)
        if len(vs_given) != n:
            raise ValueError(f"stribeck_velocity needs {n} entries, got {len(vs_given)}")
    theta = np.empty((n, 6))
    cov = np.empty((n, 6, 6))
    sigma = np.empty(n)
    rmse = np.empty(n)
    v_s = np.empty(n)
    counts = []
    for j in range(n):
        v, h = _check_samples(vs_list[j], hs_list[j], name=f"joint {j}: ")
        if v.size == 0:
            raise ValueError(f"joint {j}: no samples")
        theta[j], cov[j], sigma[j], v_s[j] = fit_joint(v, h, vs_given[j], grid)
        r = h - _design(v, v_s[j]) @ theta[j]
        rmse[j] = np.sqrt(np.mean(r * r))
        counts.append(int(v.size))
    clipped = theta < 0
    t = np.maximum(theta, 0.0)
    params = LinearFrictionParams(
        coulomb_pos=t[:, 3], coulomb_neg=t[:, 0], viscous_pos=t[:, 4], viscous_neg=t[:, 1],
        stribeck_pos=t[:, 5], stribeck_neg=t[:, 2], stribeck_velocity=v_s,
        stribeck_exponent=2.0, smoothing_velocity=smoothing_velocity,
    )
    return LinearFrictionFit(
        params=params, theta=theta, covariance=cov,
        standard_errors=np.sqrt(np.diagonal(cov, axis1=1, axis2=2)).copy(),
        residual_std=sigma, rmse=rmse, n_samples=tuple(counts), clipped=clipped,
    )

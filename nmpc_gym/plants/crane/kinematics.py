"""The crane's geometry (:mod:`nmpc_gym.plants.crane.model`): the load position and
velocity of eq. (13), the rope angle, the winch speeds, whether rope lengths span the
triangle A-P-B, the rest lengths of a load position (the flatness map (8) at rest), the
rest split of a measured ``L2 + L3`` and the state estimate from the encoders built on it.

The compiled functions take the state ``x`` (6,) and the packed parameters
``p = CraneParams.as_array()`` (9,)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from nmpc_gym.plants.crane._generated import gen_flat_jet, gen_kinematics
from nmpc_gym.plants.crane.params import L_, RHO1, RHO2, CraneParams

__all__ = [
    "crane_has_rope_geometry",
    "crane_load_position",
    "crane_load_velocity",
    "crane_rest_lengths",
    "crane_rest_split",
    "crane_rope_angle",
    "crane_winch_velocity",
    "winch_speeds",
]


@njit(cache=True, no_cfunc_wrapper=True, inline="always")
def winch_speeds(x, p):
    """The winch speeds ``(dL1 / rho1, (dL2 + dL3) / rho2)`` [rad/s] as two scalars (the one
    place the rope-to-winch map is written)."""
    return x[3] / p[RHO1], (x[4] + x[5]) / p[RHO2]


@njit(cache=True, no_cfunc_wrapper=True)
def crane_winch_velocity(x, p):
    """Winch angular velocities ``(dL1 / rho1, (dL2 + dL3) / rho2)`` [rad/s] (paying out is
    positive), shape (2,)."""
    w = np.empty(2)
    w[0], w[1] = winch_speeds(x, p)
    return w


@njit(cache=True, no_cfunc_wrapper=True)
def crane_load_position(x, p):
    """Load position (x, z) of eq. (13) [m], shape (2,)."""
    return gen_kinematics(x, p)[0]


@njit(cache=True, no_cfunc_wrapper=True)
def crane_load_velocity(x, p):
    """Load velocity (dx/dt, dz/dt) = d(x, z)/dL . dL [m/s], shape (2,)."""
    jac = gen_kinematics(x, p)[1]
    v = np.zeros(2)
    for i in range(2):
        for j in range(3):
            v[i] += jac[i, j] * x[3 + j]
    return v


@njit(cache=True, no_cfunc_wrapper=True)
def crane_rope_angle(x, p):
    """Rope angle theta of BC from the downward vertical [rad]: ``C - B = L3 (S_theta,
    -C_theta)``, positive when the load hangs on the +x side of the pulley."""
    return gen_kinematics(x, p)[3][0]


@njit(cache=True, no_cfunc_wrapper=True)
def crane_rest_lengths(load_x, load_z, p):
    """Rope lengths (L1, L2, L3) that hold the load at rest at (load_x, load_z): the flatness
    map (8) with zero acceleration. NaN where no such configuration exists (also where the
    map's vertical line through the load meets the pulley below the load)."""
    val = gen_flat_jet(load_x, load_z, 0.0, 0.0, p)[0]
    out = np.full(6, 0.0)
    out[0] = val[0]
    out[1] = val[1]
    out[2] = val[2]
    pos = gen_kinematics(out, p)[0]
    if not (abs(pos[0] - load_x) <= 1e-9 and abs(pos[1] - load_z) <= 1e-9):
        out[:3] = np.nan
    return out[:3].copy()


#: Margin by which the cosines of the rope triangle's angles must stay inside (-1, 1) for
#: :func:`crane_has_rope_geometry` (the kinematics divide by their sines).
_GEOMETRY_MARGIN = 1e-9


@njit(cache=True, no_cfunc_wrapper=True)
def crane_has_rope_geometry(l1, l2, p):
    """Whether the rope lengths ``L1``, ``L2`` span the triangle A-P-B with side
    ``l = |AP|`` (both positive, strict triangle inequalities, the angles' cosines
    ``gamma``, ``beta`` inside (-1, 1) by :data:`_GEOMETRY_MARGIN`): where the kinematics
    (:func:`gen_kinematics`) are defined; false for any non-finite length."""
    ll = p[L_]
    if not (l1 > 0.0 and l2 > 0.0 and l1 + l2 > ll and abs(l1 - l2) < ll):
        return False
    cos_gamma = (ll * ll - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    cos_beta = (ll * ll + l2 * l2 - l1 * l1) / (2.0 * ll * l2)
    bound = 1.0 - _GEOMETRY_MARGIN
    return abs(cos_gamma) < bound and abs(cos_beta) < bound


def crane_rest_split(L1: float, total: float, params: CraneParams | None = None) -> float:
    """Rope length ``L2`` of the rest geometry for a given ``L1`` (``L3 = total - L2``).

    At rest the rope BC hangs vertically, ``theta(L1, L2) = 0`` (theta from the cosine
    theorem (12), ``theta = pi - (2 gamma + alpha - beta)``), which fixes ``L2`` for a
    given ``L1`` whatever the load. Solved by Brent's method on
    ``l - L1 < L2 < sqrt(l^2 - L1^2)`` (triangle A-P-B exists, rope L1 pulls).

    Raises
    ------
    ValueError
        If no rest geometry exists for ``L1`` or the resulting ``L3 = total - L2 <= 0``.
    """
    from scipy.optimize import brentq

    params = CraneParams() if params is None else params
    p = params.as_array()
    ll = params.l
    lo = ll - L1 if L1 < ll else 0.0
    hi_sq = ll * ll - L1 * L1
    if not (L1 > 0 and hi_sq > 0):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m (need 0 < L1 < l = {ll})")
    hi = math.sqrt(hi_sq)
    eps = 1e-9 * ll
    x = np.zeros(6)
    x[0] = L1

    def theta(L2: float) -> float:
        x[1] = L2
        x[2] = 1.0
        return float(crane_rope_angle(x, p))

    a, b = lo + eps, hi - eps
    if not (a < b) or not (theta(a) > 0.0 > theta(b)):
        raise ValueError(f"no crane rest geometry for L1 = {L1:g} m")
    L2 = brentq(theta, a, b, xtol=1e-13, rtol=1e-12)
    if not total - L2 > 0:
        raise ValueError(
            f"measured L2 + L3 = {total:g} m is shorter than the rest L2 = {L2:g} m"
        )
    return float(L2)


def _crane_estimate_state(params: CraneParams, y, x_guess=None) -> np.ndarray:
    """``L1``, ``dL1`` from ``y``; ``L2``, ``dL2`` (not measured apart from ``L3``) from
    ``x_guess`` (the planned state) when given, else the rest geometry and 0."""
    y = np.asarray(y, dtype=np.float64)
    x = np.zeros(6)
    x[0] = y[0]
    x[3] = y[2]
    if x_guess is not None:
        guess = np.asarray(x_guess, dtype=np.float64)
        x[1] = guess[1]
        x[4] = guess[4]
    else:
        x[1] = crane_rest_split(y[0], y[1], params)
    x[2] = y[1] - x[1]
    x[5] = y[3] - x[4]
    if not x[2] > 0:
        raise ValueError(f"x_guess gives L3 = {x[2]:g} m <= 0 for the measured L2 + L3")
    return x

"""The 2D crane's equations in sympy: the one symbolic source of the crane model.

``scripts/generate_crane_model.py`` turns these expressions into the compiled module
``nmpc_gym/plants/crane/_generated.py`` (plain numba code, with their derivatives), and the
CasADi reference solver (:mod:`nmpc_gym.plants.casadi_forms`) converts the same expressions
to CasADi, so the two never derive the crane a second time.

sympy is imported inside the functions: importing :mod:`nmpc_gym.models` (or this module)
does not need it.

Symbols (:func:`crane_symbols`): the parameters in the order of ``CraneParams.as_array()``
(:data:`PARAM_NAMES`, equal to ``nmpc_gym.plants.crane.params.CRANE_PARAM_ORDER``) and the state
``(L1, L2, L3, dL1, dL2, dL3)`` (:data:`STATE_NAMES`), all positive.
"""

from __future__ import annotations

from functools import lru_cache
from types import SimpleNamespace
from typing import Any

__all__ = [
    "PARAM_NAMES",
    "STATE_NAMES",
    "crane_dynamics_expressions",
    "crane_flatness_expressions",
    "crane_geometry_expressions",
    "crane_symbols",
]

#: Parameter symbols in the order of ``CraneParams.as_array()``.
PARAM_NAMES = ("alpha", "k", "l", "J1", "J2", "rho1", "rho2", "m", "g")
#: State symbols: rope lengths and their rates.
STATE_NAMES = ("L1", "L2", "L3", "dL1", "dL2", "dL3")


@lru_cache(maxsize=1)
def crane_symbols() -> SimpleNamespace:
    """The sympy symbols of the crane: one attribute per name of :data:`PARAM_NAMES` and
    :data:`STATE_NAMES`, plus ``params`` (tuple, in :data:`PARAM_NAMES` order), ``states``
    (tuple), ``lengths`` and ``rates`` (3x1 matrices)."""
    import sympy as sp

    params = sp.symbols(PARAM_NAMES, positive=True)
    states = sp.symbols(STATE_NAMES, positive=True)
    return SimpleNamespace(
        params=tuple(params),
        states=tuple(states),
        lengths=sp.Matrix(states[:3]),
        rates=sp.Matrix(states[3:]),
        **dict(zip(PARAM_NAMES, params)),
        **dict(zip(STATE_NAMES, states)),
    )


def crane_geometry_expressions() -> dict[str, Any]:
    """Load position, rope angle and triangle angles as functions of the rope lengths.

    Cosine theorem (12) in triangle A-P-B (sides l, L1, L2), then (13) with the erratum
    that the bare ``L`` is ``L3``; theta = pi - (2 gamma + (alpha - beta)).
    """
    import sympy as sp

    s = crane_symbols()
    alpha, k, l, L1, L2, L3 = s.alpha, s.k, s.l, s.L1, s.L2, s.L3
    cos_gamma = (l**2 - L1**2 - L2**2) / (2 * L1 * L2)
    cos_beta = (l**2 + L2**2 - L1**2) / (2 * l * L2)
    gamma = sp.acos(cos_gamma)
    beta = sp.acos(cos_beta)
    theta = sp.pi - (2 * gamma + (alpha - beta))
    phi1 = gamma + alpha - beta  # direction of A -> B from the vertical
    phi3 = 2 * gamma + alpha - beta  # = pi - theta
    x = k * sp.sin(alpha) + L1 * sp.sin(phi1) + L3 * sp.sin(phi3)
    z = k * sp.cos(alpha) + L1 * sp.cos(phi1) + L3 * sp.cos(phi3)
    return {
        "x": x,
        "z": z,
        "theta": theta,
        "gamma": gamma,
        "beta": beta,
        "cos_gamma": cos_gamma,
    }


def crane_dynamics_expressions() -> tuple[dict[str, Any], Any, Any]:
    """Geometry plus ``A(L)`` and ``b(L, dL)`` of eq. (16), ``A ddL = b - (0, u1, u2)``.

    Returns ``(geo, A, b)``: the dict of :func:`crane_geometry_expressions` extended by
    ``dx``, ``dz`` (1x3 gradients of the load position with respect to the lengths),
    ``qx``, ``qz`` (``dL^T D^2 x dL`` and the same for z, eq. 15), and the sympy matrices
    ``A`` (3x3) and ``b`` (3x1).
    """
    import sympy as sp

    s = crane_symbols()
    J1, J2, rho1, rho2, m, g = s.J1, s.J2, s.rho1, s.rho2, s.m, s.g
    LENGTHS, RATES = s.lengths, s.rates
    geo = crane_geometry_expressions()
    x, z, theta, cos_gamma = geo["x"], geo["z"], geo["theta"], geo["cos_gamma"]
    dx = sp.Matrix([x]).jacobian(LENGTHS)
    dz = sp.Matrix([z]).jacobian(LENGTHS)
    d2x = sp.hessian(x, LENGTHS)
    d2z = sp.hessian(z, LENGTHS)
    ct, st = sp.cos(theta), sp.sin(theta)

    def quad(mat):
        return (RATES.T * mat * RATES)[0, 0]

    A = sp.zeros(3, 3)
    b = sp.zeros(3, 1)
    # Row 1: no load force across the rope, C_theta x'' + S_theta (z'' + g) = 0 (14).
    A[0, :] = ct * dx + st * dz
    b[0] = quad(-ct * d2x - st * d2z) - st * g
    # Row 2: winch 1, J1/rho1 L1'' = T1 rho1 - u1 with T1 = 2 C_gamma T3 (11).
    A[1, :] = 2 * cos_gamma * m * (st * dx - ct * dz) * rho1
    A[1, 0] += J1 / rho1
    b[1] = (
        quad(2 * cos_gamma * m * (-st * d2x + ct * d2z) * rho1)
        + 2 * cos_gamma * m * ct * g * rho1
    )
    # Row 3: winch 2, J2/rho2 (L2'' + L3'') = T3 rho2 - u2 (11).
    A[2, :] = m * (st * dx - ct * dz) * rho2
    A[2, 1] += J2 / rho2
    A[2, 2] += J2 / rho2
    b[2] = quad(m * (-st * d2x + ct * d2z) * rho2) + m * ct * g * rho2
    geo.update({"dx": dx, "dz": dz, "qx": quad(d2x), "qz": quad(d2z)})
    return geo, A, b


def crane_flatness_expressions() -> tuple[list[Any], list[Any]]:
    """The flatness map (8) from (x, z, x'', z'') to (L1, L2, L3, theta, gamma, beta, d).

    Returns the seven expressions and the symbols ``[X, Z, Xdd, Zdd]`` they depend on
    (besides the parameters).
    """
    import sympy as sp

    s = crane_symbols()
    alpha, k, l, g = s.alpha, s.k, s.l, s.g
    X, Z, Xdd, Zdd = sp.symbols("X Z Xdd Zdd", real=True)
    sa, ca = sp.sin(alpha), sp.cos(alpha)
    theta = sp.atan(-Xdd / (Zdd + g))
    d = (Xdd * (Z - (k + l) * ca) - (Zdd + g) * (X - (k + l) * sa)) / ((Zdd + g) * sa - Xdd * ca)
    beta = sp.asin((1 - d / l) * sp.sin(alpha + theta))
    gamma = (sp.pi + beta - (alpha + theta)) / 2
    r1 = l * sp.sin(beta) / sp.sin(gamma)
    r2 = l * sp.sin(gamma - beta) / sp.sin(gamma)
    x_b = (k + l) * sa - r2 * sp.sin(alpha - beta)
    z_b = (k + l) * ca - r2 * sp.cos(alpha - beta)
    r3 = sp.sqrt((X - x_b) ** 2 + (Z - z_b) ** 2)
    return [r1, r2, r3, theta, gamma, beta, d], [X, Z, Xdd, Zdd]

"""The parameters of the 2D cable crane (:mod:`nmpc_gym.plants.crane.model`): the paper's
symbols in SI units, their packed order for the compiled kernels, the default winch
friction and the winch torque limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from nmpc_gym.models._validation import astuple_fast, check_positive
from nmpc_gym.models.friction import LinearFrictionParams

__all__ = ["CRANE_LIMITS", "CRANE_PARAM_ORDER", "CraneParams", "default_winch_friction"]


@dataclass(frozen=True)
class CraneParams:
    """Parameters of the 2D crane (the paper's symbols, SI units).

    Defaults are the paper's small (1:80) model; the paper gives no load mass and no
    ``g``, they are chosen here.
    """

    alpha: float = 0.4454
    """Boom angle from the vertical [rad]."""
    k: float = 0.1662
    """Distance from the boom's pivot to point A, where rope L1 is fixed [m]."""
    l: float = 0.351  # noqa: E741
    """Distance from A to the boom tip P [m]."""
    J1: float = 1e-4
    """Inertia of winch 1 (rope L1) [kg*m^2] (the paper's "kg/m^2" is a typo)."""
    J2: float = 1e-4
    """Inertia of winch 2 (rope L2 + L3) [kg*m^2]."""
    rho1: float = 0.025
    """Radius of winch 1 [m]."""
    rho2: float = 0.025
    """Radius of winch 2 [m]."""
    m: float = 0.1
    """Load mass [kg] (not given in the paper; plausible for the 1:80 model)."""
    g: float = 9.81
    """Gravitational acceleration [m/s^2]."""

    def __post_init__(self):
        check_positive(self, *(f.name for f in fields(self)))
        if not self.alpha < 0.5 * math.pi:
            raise ValueError(
                f"CraneParams.alpha must be < pi/2 (boom above the pivot), got {self.alpha}"
            )

    def as_array(self) -> np.ndarray:
        """Parameters packed for the compiled kernels, shape (9,), order
        :data:`CRANE_PARAM_ORDER`."""
        return np.array(astuple_fast(self), dtype=np.float64)

    @property
    def point_a(self) -> np.ndarray:
        """Point A = (k sin(alpha), k cos(alpha)) [m]."""
        return self.k * np.array([math.sin(self.alpha), math.cos(self.alpha)])

    @property
    def point_p(self) -> np.ndarray:
        """Boom tip P = ((k + l) sin(alpha), (k + l) cos(alpha)) [m]."""
        return (self.k + self.l) * np.array([math.sin(self.alpha), math.cos(self.alpha)])


#: Order of :meth:`CraneParams.as_array` (the dataclass's field order) and the kernels'
#: named indices into it.
CRANE_PARAM_ORDER = tuple(f.name for f in fields(CraneParams))
_P = {name: i for i, name in enumerate(CRANE_PARAM_ORDER)}
ALPHA, K_, L_, J1, J2, RHO1, RHO2, M, G = (_P[n] for n in CRANE_PARAM_ORDER)


def default_winch_friction(smoothing_velocity: float = 0.02) -> LinearFrictionParams:
    """Winch friction of the simulated crane (eq. 17-18; the paper gives no values).

    In winch torque [N*m] over winch speed [rad/s] (rope speed / winch radius). Winch 1:
    F_c = 0.4 / 0.35 mN*m, F_v = 0.05 / 0.045 mN*m*s/rad, F_s = 0.2 / 0.15 mN*m
    (positive / negative velocity); winch 2, which carries the load, twice that; Stribeck
    velocity 0.5 rad/s (12.5 mm/s of rope). Compare the holding torques of about 4 to
    8 mN*m (winch 1) and 25 mN*m (winch 2) with the default 0.1 kg load.
    """
    return LinearFrictionParams(
        coulomb_pos=(0.4e-3, 0.8e-3),
        coulomb_neg=(0.35e-3, 0.7e-3),
        viscous_pos=(0.05e-3, 0.1e-3),
        viscous_neg=(0.045e-3, 0.09e-3),
        stribeck_pos=(0.2e-3, 0.4e-3),
        stribeck_neg=(0.15e-3, 0.3e-3),
        stribeck_velocity=(0.5, 0.5),
        smoothing_velocity=smoothing_velocity,
    )


#: The crane's input limits (u_low, u_high) [N*m].
CRANE_LIMITS = ((-0.025, -0.025), (0.035, 0.075))

"""The arm's evaluation scenarios: its ``mismatch`` parameter change, its ``unmodelled``
effect and its robustness sweep (declared in :mod:`nmpc_gym.plants.arm`)."""

from dataclasses import replace

import numpy as np

from nmpc_gym.plants.offers import Mismatch, Sweep, Unmodelled, shaped_friction

#: ``mismatch``: the second link 20 % heavier than the controllers' nominal 5 kg.
MISMATCH = Mismatch(lambda p: replace(p, m2=1.2 * p.m2), "arm m2 +20 % (6 kg instead of 5 kg)")

#: ``m2@f``: the second link's mass times ``f`` (nominal 5 kg).
SWEEPS = (
    Sweep("m2", "arm m2 / nominal", (0.7, 0.85, 1.0, 1.25, 1.5), 1.0,
          lambda spec, v: {"params": replace(spec.params_cls(), m2=v * spec.params_cls().m2)}),
)


def _joint_velocity(X, UD, params):
    """The joint velocities (dq1, dq2) [rad/s]: what each joint's friction sees."""
    return np.asarray(X, dtype=np.float64)[:, 2:4]


#: ``unmodelled``: joint friction of another shape than eq. (17). On top of the plant's
#: Coulomb + viscous + Gaussian-Stribeck friction, an exponential Stribeck term (a
#: breakaway that decays as exp(-|v| / v_e), F_e = 2.0 / 1.0 N*m, v_e = 0.25 rad/s) and
#: quadratic drag (F_q = 4.0 / 2.0 N*m s^2/rad^2: gear and seal churning, 4 / 2 N*m at
#: 1 rad/s, about the nominal friction there). The controllers' linear model has neither
#: term; the adaptive EKF estimates one common scale of the model's levels, which cannot
#: bend its shape.
UNMODELLED = Unmodelled(
    shaped_friction((2.0, 1.0), (0.25, 0.25), (4.0, 2.0)),
    "arm joint friction of another shape: + exponential Stribeck term (2.0 / 1.0 N*m, "
    "v_e 0.25 rad/s) + quadratic drag (4.0 / 2.0 N*m s^2/rad^2)",
    _joint_velocity, (-1, -1))

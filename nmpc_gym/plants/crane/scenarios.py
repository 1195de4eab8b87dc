"""The crane's evaluation scenarios: its ``mismatch`` parameter change, its ``unmodelled``
effect and its robustness sweep (declared in :mod:`nmpc_gym.plants.crane`)."""

from dataclasses import replace

import numpy as np

from nmpc_gym.plants.offers import Mismatch, Sweep, Unmodelled, shaped_friction

#: ``mismatch``: a load of 0.13 kg where the controllers assume 0.1 kg.
MISMATCH = Mismatch(lambda p: replace(p, m=0.13), "crane load 0.13 kg (instead of 0.1 kg)")

#: ``load@m``: the load mass ``m`` [kg] (nominal 0.1).
SWEEPS = (
    Sweep("load", "crane load mass [kg]", (0.05, 0.075, 0.1, 0.15, 0.2), 0.1,
          lambda spec, v: {"params": replace(spec.params_cls(), m=v)}),
)


def _winch_velocity(X, UD, params):
    """The winch speeds ``(dL1 / rho1, (dL2 + dL3) / rho2)`` [rad/s] (paying out is
    positive): what each winch's friction sees."""
    X = np.asarray(X, dtype=np.float64)
    return np.stack([X[:, 3] / params.rho1, (X[:, 4] + X[:, 5]) / params.rho2], axis=1)


#: ``unmodelled``: winch friction of another shape than eq. (17): an exponential Stribeck
#: term (F_e = 0.4 / 0.8 mN*m, v_e = 1 / 3 rad/s) and quadratic drag (F_q = 0.3 / 0.01
#: mN*m s^2/rad^2; winch 2 turns up to about 20 rad/s, where it adds 4 mN*m) on top of the
#: plant's linear friction. The controllers' model has neither; the adaptive EKF estimates
#: the load mass only.
UNMODELLED = Unmodelled(
    shaped_friction((4e-4, 8e-4), (1.0, 3.0), (3e-4, 1e-5)),
    "crane winch friction of another shape: + exponential Stribeck term (0.4 / 0.8 mN*m, "
    "v_e 1 / 3 rad/s) + quadratic drag (0.3 / 0.01 mN*m s^2/rad^2)",
    _winch_velocity, (1, 1))

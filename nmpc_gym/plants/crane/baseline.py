"""The crane's classical baseline: the flatness torques of the planned move (from the
controller's own params), optional friction feedforward and PD feedback on the measured rope
lengths (``kp = kd = 0`` and ``friction_compensation=False``: the paper's pure open loop)."""

from __future__ import annotations

import numpy as np

from nmpc_gym.agents.baselines import BaselinePolicy
from nmpc_gym.agents.layout import EnvLayout
from nmpc_gym.plants.crane.feedforward import crane_feedforward
from nmpc_gym.plants.crane.model import CraneParams
from nmpc_gym.plants.spec import DEFAULT, get_plant

__all__ = ["FlatnessFeedforward"]


class FlatnessFeedforward(BaselinePolicy):
    """Flatness torques of the planned move (+ friction feedforward + rope-length PD).

    ``u = u_ff - h_f(omega_d) + Kp (l - l_d) + Kd (dl - dl_d)`` with ``l = (L1, L2 + L3)``
    the measured winch coordinates (a positive torque reels in, so a too long rope
    gets more torque). The winch friction acts with the motor torque
    (``J w' = T rho - u - h_f(w)``), so its feedforward is subtracted.

    :param params: nominal :class:`CraneParams`: the load mass and winch inertias of the
        feedforward torques and the winch radii of the friction map.
    :param friction: nominal winch friction (``DEFAULT``: the plant's documented friction)
        or ``None``; ``friction_compensation=False`` also disables it.
    :param kp: rope-length gains per winch [N*m/m]; ``0`` for the open loop.
    :param kd: rope-rate gains per winch [N*m*s/m].
    """

    plant = "crane"
    required_columns = ("L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2", "ddL3",
                        "ddx", "ddz")

    def __init__(
        self,
        layout: EnvLayout,
        params: CraneParams | None = None,
        friction=DEFAULT,
        friction_compensation: bool = True,
        kp=(2.5, 2.5),
        kd=(0.25, 0.25),
    ):
        super().__init__(layout)
        spec = get_plant("crane")
        self.params = spec.check_params(params)
        model = spec.friction_for(friction, role="plant")
        self.friction = model if friction_compensation else None
        self.kp = np.broadcast_to(np.asarray(kp, dtype=np.float64), (2,)).copy()
        self.kd = np.broadcast_to(np.asarray(kd, dtype=np.float64), (2,)).copy()
        c = layout.column
        self._cols = {name: c(name) for name in self.required_columns}

    @classmethod
    def open_loop(cls, env, **options):
        """The paper's pure flatness feedforward: no feedback, no friction compensation."""
        return cls.for_env(env, friction_compensation=False, kp=0.0, kd=0.0, **options)

    def _control(self, i, y, preview, memory):
        ref = preview[0]
        c = self._cols
        u = crane_feedforward(self.params, ref[None, :], self.layout.reference_columns)[0]
        l_d = np.array([ref[c["L1"]], ref[c["L2"]] + ref[c["L3"]]])
        dl_d = np.array([ref[c["dL1"]], ref[c["dL2"]] + ref[c["dL3"]]])
        if self.friction is not None:
            omega_d = dl_d / np.array([self.params.rho1, self.params.rho2])
            u = u - self.friction.torque(omega_d)
        return u + self.kp * (y[:2] - l_d) + self.kd * (y[2:4] - dl_d)

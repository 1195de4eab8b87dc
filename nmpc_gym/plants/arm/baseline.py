"""The arm's classical baseline: computed torque (inverse dynamics of the controller's own
nominal model) plus PD on the joint errors, velocities estimated from the measured angles."""

from __future__ import annotations

from nmpc_gym.agents.baselines import BaselinePolicy
from nmpc_gym.agents.layout import EnvLayout
from nmpc_gym.plants.arm.model import ArmParams, arm_bias, arm_mass_matrix
from nmpc_gym.plants.spec import DEFAULT, get_plant

__all__ = ["ComputedTorquePD"]


class ComputedTorquePD(BaselinePolicy):
    """``tau = H(q)(ddq_d + Kd (dq_d - dq^) + Kp (q_d - q)) + h(q, dq^) + h_f(dq_d)``.

    :param params: the controller's nominal :class:`ArmParams` (paper values by default).
    :param friction: nominal friction used as feedforward at the desired velocity
        (``DEFAULT``: the plant's documented friction); ``None`` for none.
    :param omega_n: closed-loop natural frequency [rad/s] (Kp = omega_n^2, Kd = 2 zeta omega_n).
    :param zeta: damping ratio.
    :param velocity_filter: weight in (0, 1] of the newest finite difference in the
        first-order filter that estimates dq from the measured angles (1: the plain
        backward difference, best here with the default encoder noise).
    """

    plant = "arm"
    required_columns = ("q1", "q2", "dq1", "dq2", "ddq1", "ddq2")

    def __init__(
        self,
        layout: EnvLayout,
        params: ArmParams | None = None,
        friction=DEFAULT,
        omega_n: float = 10.0,
        zeta: float = 1.0,
        velocity_filter: float = 1.0,
    ):
        super().__init__(layout)
        spec = get_plant("arm")
        self.params = spec.check_params(params)
        self._p = self.params.as_array()
        self.friction = spec.friction_for(friction, role="plant")
        if not (omega_n > 0 and zeta > 0 and 0 < velocity_filter <= 1):
            raise ValueError("need omega_n > 0, zeta > 0 and 0 < velocity_filter <= 1")
        self.kp = omega_n**2
        self.kd = 2.0 * zeta * omega_n
        self.velocity_filter = velocity_filter
        c = layout.column
        self._iq = [c("q1"), c("q2")]
        self._idq = [c("dq1"), c("dq2")]
        self._iddq = [c("ddq1"), c("ddq2")]

    def _control(self, i, y, preview, memory):
        q = y[:2]
        ref = preview[0]
        if "q" in memory:
            fd = (q - memory["q"]) / self.layout.dt
            dq = (1.0 - self.velocity_filter) * memory["dq"] + self.velocity_filter * fd
        else:
            dq = ref[self._idq].copy()
        memory["q"], memory["dq"] = q.copy(), dq
        v = ref[self._iddq] + self.kd * (ref[self._idq] - dq) + self.kp * (ref[self._iq] - q)
        tau = arm_mass_matrix(q, self._p) @ v + arm_bias(q, dq, self._p)
        if self.friction is not None:
            tau = tau + self.friction.torque(ref[self._idq])
        return tau

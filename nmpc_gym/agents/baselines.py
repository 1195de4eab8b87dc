"""Classical controllers with the stable-baselines3 ``predict()`` interface.

They read nothing but the observation and the env's public layout
(:class:`~nmpc_gym.agents.layout.EnvLayout`), and they hold their own nominal model
parameters and friction models, so a plant-model mismatch is simply a different params
instance in the env: the crane's feedforward torques, for one, are computed from the
controller's own load mass and winch inertias.

- :class:`ComputedTorquePD` for the arm: inverse dynamics plus PD on the joint errors,
  velocities estimated from the measured angles.
- :class:`FlatnessFeedforward` for the crane: the flatness torques of the planned move
  (from its own params),
  optional friction feedforward and PD feedback on the measured rope lengths
  (``kp = kd = 0`` and ``friction_compensation=False``: the paper's pure open loop).
- :class:`ReferenceFeedforward` for the mobile robot: the reference robot's (v_r, omega_r),
  optionally corrected by Kanayama's tracking law (``feedback=False``: pure feedforward).

Batched observations ``(n_envs, obs_dim)`` are handled as ``evaluate_policy`` sends them;
per-env memory is reset where ``episode_start`` is true. A non-finite observation raises a
``ValueError`` naming its entries (:meth:`EnvLayout.parse
<nmpc_gym.agents.layout.EnvLayout.parse>`). For a finite one whose control law gives no
finite input (a crane reference without a rope geometry, an overflow) the plant's safe
input is applied (:func:`~nmpc_gym.agents.fallback.safe_fallback`) and ``last_fallback``
says why.
"""

from __future__ import annotations

import numpy as np

from nmpc_gym.agents.fallback import (
    NUMERICAL_ERRORS,
    RAISE,
    planned_state,
    safe_fallback,
    state_from_measurement,
)
from nmpc_gym.agents.layout import EnvLayout
from nmpc_gym.models.arm import ArmParams, arm_bias, arm_mass_matrix
from nmpc_gym.models.crane import CraneParams, crane_feedforward
from nmpc_gym.models.spec import DEFAULT, get_plant
from nmpc_gym.scaling import input_to_action

__all__ = ["BASELINES", "ComputedTorquePD", "FlatnessFeedforward", "ReferenceFeedforward",
           "baseline_for", "register_baseline"]


class _BaselinePolicy:
    """Common batching and per-env memory for the classical policies."""

    plant: str = ""
    required_columns: tuple[str, ...] = ()

    def __init__(self, layout: EnvLayout):
        if not isinstance(layout, EnvLayout):
            raise TypeError(f"layout must be an EnvLayout, got {type(layout).__name__}")
        if self.plant and layout.plant != self.plant:
            raise ValueError(
                f"{type(self).__name__} controls the {self.plant} plant, not {layout.plant!r}"
            )
        layout.require_plain(type(self).__name__)
        missing = [c for c in self.required_columns if c not in layout.reference_columns]
        if missing:
            raise ValueError(f"the env's reference lacks the columns {missing}")
        self.layout = layout
        self._memory: dict[int, dict] = {}
        #: After each call, one entry per env of the batch: ``None`` where the control law's
        #: input was applied, else ``"<what was applied>: <why>"`` (see
        #: :mod:`nmpc_gym.agents.fallback`).
        self.last_fallback: list[str | None] = []

    @classmethod
    def for_env(cls, env, **options):
        """A policy for the env instance ``env`` (a single env, wrapped or not, or a vector
        env, read as :meth:`EnvLayout.from_env
        <nmpc_gym.agents.layout.EnvLayout.from_env>` says); options as keywords."""
        return cls(EnvLayout.from_env(env), **options)

    def reset(self) -> None:
        """Forget every env's memory (the next call starts new episodes)."""
        self._memory.clear()

    def _control(self, i: int, y: np.ndarray, preview: np.ndarray, memory: dict) -> np.ndarray:
        raise NotImplementedError

    def _fallback(self, y: np.ndarray, preview: np.ndarray, why: str) -> tuple[np.ndarray, str]:
        """The plant's safe input at the state of the measurement (else at the reference's
        planned state), and the reason to record."""
        spec = get_plant(self.layout.plant)
        params = spec.check_params(getattr(self, "params", None))
        cols = self.layout.reference_columns
        states = (state_from_measurement(spec, params, cols, y, preview[0]),
                  planned_state(spec, cols, preview[0]))
        u, what = safe_fallback(spec, params, states, self.layout.u_low, self.layout.u_high)
        return u, f"{what}: {why}"

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style ``predict``: returns (actions in [-1, 1], state) for the batch;
        ``ValueError`` for observations of another shape or with non-finite entries."""
        obs, single, starts = self.layout.parse(observation, episode_start)
        n = obs.shape[0]
        for i in np.flatnonzero(starts):
            self._memory.pop(int(i), None)
        y, preview = self.layout.split(obs)
        actions = np.empty((n, self.layout.u_low.shape[0]), dtype=np.float32)
        fallbacks: list[str | None] = []
        for i in range(n):
            memory = self._memory.setdefault(i, {})
            why = None
            try:
                with np.errstate(**RAISE):
                    u = np.asarray(self._control(i, y[i], preview[i], memory), dtype=np.float64)
                if not np.isfinite(u).all():
                    why = "the control law gave a non-finite input"
            except NUMERICAL_ERRORS as err:
                why = f"the control law raised {type(err).__name__} ({err})"
            if why is not None:
                u, why = self._fallback(y[i], preview[i], why)
            with np.errstate(over="ignore"):  # a huge input is clipped to the limit
                a = input_to_action(u, self.layout.u_low, self.layout.u_high)
            actions[i] = np.clip(a, -1.0, 1.0)
            fallbacks.append(why)
        self.last_fallback = fallbacks
        return (actions[0] if single else actions), state


class ComputedTorquePD(_BaselinePolicy):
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


class FlatnessFeedforward(_BaselinePolicy):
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


class ReferenceFeedforward(_BaselinePolicy):
    """The reference robot's (v_r, omega_r), optionally with Kanayama's feedback.

    With the pose error in the robot frame ``(e_x, e_y)`` and ``e_theta = theta_r - theta``::

        v     = v_r cos(e_theta) + k_x e_x
        omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

    :param feedback: ``False`` for the pure reference-input feedforward.
    """

    plant = "mobile_robot"
    required_columns = ("x", "y", "theta", "v", "omega")

    def __init__(
        self,
        layout: EnvLayout,
        feedback: bool = True,
        k_x: float = 2.0,
        k_y: float = 10.0,
        k_theta: float = 4.0,
    ):
        super().__init__(layout)
        self.feedback = bool(feedback)
        self.k_x, self.k_y, self.k_theta = float(k_x), float(k_y), float(k_theta)
        c = layout.column
        self._ix, self._iy, self._ith = c("x"), c("y"), c("theta")
        self._iv, self._iw = c("v"), c("omega")

    def _control(self, i, y, preview, memory):
        ref = preview[0]
        v_r, w_r = ref[self._iv], ref[self._iw]
        if not self.feedback:
            return np.array([v_r, w_r])
        th = y[2]
        dx, dy = ref[self._ix] - y[0], ref[self._iy] - y[1]
        e_x = np.cos(th) * dx + np.sin(th) * dy
        e_y = -np.sin(th) * dx + np.cos(th) * dy
        e_th = ref[self._ith] - th
        v = v_r * np.cos(e_th) + self.k_x * e_x
        w = w_r + v_r * (self.k_y * e_y + self.k_theta * np.sin(e_th))
        return np.array([v, w])


#: The classical baseline of each plant: a factory ``f(env) -> policy`` and its name in
#: reports (a plant without an entry has no classical baseline).
BASELINES: dict[str, tuple[str, object]] = {
    "arm": ("computed-torque-pd", ComputedTorquePD.for_env),
    "crane": ("flatness-pd", FlatnessFeedforward.for_env),
    "mobile_robot": ("kanayama", ReferenceFeedforward.for_env),
}


def register_baseline(plant: str, name: str, factory) -> None:
    """Make ``factory(env) -> policy`` the classical baseline of ``plant`` (reports call
    it ``name``)."""
    if not callable(factory):
        raise TypeError("factory must be callable: factory(env) -> policy")
    BASELINES[plant] = (str(name), factory)


def baseline_for(plant: str):
    """``(name, factory)`` of ``plant``'s classical baseline, or ``None``."""
    return BASELINES.get(plant)

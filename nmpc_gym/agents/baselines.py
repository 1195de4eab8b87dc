"""Classical controllers with the stable-baselines3 ``predict()`` interface.

They read nothing but the observation and the env's public attributes (``dt``,
``u_low``, ``u_high``, ``measurement_slice``, ``preview_slice``, ``preview_shape``,
``reference_columns``), and they hold their own nominal model parameters, so a
plant-model mismatch is simply a different params instance in the env.

- :class:`ComputedTorquePD` for the arm: inverse dynamics plus PD on the joint errors,
  velocities estimated from the measured angles.
- :class:`FlatnessFeedforward` for the crane: the flatness torques of the planned move,
  optional friction feedforward and PD feedback on the measured rope lengths
  (``kp = kd = 0`` and ``friction_compensation=False``: the paper's pure open loop).
- :class:`ReferenceFeedforward` for the mobile robot: the reference robot's (v_r, omega_r),
  optionally corrected by Kanayama's tracking law (``feedback=False``: pure feedforward).

Batched observations ``(n_envs, obs_dim)`` are handled as ``evaluate_policy`` sends them;
per-env memory is reset where ``episode_start`` is true.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmpc_gym.models.arm import ArmParams, arm_bias, arm_mass_matrix, default_arm_friction
from nmpc_gym.models.crane import CraneParams, default_winch_friction
from nmpc_gym.models.friction import LinearFrictionParams, friction_torque
from nmpc_gym.scaling import input_to_action

__all__ = ["ComputedTorquePD", "EnvLayout", "FlatnessFeedforward", "ReferenceFeedforward"]

#: Nominal friction models of the baselines: the plants' documented defaults, with their
#: smooth switch (so the feedforward is about zero when the desired velocity is zero).
NOMINAL_ARM_FRICTION = default_arm_friction()
NOMINAL_WINCH_FRICTION = default_winch_friction()


@dataclass(frozen=True)
class EnvLayout:
    """What a policy needs to know about an env, read from its public attributes."""

    env_name: str
    dt: float
    u_low: np.ndarray
    u_high: np.ndarray
    measurement_slice: slice
    preview_slice: slice
    preview_shape: tuple[int, int]
    reference_columns: tuple[str, ...]
    obs_dim: int

    @classmethod
    def from_env(cls, env) -> EnvLayout:
        """Read the layout from an env instance (wrapped or not) or an env id."""
        if isinstance(env, str):
            import gymnasium as gym

            made = gym.make(env)
            try:
                return cls.from_env(made)
            finally:
                made.close()
        base = getattr(env, "unwrapped", env)
        needed = ("dt", "u_low", "u_high", "measurement_slice", "preview_slice",
                  "preview_shape", "reference_columns", "observation_space")
        missing = [n for n in needed if not hasattr(base, n)]
        if missing:
            raise TypeError(
                f"{type(base).__name__} is not an nmpc_gym env (missing attributes {missing})"
            )
        return cls(
            env_name=type(base).__name__,
            dt=float(base.dt),
            u_low=np.asarray(base.u_low, dtype=np.float64).copy(),
            u_high=np.asarray(base.u_high, dtype=np.float64).copy(),
            measurement_slice=base.measurement_slice,
            preview_slice=base.preview_slice,
            preview_shape=tuple(base.preview_shape),
            reference_columns=tuple(base.reference_columns),
            obs_dim=int(base.observation_space.shape[0]),
        )

    def column(self, name: str) -> int:
        return self.reference_columns.index(name)

    def split(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(measurements (n, ny), preview (n, P, n_ref)) of a batch of observations."""
        y = obs[:, self.measurement_slice]
        preview = obs[:, self.preview_slice].reshape((obs.shape[0],) + self.preview_shape)
        return y, preview


def parse_batch(observation, episode_start, obs_dim: int) -> tuple[np.ndarray, bool, np.ndarray]:
    """``(observations (n, obs_dim) float64, single, episode starts (n,) bool)`` of a
    ``predict()`` call, validated; no ``episode_start`` means no env starts an episode."""
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    if single:
        obs = obs[None, :]
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise ValueError(
            f"observation must have shape ({obs_dim},) or (n_envs, {obs_dim}), got {obs.shape}"
        )
    n = obs.shape[0]
    if episode_start is None:
        return obs, single, np.zeros(n, dtype=bool)
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.shape[0] != n:
        raise ValueError(f"episode_start has {starts.shape[0]} entries for {n} envs")
    return obs, single, starts


class _BaselinePolicy:
    """Common batching and per-env memory for the classical policies."""

    expected_env: str = ""
    required_columns: tuple[str, ...] = ()

    def __init__(self, layout: EnvLayout):
        if self.expected_env and layout.env_name != self.expected_env:
            raise ValueError(
                f"{type(self).__name__} controls {self.expected_env}, not {layout.env_name}"
            )
        missing = [c for c in self.required_columns if c not in layout.reference_columns]
        if missing:
            raise ValueError(f"the env's reference lacks the columns {missing}")
        self.layout = layout
        self._memory: dict[int, dict] = {}

    @classmethod
    def for_env(cls, env, **options):
        """A policy for ``env`` (an env instance or an env id); options as keywords."""
        return cls(EnvLayout.from_env(env), **options)

    def reset(self) -> None:
        """Forget every env's memory (the next call starts new episodes)."""
        self._memory.clear()

    def _control(self, i: int, y: np.ndarray, preview: np.ndarray, memory: dict) -> np.ndarray:
        raise NotImplementedError

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style ``predict``: returns (actions in [-1, 1], state) for the batch."""
        obs, single, starts = parse_batch(observation, episode_start, self.layout.obs_dim)
        n = obs.shape[0]
        for i in np.flatnonzero(starts):
            self._memory.pop(int(i), None)
        y, preview = self.layout.split(obs)
        actions = np.empty((n, self.layout.u_low.shape[0]), dtype=np.float32)
        for i in range(n):
            memory = self._memory.setdefault(i, {})
            u = self._control(i, y[i], preview[i], memory)
            a = input_to_action(u, self.layout.u_low, self.layout.u_high)
            actions[i] = np.clip(a, -1.0, 1.0)
        return (actions[0] if single else actions), state


class ComputedTorquePD(_BaselinePolicy):
    """``tau = H(q)(ddq_d + Kd (dq_d - dq^) + Kp (q_d - q)) + h(q, dq^) + h_f(dq_d)``.

    :param params: the controller's nominal :class:`ArmParams` (paper values by default).
    :param friction: nominal friction used as feedforward at the desired velocity
        (default: :func:`default_arm_friction`); ``None`` for none.
    :param omega_n: closed-loop natural frequency [rad/s] (Kp = omega_n^2, Kd = 2 zeta omega_n).
    :param zeta: damping ratio.
    :param velocity_filter: weight in (0, 1] of the newest finite difference in the
        first-order filter that estimates dq from the measured angles (1: the plain
        backward difference, best here with the default encoder noise).
    """

    expected_env = "ArmEnv"
    required_columns = ("q1", "q2", "dq1", "dq2", "ddq1", "ddq2")

    def __init__(
        self,
        layout: EnvLayout,
        params: ArmParams | None = None,
        friction: LinearFrictionParams | None = NOMINAL_ARM_FRICTION,
        omega_n: float = 10.0,
        zeta: float = 1.0,
        velocity_filter: float = 1.0,
    ):
        super().__init__(layout)
        self.params = ArmParams() if params is None else params
        self._p = self.params.as_array()
        self._fp = None if friction is None else friction.as_array()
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
        if self._fp is not None:
            tau = tau + friction_torque(np.ascontiguousarray(ref[self._idq]), self._fp)
        return tau


class FlatnessFeedforward(_BaselinePolicy):
    """Flatness torques of the planned move (+ friction feedforward + rope-length PD).

    ``u = u_ff - h_f(omega_d) + Kp (l - l_d) + Kd (dl - dl_d)`` with ``l = (L1, L2 + L3)``
    the measured winch coordinates (a positive torque reels in, so a too long rope
    gets more torque). The winch friction acts with the motor torque
    (``J w' = T rho - u - h_f(w)``), so its feedforward is subtracted.

    :param params: nominal :class:`CraneParams` (for the winch radii of the friction map).
    :param friction: nominal winch friction (default :func:`default_winch_friction`) or
        ``None``; ``friction_compensation=False`` also disables it.
    :param kp: rope-length gains per winch [N*m/m]; ``0`` for the open loop.
    :param kd: rope-rate gains per winch [N*m*s/m].
    """

    expected_env = "CraneEnv"
    required_columns = ("L1", "L2", "L3", "dL1", "dL2", "dL3", "u1", "u2")

    def __init__(
        self,
        layout: EnvLayout,
        params: CraneParams | None = None,
        friction: LinearFrictionParams | None = NOMINAL_WINCH_FRICTION,
        friction_compensation: bool = True,
        kp=(2.5, 2.5),
        kd=(0.25, 0.25),
    ):
        super().__init__(layout)
        self.params = CraneParams() if params is None else params
        self._fp = friction.as_array() if (friction is not None and friction_compensation) else None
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
        u = np.array([ref[c["u1"]], ref[c["u2"]]])
        l_d = np.array([ref[c["L1"]], ref[c["L2"]] + ref[c["L3"]]])
        dl_d = np.array([ref[c["dL1"]], ref[c["dL2"]] + ref[c["dL3"]]])
        if self._fp is not None:
            omega_d = dl_d / np.array([self.params.rho1, self.params.rho2])
            u = u - friction_torque(omega_d, self._fp)
        return u + self.kp * (y[:2] - l_d) + self.kd * (y[2:4] - dl_d)


class ReferenceFeedforward(_BaselinePolicy):
    """The reference robot's (v_r, omega_r), optionally with Kanayama's feedback.

    With the pose error in the robot frame ``(e_x, e_y)`` and ``e_theta = theta_r - theta``::

        v     = v_r cos(e_theta) + k_x e_x
        omega = omega_r + v_r (k_y e_y + k_theta sin(e_theta))

    :param feedback: ``False`` for the pure reference-input feedforward.
    """

    expected_env = "MobileRobotEnv"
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

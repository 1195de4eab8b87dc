"""Friction identification experiments on ``nmpc_gym/Arm-v0``, done the way a lab would.

The experiment (:func:`run_experiment`) drives one joint at a time at a constant
velocity while the other joint is held at a fixed angle, for a list of velocity levels in
both directions (one episode per joint, level and direction). The arm env runs with its
friction on, the input disturbance off and the encoder noise on; the controller sees only
the measured angles, exactly as a policy does.

Excitation (per episode, swept joint ``j``, level ``V``, direction ``s = +-1``):

* start at rest at ``hold_position``;
* reference velocity ``s V m(t)`` with the smooth ramp ``m(t) = (1 - cos(pi t / T_r)) / 2``
  over ``ramp_time`` ``T_r``, then constant for ``hold_time``; the reference angle is its
  integral; the other joint's reference is constant;
* computed-torque PD control with the known rigid-body model
  (:class:`~nmpc_gym.plants.arm.model.ArmModel`, no friction compensation)::

      tau = H(q^) (ddq_d + Kp (q_d - q^) + Kd (dq_d - dq^)) + h(q^, dq^)

  with ``q^`` the measured angles and ``dq^`` their backward differences low-passed with
  time constant ``velocity_filter_time``. With a ramp reference a PD loop has no
  steady-state velocity error, so the joint settles at the commanded velocity.

Measurement of the friction torque: from the torque balance of the known rigid-body model
``H(q) ddq + h(q, dq) + h_f(dq) = tau`` with ``q, dq, ddq`` from the measured angles by
Savitzky-Golay smoothing and differentiation (``window`` samples, ``polyorder``)::

    M_k   = H(q_k) ddq_k + h(q_k, dq_k)                   (at the sample times t_k)
    h_f,k = SG0[ tau_k - (M_k + M_{k+1}) / 2 ]            (tau_k is held on [t_k, t_k+1))
    v_k   = (dq_k + dq_{k+1}) / 2

(the average of ``M`` aligns the model torque with the middle of the hold interval of
``tau_k``; the final Savitzky-Golay smoothing ``SG0``, over the longer
``smoothing_window``, removes the feedback torque jitter, driven by the encoder noise,
that the smoothed acceleration cannot follow). Only the samples of the velocity plateaus
are kept: after ``ramp_time + settle_time`` and at least half a window before the end of
the episode. With the default settings the measured plateau torques of the default arm
deviate from the truth by about 0.2 N*m (joint 1) and 0.1 N*m (joint 2) RMS per sample
(most of it at the lowest speeds, where the true velocity jitters across the Coulomb
switch), and by a few hundredths of a N*m on a plateau's mean above 0.05 rad/s.

The env's true velocity and friction (``info["state"]``, ``info["friction"]``) are
recorded next to each sample as ``true_velocity`` and ``true_friction``: they are the
simulation's ground truth, for verifying identified models only, never for fitting.

Data are saved with :meth:`FrictionData.save` (``.npz``) including a JSON metadata entry
(format version, env id, seeds, excitation settings, package version).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import gymnasium as gym
import numpy as np
from scipy.signal import savgol_filter

import nmpc_gym
from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.plants.arm.model import ArmModel
from nmpc_gym.plants.spec import DEFAULT
from nmpc_gym.scaling import input_to_action

__all__ = ["ExperimentSettings", "FORMAT_VERSION", "FrictionData", "run_experiment"]

#: Version of the ``.npz`` layout written by :meth:`FrictionData.save`.
FORMAT_VERSION = 1
ENV_ID = "nmpc_gym/Arm-v0"
_ARRAYS = ("velocity", "torque", "joint", "plateau", "true_velocity", "true_friction")
_PLATEAU_ARRAYS = ("plateau_velocity", "plateau_joint")

#: Default velocity levels [rad/s]: logarithmic, dense at low speed (Stribeck region).
DEFAULT_LEVELS = tuple(float(round(x, 4)) for x in np.geomspace(0.02, 3.0, 12))


def _positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise TypeError(f"{name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class ExperimentSettings:
    """Excitation and measurement settings of :func:`run_experiment` (module docstring)."""

    velocities: tuple[float, ...] = DEFAULT_LEVELS
    """Velocity levels V [rad/s] (> 0); each is run in both directions."""
    joints: tuple[int, ...] = (0, 1)
    """Joints to sweep."""
    hold_position: tuple[float, float] = (-0.6, 0.9)
    """Start (and held) joint angles [rad]."""
    ramp_time: float = 0.5
    """T_r: duration of the smooth velocity ramp [s]."""
    settle_time: float = 1.25
    """Time after the ramp before the plateau samples start [s] (longer than half the
    smoothing window, so that no ramp sample enters a plateau sample's smoothing)."""
    hold_time: float = 3.5
    """Duration of the constant-velocity phase [s]."""
    kp: float = 100.0
    """Kp [1/s^2] of the computed-torque PD loop."""
    kd: float = 20.0
    """Kd [1/s] of the computed-torque PD loop."""
    velocity_filter_time: float = 0.02
    """Time constant of the controller's low-passed velocity estimate [s]."""
    window: int = 15
    """Savitzky-Golay window of the differentiation [samples] (odd)."""
    smoothing_window: int = 61
    """Savitzky-Golay window of the final smoothing SG0 of the torque balance [samples]
    (odd; the friction is constant on a plateau, so a long window costs no bias)."""
    polyorder: int = 2
    """Savitzky-Golay polynomial order (>= 2 for an acceleration)."""
    noise_scale: float = 1.0
    """The env's encoder noise scale (1: the lab default)."""
    friction: LinearFrictionParams | None = DEFAULT
    """The simulated plant's friction law: ``DEFAULT`` (the env's documented friction), a
    :class:`~nmpc_gym.models.friction.LinearFrictionParams`, or ``None`` (no friction: a
    null experiment)."""

    def __post_init__(self):
        vel = tuple(float(v) for v in np.atleast_1d(np.asarray(self.velocities, dtype=float)))
        if not vel or not all(math.isfinite(v) and v > 0 for v in vel):
            raise ValueError(f"velocities must be a non-empty list of levels > 0, got {vel}")
        object.__setattr__(self, "velocities", vel)
        joints = tuple(int(j) for j in self.joints)
        if not joints or any(j not in (0, 1) for j in joints) or len(set(joints)) != len(joints):
            raise ValueError(f"joints must be distinct entries of (0, 1), got {self.joints}")
        object.__setattr__(self, "joints", joints)
        hold = tuple(float(q) for q in self.hold_position)
        if len(hold) != 2 or not all(math.isfinite(q) for q in hold):
            raise ValueError(f"hold_position must be two finite angles, got {self.hold_position}")
        object.__setattr__(self, "hold_position", hold)
        _positive(self, "ramp_time", "hold_time", "kp", "kd", "velocity_filter_time")
        if not (math.isfinite(self.settle_time) and self.settle_time >= 0):
            raise ValueError(f"settle_time must be >= 0, got {self.settle_time}")
        if not (math.isfinite(self.noise_scale) and self.noise_scale >= 0):
            raise ValueError(f"noise_scale must be >= 0, got {self.noise_scale}")
        for name in ("window", "smoothing_window", "polyorder"):
            if isinstance(getattr(self, name), bool) or not isinstance(
                getattr(self, name), (int, np.integer)
            ):
                raise TypeError(f"{name} must be an int, got {getattr(self, name)!r}")
        for name in ("window", "smoothing_window"):
            w = getattr(self, name)
            if w < 5 or w % 2 == 0:
                raise ValueError(f"{name} must be odd and >= 5, got {w}")
        if not 2 <= self.polyorder < self.window:
            raise ValueError(f"polyorder must be in [2, window), got {self.polyorder}")
        if not (self.friction is DEFAULT or self.friction is None
                or isinstance(self.friction, LinearFrictionParams)):
            raise TypeError(
                "friction must be DEFAULT (the env's friction), LinearFrictionParams or None "
                f"(no friction), got {type(self.friction).__name__}"
            )

    def episode_steps(self, dt: float) -> int:
        return int(round((self.ramp_time + self.hold_time) / dt))

    def to_dict(self) -> dict:
        """JSON-ready settings; ``friction`` is ``"default"``, ``"none"`` or the linear
        model's fields."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "friction"}
        d["velocities"] = list(self.velocities)
        d["joints"] = list(self.joints)
        d["hold_position"] = list(self.hold_position)
        if self.friction is DEFAULT:
            d["friction"] = "default"
        elif self.friction is None:
            d["friction"] = "none"
        else:
            d["friction"] = {k: (list(v) if isinstance(v, tuple) else v)
                             for k, v in asdict(self.friction).items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ExperimentSettings:
        """The settings of :meth:`to_dict` (a missing or null ``friction``, as records
        written before ``"default"``/``"none"`` have it, is the env's default)."""
        d = dict(d)
        fr = d.pop("friction", None)
        if fr is None or fr == "default":
            friction = DEFAULT
        elif fr == "none":
            friction = None
        elif isinstance(fr, dict):
            friction = LinearFrictionParams(**fr)
        else:
            raise ValueError(f"friction must be 'default', 'none' or a dict, got {fr!r}")
        return cls(**d, friction=friction)


@dataclass(frozen=True, eq=False)
class FrictionData:
    """Measured friction samples of the velocity plateaus (module docstring).

    One entry per sample in each per-sample array; one per plateau in the plateau arrays.
    """

    velocity: np.ndarray
    """Measured (smoothed) velocity of the swept joint [rad/s]."""
    torque: np.ndarray
    """Measured friction torque of the swept joint [N*m]."""
    joint: np.ndarray
    """Index of the swept joint (int)."""
    plateau: np.ndarray
    """Index of the sample's plateau (int, into the plateau arrays)."""
    true_velocity: np.ndarray
    """Simulation truth: velocity of the swept joint (verification only, never fitting)."""
    true_friction: np.ndarray
    """Simulation truth: friction torque of the swept joint (verification only)."""
    plateau_velocity: np.ndarray
    """Commanded velocity s V of each plateau [rad/s]."""
    plateau_joint: np.ndarray
    """Swept joint of each plateau."""
    metadata: dict = field(default_factory=dict)
    """JSON-serialisable description (format version, env id, seeds, settings, version)."""

    def __post_init__(self):
        n = None
        for name in _ARRAYS:
            kind = np.int64 if name in ("joint", "plateau") else np.float64
            arr = self._array(name, kind)
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise ValueError(f"{name} has {arr.size} samples, expected {n} like velocity")
        m = None
        for name in _PLATEAU_ARRAYS:
            kind = np.int64 if name == "plateau_joint" else np.float64
            arr = self._array(name, kind)
            if m is None:
                m = arr.size
            elif arr.size != m:
                raise ValueError(f"{name} has {arr.size} entries, expected {m} plateaus")
        if n == 0:
            raise ValueError("friction data must hold at least one sample")
        if np.any((self.plateau < 0) | (self.plateau >= m)):
            raise ValueError(f"plateau indices must lie in [0, {m})")
        if np.any(self.joint != self.plateau_joint[self.plateau]):
            raise ValueError("joint must equal plateau_joint of each sample's plateau")
        if np.any(self.joint < 0):
            raise ValueError("joint indices must be >= 0")
        if not isinstance(self.metadata, dict):
            raise TypeError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        try:
            json.dumps(self.metadata)
        except TypeError as exc:
            raise TypeError(f"metadata must be JSON-serialisable: {exc}") from None

    def _array(self, name: str, kind) -> np.ndarray:
        raw = getattr(self, name)
        arr = np.array(raw)
        if arr.ndim != 1:
            raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
        if kind is np.int64:
            if arr.size and not np.issubdtype(arr.dtype, np.integer):
                raise TypeError(f"{name} must hold integers, got dtype {arr.dtype}")
            arr = arr.astype(np.int64)
        else:
            if arr.size and not np.issubdtype(arr.dtype, np.number):
                raise TypeError(f"{name} must be numeric, got dtype {arr.dtype}")
            arr = arr.astype(np.float64)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite (no NaN or inf)")
        arr.flags.writeable = False
        object.__setattr__(self, name, arr)
        return arr

    # ------------------------------------------------------------------ access
    @property
    def n_samples(self) -> int:
        return int(self.velocity.size)

    @property
    def n_joints(self) -> int:
        """Joints of the arm (2), whether or not all were swept."""
        return int(self.metadata.get("n_joints", int(self.joint.max()) + 1))

    def joint_data(self, j: int, truth: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(velocities, torques) of joint ``j``; ``truth=True``: the simulation truth."""
        sel = self.joint == j
        if truth:
            return self.true_velocity[sel].copy(), self.true_friction[sel].copy()
        return self.velocity[sel].copy(), self.torque[sel].copy()

    def per_joint(self, truth: bool = False) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Lists of per-joint (velocities, torques) for joints 0 .. n_joints-1."""
        pairs = [self.joint_data(j, truth) for j in range(self.n_joints)]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    def subset(self, mask) -> FrictionData:
        """The samples where ``mask`` is true (plateau arrays kept)."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.n_samples,):
            raise ValueError(f"mask must have shape ({self.n_samples},), got {mask.shape}")
        return replace(self, **{k: getattr(self, k)[mask] for k in _ARRAYS})

    def split(self, validation_fraction: float, seed: int = 0) -> tuple[FrictionData, FrictionData]:
        """Random (train, validation) split of the samples, stratified by plateau so that
        both parts cover every velocity level."""
        if not (0.0 < validation_fraction < 1.0):
            raise ValueError(f"validation_fraction must be in (0, 1), got {validation_fraction}")
        rng = np.random.default_rng(seed)
        val = np.zeros(self.n_samples, dtype=bool)
        for p in np.unique(self.plateau):
            idx = np.flatnonzero(self.plateau == p)
            k = int(round(validation_fraction * idx.size))
            val[rng.choice(idx, size=min(k, idx.size - 1), replace=False)] = True
        return self.subset(~val), self.subset(val)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` file (arrays plus the JSON ``metadata`` entry)."""
        path = Path(path)
        meta = dict(self.metadata)
        meta["format_version"] = FORMAT_VERSION
        arrays = {k: getattr(self, k) for k in _ARRAYS + _PLATEAU_ARRAYS}
        with open(path, "wb") as fh:
            np.savez(fh, metadata=np.array(json.dumps(meta)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> FrictionData:
        """Read a file written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is missing, truncated or corrupted (not a readable ``.npz``
            archive, a damaged entry) or not friction data of this format version
            (missing entries, another version, inconsistent shapes or non-finite values).
            The message names the file and how to get a good one.
        """
        path = Path(path)
        recover = ("rerun the experiment and save it again (`python train/friction.py "
                   f"--run-experiment --save-data {path}` or FrictionData.save)")
        # a truncated or bit-flipped archive fails in the zip reader (BadZipFile, a CRC
        # error, "encrypted" or "compression method" flags), the decompressor
        # (zlib.error), the .npy header parser (ValueError) or runs out of bytes
        # (EOFError), when it is opened or when an entry is read: whatever the reader
        # raises there is a damaged file
        try:
            npz = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise ValueError(
                f"{path} is not a readable .npz file (missing, truncated or corrupted: "
                f"{type(exc).__name__}: {exc}); {recover}"
            ) from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise ValueError(f"{path} is a single .npy array, not an .npz archive of friction "
                             f"data; {recover}")
        with npz:
            keys = set(npz.files)
            needed = set(_ARRAYS + _PLATEAU_ARRAYS) | {"metadata"}
            missing = sorted(needed - keys)
            if missing:
                raise ValueError(
                    f"{path} is not friction identification data: missing {missing}; {recover}"
                )
            try:
                raw_meta = npz["metadata"]
                arrays = {k: npz[k] for k in _ARRAYS + _PLATEAU_ARRAYS}
            except Exception as exc:  # a damaged entry (see above)
                raise ValueError(
                    f"{path} is damaged (truncated or corrupted entry: {type(exc).__name__}: "
                    f"{exc}); {recover}"
                ) from None
            try:
                meta = json.loads(str(raw_meta[()]))
            except (json.JSONDecodeError, TypeError, IndexError, ValueError) as exc:
                raise ValueError(
                    f"{path}: metadata is not a JSON string: {exc}; {recover}"
                ) from None
            if not isinstance(meta, dict):
                raise ValueError(f"{path}: metadata must be a JSON object; {recover}")
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                raise ValueError(
                    f"{path} has format version {version!r}; this code reads version "
                    f"{FORMAT_VERSION}"
                )
        try:
            return cls(**arrays, metadata=meta)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{path}: inconsistent friction data: {exc}; {recover}") from None


# ---------------------------------------------------------------------- experiment
class _ComputedTorquePD:
    """The experiment's controller (module docstring); measured angles only."""

    def __init__(self, model: ArmModel, s: ExperimentSettings, dt: float):
        self.model = model
        self.s = s
        self.dt = dt
        self.alpha = dt / (s.velocity_filter_time + dt)
        self.q_prev: np.ndarray | None = None
        self.dq = np.zeros(2)

    def __call__(self, q: np.ndarray, qd: np.ndarray, dqd: np.ndarray, ddqd: np.ndarray):
        if self.q_prev is not None:
            raw = (q - self.q_prev) / self.dt
            self.dq = self.dq + self.alpha * (raw - self.dq)
        self.q_prev = q.copy()
        s = self.s
        acc = ddqd + s.kp * (qd - q) + s.kd * (dqd - self.dq)
        return self.model.mass_matrix(q) @ acc + self.model.bias(q, self.dq)


def _reference(s: ExperimentSettings, j: int, level: float, t: np.ndarray):
    """Reference (q_d, dq_d, ddq_d) of the swept joint at times t."""
    Tr = s.ramp_time
    tt = np.minimum(t, Tr)
    m = 0.5 * (1.0 - np.cos(np.pi * tt / Tr))
    dm = np.where(t < Tr, 0.5 * np.pi / Tr * np.sin(np.pi * tt / Tr), 0.0)
    # integral of m: t/2 - Tr/(2 pi) sin(pi t/Tr) on the ramp, then + (t - Tr)
    ramp_int = 0.5 * tt - Tr / (2.0 * np.pi) * np.sin(np.pi * tt / Tr)
    q = s.hold_position[j] + level * (ramp_int + np.maximum(t - Tr, 0.0))
    return q, level * m, level * dm


def _episode(env, model, s: ExperimentSettings, j: int, level: float, seed: int):
    dt = env.unwrapped.dt
    n = s.episode_steps(dt)
    t = np.arange(n + 1) * dt
    qj, dqj, ddqj = _reference(s, j, level, t)
    qd = np.tile(np.array(s.hold_position), (n + 1, 1))
    dqd = np.zeros((n + 1, 2))
    ddqd = np.zeros((n + 1, 2))
    qd[:, j], dqd[:, j], ddqd[:, j] = qj, dqj, ddqj
    base = env.unwrapped
    x0 = np.array([s.hold_position[0], s.hold_position[1], 0.0, 0.0])
    obs, info = env.reset(seed=seed, options={"state": x0})
    ctrl = _ComputedTorquePD(model, s, dt)
    ys = [obs[base.measurement_slice].astype(np.float64)]
    taus = np.empty((n, 2))
    tv = [info["state"][2 + j]]
    tf = [info["friction"][j]]
    for k in range(n):
        tau = ctrl(ys[-1], qd[k], dqd[k], ddqd[k])
        a = np.clip(input_to_action(tau, base.u_low, base.u_high), -1.0, 1.0)
        obs, _, term, trunc, info = env.step(a)
        if term:
            raise RuntimeError(
                f"identification episode terminated ({info['termination']}) at joint {j}, "
                f"velocity {level}: lower the velocity levels"
            )
        taus[k] = info["input"]
        ys.append(obs[base.measurement_slice].astype(np.float64))
        tv.append(info["state"][2 + j])
        tf.append(info["friction"][j])
    return np.array(ys), taus, np.array(tv), np.array(tf)


def measure_friction(
    model: ArmModel,
    y: np.ndarray,
    tau: np.ndarray,
    dt: float,
    window: int,
    polyorder: int,
    smoothing_window: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Friction torques and velocities of both joints from measured angles ``y``
    (n + 1, 2) and held torques ``tau`` (n, 2) (module docstring); shapes (n, 2).

    ``window`` is the differentiation window, ``smoothing_window`` that of the final
    smoothing of the torque balance."""
    y = np.asarray(y, dtype=np.float64)
    tau = np.asarray(tau, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != 2 or tau.shape != (y.shape[0] - 1, 2):
        raise ValueError(
            f"need angles (n + 1, 2) and torques (n, 2), got {y.shape} and {tau.shape}"
        )
    if y.shape[0] < max(window, smoothing_window) + 1:
        raise ValueError(
            f"need more than {max(window, smoothing_window)} samples (the windows), "
            f"got {y.shape[0]}"
        )
    q = savgol_filter(y, window, polyorder, deriv=0, axis=0)
    dq = savgol_filter(y, window, polyorder, deriv=1, delta=dt, axis=0)
    ddq = savgol_filter(y, window, polyorder, deriv=2, delta=dt, axis=0)
    M = np.array([model.inverse_dynamics(q[k], dq[k], ddq[k]) for k in range(y.shape[0])])
    raw = tau - 0.5 * (M[:-1] + M[1:])
    h = savgol_filter(raw, smoothing_window, polyorder, deriv=0, axis=0)
    v = 0.5 * (dq[:-1] + dq[1:])
    return h, v


def run_experiment(
    settings: ExperimentSettings | None = None, seed: int = 0, env_kwargs: dict | None = None
) -> FrictionData:
    """Run the identification experiment of the module docstring on ``nmpc_gym/Arm-v0``.

    Parameters
    ----------
    settings:
        :class:`ExperimentSettings` (defaults when ``None``).
    seed:
        Episode ``i`` (in the order joint, level, direction) is reset with ``seed + i``
        (the encoder noise).
    env_kwargs:
        Extra ``gym.make`` arguments (e.g. ``params`` for a plant unlike the model).

    Returns
    -------
    FrictionData
        The plateau samples, with metadata.
    """
    s = ExperimentSettings() if settings is None else settings
    if not isinstance(s, ExperimentSettings):
        raise TypeError(f"settings must be ExperimentSettings, got {type(s).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    kwargs = dict(env_kwargs or {})
    for key in ("friction", "disturbance", "measurement_noise", "noise_scale"):
        if key in kwargs:
            raise ValueError(f"env_kwargs must not set {key!r}: the experiment fixes it")
    # the env's friction argument: True (its documented friction), False or a model
    env_friction = True if s.friction is DEFAULT else (False if s.friction is None
                                                       else s.friction)
    env = gym.make(
        ENV_ID, friction=env_friction, disturbance=False,
        measurement_noise=True, noise_scale=s.noise_scale, **kwargs,
    )
    model = ArmModel()  # the known rigid-body model (the paper's parameters)
    dt = env.unwrapped.dt
    start = int(round((s.ramp_time + s.settle_time) / dt))
    n = s.episode_steps(dt)
    stop = n - max(s.window, s.smoothing_window) // 2
    if stop - start < 3:
        raise ValueError(
            "hold_time is too short for settle_time and the smoothing window: no plateau "
            "samples remain"
        )
    cols = {k: [] for k in _ARRAYS}
    p_vel, p_joint, seeds = [], [], []
    episode = 0
    try:
        for j in s.joints:
            for level in s.velocities:
                for sign in (1.0, -1.0):
                    ep_seed = int(seed) + episode
                    y, tau, tv, tf = _episode(env, model, s, j, sign * level, ep_seed)
                    h, v = measure_friction(
                        model, y, tau, dt, s.window, s.polyorder, s.smoothing_window
                    )
                    sl = slice(start, stop)
                    cnt = stop - start
                    cols["velocity"].append(v[sl, j])
                    cols["torque"].append(h[sl, j])
                    cols["joint"].append(np.full(cnt, j))
                    cols["plateau"].append(np.full(cnt, len(p_vel)))
                    cols["true_velocity"].append(tv[sl])
                    cols["true_friction"].append(tf[sl])
                    p_vel.append(sign * level)
                    p_joint.append(j)
                    seeds.append(ep_seed)
                    episode += 1
    finally:
        env.close()
    meta = {
        "format_version": FORMAT_VERSION,
        "env_id": ENV_ID,
        "env_kwargs": {"disturbance": False, "measurement_noise": True,
                       "noise_scale": s.noise_scale,
                       **{k: repr(v) for k, v in kwargs.items()}},
        "seed": int(seed),
        "episode_seeds": seeds,
        "dt": dt,
        "n_joints": 2,
        "settings": s.to_dict(),
        "package_version": nmpc_gym.__version__,
        "note": "true_velocity/true_friction are simulation truth, for verification only",
    }
    return FrictionData(
        **{k: np.concatenate(v) for k, v in cols.items()},
        plateau_velocity=np.array(p_vel), plateau_joint=np.array(p_joint, dtype=np.int64),
        metadata=meta,
    )

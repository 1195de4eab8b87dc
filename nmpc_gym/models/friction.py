"""Linear-in-parameters friction of eq. (17)-(18) of the paper.

For one joint (or winch, or drive) with velocity ``v`` the friction torque is::

    h(v) = mu(v) * theta_P . xi_P(v) + (1 - mu(v)) * theta_N . xi_N(v)         (17)
         = theta_F . xi_F(v)                                                    (18)

with ``mu(v) = 1`` for ``v >= 0`` and 0 otherwise, and Coulomb + viscous + Stribeck
regressors for the two velocity regimes::

    xi_P(v) = ( 1, v,  s(v))     theta_P = (F_c+, F_v+, F_s+)
    xi_N(v) = (-1, v, -s(v))     theta_N = (F_c-, F_v-, F_s-)
    s(v)    = exp(-|v / v_s| ** delta)

so that with positive parameters the friction always opposes the motion. The compact
vectors of eq. (18) are ``theta_F = (theta_N, theta_P)`` and
``xi_F = ((1 - mu) xi_N, mu xi_P)`` (six entries per joint, see :func:`regressor`).

``delta = 2`` (Gaussian Stribeck curve) is the form the linear fit of the paper assumes;
another exponent gives a Stribeck shape outside that form (used to test identification
methods on a friction law the regressors cannot represent exactly).

A simulator cannot integrate the jump at ``v = 0`` with a fixed-step method without
chattering, so the plants use a smooth form with a small ``smoothing_velocity`` eps::

    h_eps(v) = t(v) C(v) + v V(v),    t = tanh(v / eps),   mu_eps = (1 + t) / 2
    C = mu_eps (F_c+ + F_s+ s) + (1 - mu_eps) (F_c- + F_s- s)
    V = mu_eps F_v+ + (1 - mu_eps) F_v-

which equals eq. (17) for ``|v| >> eps``, is zero at ``v = 0`` and has the sign of ``v``
everywhere, also with asymmetric levels (linear in theta_F with the regressor
``((1 - mu) (t, v, t s), mu (t, v, t s))``); ``eps = 0`` gives the exact switch of
eq. (17). Controllers use the same functions.

Kernel array
------------
Every compiled consumer (simulators, EKF, the NMPC solver) reads joint ``j``'s friction
from row ``fp[j]`` of one float64 array through the model's ``kernel``. A row holds one
of two models:

* the linear model (:meth:`LinearFrictionParams.as_array`), columns
  :data:`FRICTION_COLUMNS` ``(F_c-, F_v-, F_s-, F_c+, F_v+, F_s+, v_s, delta, eps)``, with
  ``v_s > 0``; columns beyond 9 (in an array widened for another row) are ignored;
* a first-order Takagi-Sugeno (neuro-fuzzy) model with ``R`` rules
  (:meth:`TakagiSugenoFriction.as_array`), marked by ``fp[j, 6] = -R``::

      column 0..5            unused (0)
      column 6               -R  (the marker; a linear row has v_s > 0 here)
      column 7               eps_t: velocity scale of the tanh regressor (> 0)
      column 8               unused (0)
      columns 9 + 5 r + 0..4 rule r = 0..R-1: (c_r, sigma_r, a_r, b_r, g_r)

  with the model (normalised Gaussian firing strengths, consequents linear in the
  regressors ``(1, v, tanh(v / eps_t))``)::

      w_r(v) = exp(-((v - c_r) / sigma_r)^2 / 2),     phi_r = w_r / sum_k w_k
      h(v)   = sum_r phi_r(v) (a_r + b_r v + g_r tanh(v / eps_t))

  The width of the array is ``9 + 5 R`` (the largest ``R`` of its rows).

* a linear row plus a residual (:class:`ResidualFriction`): columns 0..8 the linear model
  as above (its ``v_s > 0``), then::

      column 9, 10, 11       F_e, v_e, F_q: an exponential Stribeck term and quadratic drag
      column 12              H: hidden units of the residual network (>= 0)
      column 13              b: the network's output bias
      column 14, 15          v_lo, v_hi: the velocity range the network is evaluated on
      columns 16 + 3 k + 0..2  unit k = 0..H-1: (w_k, c_k, a_k)

  with the model (``t`` the linear model's switch: ``tanh(v / eps)``, or ``sign(v)`` for
  ``eps = 0``)::

      h(v) = h_linear(v) + F_e t(v) exp(-|v| / v_e) + F_q v |v|
             + b + sum_k a_k tanh(w_k clip(v, v_lo, v_hi) + c_k)

  (outside the range of its data a learned network is held at the range's edge instead
  of extrapolated). The width of the array is ``16 + 3 H``. The same type holds a plant
  friction of another shape than eq. (17) (``F_e``, ``F_q``; the ``unmodelled`` scenarios)
  and a controller's nominal model plus a learned residual network
  (:mod:`nmpc_gym.models.friction_residual`).

Which model a row holds is decided by the model's Python type: every friction model has
a compiled ``kernel`` ``(v, fp, j) -> (h, dh/dv)`` (:func:`linear_joint_friction`,
:func:`ts_joint_friction` or :func:`residual_joint_friction`) that the compiled consumers
take as an argument next to the array, so numba compiles each consumer once per friction
model type (the linear model's inner loops carry no rule code). :func:`friction_arrays`
returns that pair for a model, :func:`no_friction` the pair of "no friction model"
(``None``). The linear kernel returns NaN for a Takagi-Sugeno row, so that a mixed-up pair
cannot pass silently.

The files of an exported neuro-fuzzy model (and of the shipped one) are read, checksums
verified, by :mod:`nmpc_gym.models.friction_files`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from nmpc_gym.validation import check_number, check_numbers

__all__ = [
    "LinearFrictionParams",
    "TakagiSugenoFriction",
    "check_friction_model",
    "friction_arrays",
    "friction_rows",
    "friction_torque",
    "friction_torque_and_derivative",
    "linear_joint_friction",
    "no_friction",
    "ts_joint_friction",
    "regressor",
]

#: Column order of :meth:`LinearFrictionParams.as_array`.
FRICTION_COLUMNS = ("F_c-", "F_v-", "F_s-", "F_c+", "F_v+", "F_s+", "v_s", "delta", "eps")
#: First column of the rule block of a Takagi-Sugeno row, and the columns per rule.
TS_RULE_OFFSET = 9
TS_RULE_COLUMNS = ("c", "sigma", "a", "b", "g")


def _as_tuple(name: str, value) -> tuple[float, ...]:
    out = check_numbers(name, value)
    if not out:
        raise ValueError(f"{name} must not be empty (one entry per joint)")
    return out


@dataclass(frozen=True)
class LinearFrictionParams:
    """Parameters of eq. (17)-(18) for ``n`` joints (one entry per joint in each field).

    Units are those of the joint: N*m and rad/s for the arm and the crane winches,
    m/s (or rad/s) of lost velocity for the mobile robot's drives.
    """

    coulomb_pos: tuple[float, ...]
    """F_c+: Coulomb level for v >= 0 (>= 0)."""
    coulomb_neg: tuple[float, ...]
    """F_c-: Coulomb level for v < 0 (>= 0; the torque is -F_c-)."""
    viscous_pos: tuple[float, ...]
    """F_v+: viscous coefficient for v >= 0 (>= 0)."""
    viscous_neg: tuple[float, ...]
    """F_v-: viscous coefficient for v < 0 (>= 0)."""
    stribeck_pos: tuple[float, ...]
    """F_s+: Stribeck (breakaway minus Coulomb) level for v >= 0 (>= 0)."""
    stribeck_neg: tuple[float, ...]
    """F_s-: Stribeck level for v < 0 (>= 0)."""
    stribeck_velocity: tuple[float, ...]
    """v_s: Stribeck velocity (> 0)."""
    stribeck_exponent: float = 2.0
    """delta: shape of the Stribeck curve; 2 is the Gaussian form of the linear model."""
    smoothing_velocity: float = 0.0
    """eps: width of the smooth switch at v = 0 (0: the exact switch of eq. 17)."""

    def __post_init__(self):
        n = None
        for fld in fields(self):
            if fld.name in ("stribeck_exponent", "smoothing_velocity"):
                continue
            value = _as_tuple(fld.name, getattr(self, fld.name))
            object.__setattr__(self, fld.name, value)
            if n is None:
                n = len(value)
            elif len(value) != n:
                raise ValueError(
                    f"all friction fields need one entry per joint: {fld.name} has "
                    f"{len(value)} entries, expected {n}"
                )
            if fld.name == "stribeck_velocity":
                if min(value) <= 0:
                    raise ValueError(f"stribeck_velocity must be > 0, got {value}")
            elif min(value) < 0:
                raise ValueError(f"{fld.name} must be >= 0 (friction opposes motion), got {value}")
        if not (np.isfinite(self.stribeck_exponent) and self.stribeck_exponent > 0):
            raise ValueError(f"stribeck_exponent must be > 0, got {self.stribeck_exponent}")
        if not (np.isfinite(self.smoothing_velocity) and self.smoothing_velocity >= 0):
            raise ValueError(f"smoothing_velocity must be >= 0, got {self.smoothing_velocity}")

    @property
    def n_joints(self) -> int:
        return len(self.coulomb_pos)

    @property
    def kernel(self):
        """The compiled row evaluator of this model type, :func:`linear_joint_friction`."""
        return linear_joint_friction

    def torque(self, v) -> np.ndarray:
        """Friction torque ``h(v)`` per joint, ``v`` shape (n_joints,)."""
        return _torque(self, v)

    def theta(self) -> np.ndarray:
        """The compact parameter vectors theta_F of eq. (18), shape (n_joints, 6)."""
        return np.array(
            [
                self.coulomb_neg,
                self.viscous_neg,
                self.stribeck_neg,
                self.coulomb_pos,
                self.viscous_pos,
                self.stribeck_pos,
            ],
            dtype=np.float64,
        ).T.copy()

    def as_array(self) -> np.ndarray:
        """Parameters packed for the compiled kernels, shape (n_joints, 9), columns
        :data:`FRICTION_COLUMNS`."""
        n = self.n_joints
        out = np.empty((n, 9))
        out[:, :6] = self.theta()
        out[:, 6] = self.stribeck_velocity
        out[:, 7] = self.stribeck_exponent
        out[:, 8] = self.smoothing_velocity
        return out

    def level_mask(self) -> np.ndarray:
        """1.0 where an entry of :meth:`as_array` is a friction level (scales the torque
        linearly: Coulomb, viscous and Stribeck levels), 0.0 elsewhere; same shape. The
        array ``fp * (1 + (k - 1) mask)`` is the model :meth:`scaled` by ``k``."""
        out = np.zeros((self.n_joints, 9))
        out[:, :6] = 1.0
        return out

    @classmethod
    def zero(cls, n_joints: int) -> LinearFrictionParams:
        """No friction on ``n_joints`` joints."""
        z = (0.0,) * n_joints
        return cls(z, z, z, z, z, z, (1.0,) * n_joints)

    def scaled(self, factor: float) -> LinearFrictionParams:
        """A copy with every friction level multiplied by ``factor`` (model mismatch)."""
        if not (np.isfinite(factor) and factor >= 0):
            raise ValueError(f"factor must be finite and >= 0, got {factor}")
        s = lambda v: tuple(factor * x for x in v)  # noqa: E731
        return LinearFrictionParams(
            s(self.coulomb_pos), s(self.coulomb_neg), s(self.viscous_pos),
            s(self.viscous_neg), s(self.stribeck_pos), s(self.stribeck_neg),
            self.stribeck_velocity, self.stribeck_exponent, self.smoothing_velocity,
        )


def _read_only(name: str, value, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array") from None
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class TakagiSugenoFriction:
    """A first-order Takagi-Sugeno friction model per joint, for the compiled kernels.

    The model of the module docstring (``R`` rules per joint, Gaussian antecedents on the
    joint velocity, consequents linear in ``(1, v, tanh(v / eps_t))``). It is what
    :meth:`nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction.export` returns; it needs no
    torch. Like :class:`LinearFrictionParams` it has :meth:`as_array` (the kernel array)
    and :attr:`n_joints`, so controllers and estimators take either.
    """

    centres: np.ndarray
    """c_r: rule centres [velocity units], shape (n_joints, R)."""
    widths: np.ndarray
    """sigma_r: Gaussian widths (> 0), shape (n_joints, R)."""
    consequents: np.ndarray
    """(a_r, b_r, g_r) per rule, shape (n_joints, R, 3)."""
    tanh_velocity: float
    """eps_t: velocity scale of the tanh regressor (> 0)."""

    def __post_init__(self):
        c = _read_only("centres", self.centres, 2)
        w = _read_only("widths", self.widths, 2)
        th = _read_only("consequents", self.consequents, 3)
        if w.shape != c.shape:
            raise ValueError(f"widths must have the shape of centres {c.shape}, got {w.shape}")
        if th.shape != c.shape + (3,):
            raise ValueError(
                f"consequents must have shape {c.shape + (3,)} (a, b, g per rule), got {th.shape}"
            )
        if np.any(w <= 0):
            raise ValueError(f"widths must be > 0, got {w}")
        eps = check_number("tanh_velocity", self.tanh_velocity, minimum=0.0,
                           exclusive_minimum=True)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "widths", w)
        object.__setattr__(self, "consequents", th)
        object.__setattr__(self, "tanh_velocity", float(eps))

    @property
    def n_joints(self) -> int:
        return int(self.centres.shape[0])

    @property
    def n_rules(self) -> int:
        return int(self.centres.shape[1])

    @property
    def kernel(self):
        """The compiled row evaluator of this model type, :func:`ts_joint_friction`."""
        return ts_joint_friction

    def torque(self, v) -> np.ndarray:
        """Friction torque ``h(v)`` per joint, ``v`` shape (n_joints,)."""
        return _torque(self, v)

    def level_mask(self) -> np.ndarray:
        """1.0 where an entry of :meth:`as_array` scales the torque linearly (the rules'
        consequents ``a, b, g``), 0.0 elsewhere (centres, widths, the header); same
        shape."""
        n, R = self.centres.shape
        out = np.zeros((n, TS_RULE_OFFSET + 5 * R))
        for r in range(R):
            out[:, TS_RULE_OFFSET + 5 * r + 2: TS_RULE_OFFSET + 5 * r + 5] = 1.0
        return out

    def as_array(self) -> np.ndarray:
        """The kernel array, shape (n_joints, 9 + 5 R) (layout in the module docstring)."""
        n, R = self.centres.shape
        out = np.zeros((n, TS_RULE_OFFSET + 5 * R))
        out[:, 6] = -R
        out[:, 7] = self.tanh_velocity
        block = np.concatenate(
            [self.centres[..., None], self.widths[..., None], self.consequents], axis=-1
        )
        out[:, TS_RULE_OFFSET:] = block.reshape(n, 5 * R)
        return out

    @classmethod
    def from_array(cls, fp) -> TakagiSugenoFriction:
        """The model of a kernel array written by :meth:`as_array`.

        Raises
        ------
        ValueError
            If ``fp`` is not such an array (wrong shape, marker or rule count).
        """
        fp = np.asarray(fp, dtype=np.float64)
        if fp.ndim != 2 or fp.shape[1] < TS_RULE_OFFSET + 5:
            raise ValueError(
                f"a Takagi-Sugeno kernel array has shape (n_joints, 9 + 5 R), got {fp.shape}"
            )
        marks = fp[:, 6]
        R = int(round(-marks[0]))
        if R < 1 or np.any(marks != -R):
            raise ValueError(
                f"column 6 must hold the same marker -R (R >= 1) in every row, got {marks}"
            )
        if fp.shape[1] != TS_RULE_OFFSET + 5 * R:
            raise ValueError(
                f"{R} rules need {TS_RULE_OFFSET + 5 * R} columns, the array has {fp.shape[1]}"
            )
        eps = fp[:, 7]
        if np.any(eps != eps[0]):
            raise ValueError(f"all rows must share one tanh velocity (column 7), got {eps}")
        block = fp[:, TS_RULE_OFFSET:].reshape(fp.shape[0], R, 5)
        return cls(block[..., 0], block[..., 1], block[..., 2:], float(eps[0]))

    def with_tanh_velocity(self, tanh_velocity: float) -> TakagiSugenoFriction:
        """A copy with another tanh scale (a controller's smoother switch)."""
        return TakagiSugenoFriction(self.centres, self.widths, self.consequents, tanh_velocity)

    def evaluate(self, v) -> tuple[np.ndarray, np.ndarray]:
        """``h(v)`` and ``dh/dv`` through the compiled kernel; ``v`` shape (..., n_joints)."""
        return _evaluate(self, v)


def _evaluate(model, v) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, dtype=np.float64)
    if v.ndim == 0 or v.shape[-1] != model.n_joints:
        raise ValueError(
            f"velocity must have last dimension {model.n_joints} (one per joint), "
            f"got shape {v.shape}"
        )
    if not np.all(np.isfinite(v)):
        raise ValueError("velocity must be finite")
    fp = model.as_array()
    flat = np.ascontiguousarray(v.reshape(-1, model.n_joints))
    h = np.empty_like(flat)
    dh = np.empty_like(flat)
    for i in range(flat.shape[0]):
        h[i], dh[i] = friction_torque_and_derivative(flat[i], model.kernel, fp)
    return h.reshape(v.shape), dh.reshape(v.shape)


def _ts_joint_friction_py(v, fp, j):
    """The Takagi-Sugeno row ``fp[j]``: ``h`` and ``dh/dv`` (module docstring).

    The firing strengths are computed relative to the largest one (a softmax of the
    log-memberships), so they never underflow all together far from the centres::

        dh/dv = sum_r phi_r (b_r + g_r t') + sum_r phi_r l_r' (y_r - h),
        l_r' = -(v - c_r) / sigma_r^2
    """
    n_rules = int(-fp[j, 6] + 0.5)
    eps = fp[j, 7]
    t = np.tanh(v / eps)
    dt = (1.0 - t * t) / eps
    m = -np.inf
    for r in range(n_rules):
        b = 9 + 5 * r
        z = (v - fp[j, b]) / fp[j, b + 1]
        lr = -0.5 * z * z
        if lr > m:
            m = lr
    s0 = 0.0
    sy = 0.0
    sdy = 0.0
    sdl = 0.0
    sydl = 0.0
    for r in range(n_rules):
        b = 9 + 5 * r
        sig = fp[j, b + 1]
        z = (v - fp[j, b]) / sig
        w = np.exp(-0.5 * z * z - m)
        dl = -z / sig
        y = fp[j, b + 2] + fp[j, b + 3] * v + fp[j, b + 4] * t
        dy = fp[j, b + 3] + fp[j, b + 4] * dt
        s0 += w
        sy += w * y
        sdy += w * dy
        sdl += w * dl
        sydl += w * y * dl
    h = sy / s0
    return h, (sdy + sydl - h * sdl) / s0


#: Friction ``h`` and ``dh/dv`` of joint ``j`` for the Takagi-Sugeno row ``fp[j]`` (the
#: kernel of :class:`TakagiSugenoFriction`).
ts_joint_friction = njit(cache=True, no_cfunc_wrapper=True)(_ts_joint_friction_py)


@njit(cache=True, no_cfunc_wrapper=True)
def linear_joint_friction(v, fp, j):
    """Friction ``h`` and ``dh/dv`` of joint ``j`` at velocity ``v`` for the linear model of
    row ``fp[j]`` (eq. 17-18, exact or smooth switch); NaN for a Takagi-Sugeno row."""
    vs = fp[j, 6]
    if vs < 0.0:  # a Takagi-Sugeno row: fail loudly (module docstring)
        return np.nan, np.nan
    delta = fp[j, 7]
    r = abs(v / vs)
    if delta == 2.0:  # the Gaussian form of eq. (17), without pow()
        s = np.exp(-r * r)
        ds = -2.0 * v / (vs * vs) * s
    else:
        s = np.exp(-(r**delta))
        # d s / dv = -delta r^(delta-1) sign(v) / vs * s  (0 at v = 0 for delta > 1)
        ds = -delta * r ** (delta - 1.0) * np.sign(v) / vs * s if r > 0.0 else 0.0
    eps = fp[j, 8]
    if eps > 0.0:
        # smooth form: h = t C + v V with t = tanh(v/eps), the Coulomb + Stribeck magnitude
        # C and the viscous slope V blended between the two regimes by mu = (1 + t) / 2;
        # h(0) = 0 and h always has the sign of v, for asymmetric levels too
        t = np.tanh(v / eps)
        dt = (1.0 - t * t) / eps
        mu = 0.5 * (1.0 + t)
        dmu = 0.5 * dt
        cp = fp[j, 3] + fp[j, 5] * s
        cn = fp[j, 0] + fp[j, 2] * s
        c = mu * cp + (1.0 - mu) * cn
        dc = dmu * (cp - cn) + (mu * fp[j, 5] + (1.0 - mu) * fp[j, 2]) * ds
        vv = mu * fp[j, 4] + (1.0 - mu) * fp[j, 1]
        dvv = dmu * (fp[j, 4] - fp[j, 1])
        return t * c + v * vv, dt * c + t * dc + vv + v * dvv
    if v >= 0.0:
        return fp[j, 3] + fp[j, 4] * v + fp[j, 5] * s, fp[j, 4] + fp[j, 5] * ds
    return -fp[j, 0] + fp[j, 1] * v - fp[j, 2] * s, fp[j, 1] - fp[j, 2] * ds


#: First column of the residual network's units in a :class:`ResidualFriction` row.
RESIDUAL_UNIT_OFFSET = 16


def _joint_vector(name: str, value, n: int, minimum: float | None = 0.0,
                  positive: bool = False, finite: bool = True) -> np.ndarray:
    out = np.array(check_numbers(f"ResidualFriction.{name}", value, minimum=minimum,
                                 exclusive_minimum=positive, finite=finite), dtype=np.float64)
    if np.any(np.isnan(out)):
        raise ValueError(f"ResidualFriction.{name} must not be NaN")
    if out.shape != (n,):
        raise ValueError(f"ResidualFriction.{name} needs one entry per joint ({n}), got "
                         f"{out.shape[0]}")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class ResidualFriction:
    """A linear friction model (eq. 17) plus a residual of another shape, per joint::

        h(v) = h_linear(v) + F_e t(v) exp(-|v| / v_e) + F_q v |v|
               + b + sum_k a_k tanh(w_k clip(v, v_lo, v_hi) + c_k)

    (``t`` the linear model's switch, see the module docstring). Two uses: a plant friction
    of another shape than eq. (17) -- an exponential Stribeck curve with its own breakaway
    velocity and quadratic drag (:meth:`shaped`; the ``unmodelled`` scenarios) -- and a
    controller's nominal friction plus a learned residual network of ``H`` tanh units
    (:meth:`nmpc_gym.models.friction_residual.FrictionResidualNet.export`). Units as the
    base's (N*m and rad/s for the arm and the crane winches, lost speed for the robot).
    """

    base: LinearFrictionParams
    """The linear part (its smoothing velocity is also the switch of the F_e term)."""
    exp_level: tuple[float, ...] | np.ndarray = ()
    """F_e: level of the exponential Stribeck term, per joint (>= 0; default 0)."""
    exp_velocity: tuple[float, ...] | np.ndarray = ()
    """v_e: its velocity scale (> 0; default 1)."""
    quadratic: tuple[float, ...] | np.ndarray = ()
    """F_q: quadratic drag coefficient [torque / velocity^2] (>= 0; default 0)."""
    weights: np.ndarray | None = None
    """w: the network's input weights, shape (n_joints, H) (None: no network, H = 0)."""
    offsets: np.ndarray | None = None
    """c: the units' offsets, shape (n_joints, H)."""
    amplitudes: np.ndarray | None = None
    """a: the units' output weights, shape (n_joints, H)."""
    bias: tuple[float, ...] | np.ndarray = ()
    """b: the network's output bias per joint (default 0)."""
    velocity_low: tuple[float, ...] | np.ndarray = ()
    """v_lo: the network sees ``max(v, v_lo)`` (default -inf: no clip)."""
    velocity_high: tuple[float, ...] | np.ndarray = ()
    """v_hi: the network sees ``min(v, v_hi)`` (> v_lo; default +inf)."""

    def __post_init__(self):
        if not isinstance(self.base, LinearFrictionParams):
            raise TypeError(f"ResidualFriction.base must be LinearFrictionParams, got "
                            f"{type(self.base).__name__}")
        n = self.base.n_joints
        for name, default, minimum, positive in (
                ("exp_level", 0.0, 0.0, False), ("exp_velocity", 1.0, 0.0, True),
                ("quadratic", 0.0, 0.0, False), ("bias", 0.0, None, False),
                ("velocity_low", -np.inf, None, False), ("velocity_high", np.inf, None, False)):
            value = getattr(self, name)
            if not isinstance(value, (np.ndarray, tuple, list)) and value is not None:
                raise TypeError(f"ResidualFriction.{name} must be a sequence of one number per "
                                f"joint ({n}), got {value!r}")
            if value is None or (not isinstance(value, np.ndarray) and len(value) == 0):
                value = (default,) * n
            finite = not name.startswith("velocity_")
            object.__setattr__(self, name, _joint_vector(name, value, n, minimum, positive,
                                                         finite))
        if np.any(self.velocity_low >= self.velocity_high):
            raise ValueError(f"ResidualFriction: velocity_low must be < velocity_high, got "
                             f"{self.velocity_low} and {self.velocity_high}")
        net = (self.weights, self.offsets, self.amplitudes)
        if all(a is None for a in net):
            net = (np.zeros((n, 0)),) * 3
        elif any(a is None for a in net):
            raise ValueError("ResidualFriction: give weights, offsets and amplitudes "
                             "together (or none of them)")
        arrays = []
        for name, a in zip(("weights", "offsets", "amplitudes"), net):
            arr = np.array(a, dtype=np.float64)
            if arr.ndim != 2 or arr.shape[0] != n:
                raise ValueError(f"ResidualFriction.{name} must have shape (n_joints={n}, H), "
                                 f"got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"ResidualFriction.{name} must be finite")
            arr.flags.writeable = False
            arrays.append(arr)
        if len({a.shape for a in arrays}) != 1:
            raise ValueError(f"ResidualFriction: weights, offsets and amplitudes need one "
                             f"shape, got {[a.shape for a in arrays]}")
        for name, arr in zip(("weights", "offsets", "amplitudes"), arrays):
            object.__setattr__(self, name, arr)

    @classmethod
    def shaped(cls, base: LinearFrictionParams, exp_level, exp_velocity, quadratic,
               size: float = 1.0) -> ResidualFriction:
        """``base`` plus the exponential Stribeck term and quadratic drag, both times
        ``size`` (>= 0; 0 gives ``base``'s torque)."""
        k = check_number("size", size, minimum=0.0, finite=True)
        return cls(base, exp_level=tuple(k * x for x in check_numbers("exp_level", exp_level)),
                   exp_velocity=exp_velocity,
                   quadratic=tuple(k * x for x in check_numbers("quadratic", quadratic)))

    @property
    def n_joints(self) -> int:
        return self.base.n_joints

    @property
    def n_hidden(self) -> int:
        """H: units of the residual network (0: none)."""
        return int(self.weights.shape[1])

    @property
    def kernel(self):
        """The compiled row evaluator of this model type, :func:`residual_joint_friction`."""
        return residual_joint_friction

    def torque(self, v) -> np.ndarray:
        """Friction torque ``h(v)`` per joint, ``v`` shape (n_joints,)."""
        return _torque(self, v)

    def evaluate(self, v) -> tuple[np.ndarray, np.ndarray]:
        """``h(v)`` and ``dh/dv`` through the compiled kernel; ``v`` shape (..., n_joints)."""
        return _evaluate(self, v)

    def as_array(self) -> np.ndarray:
        """The kernel array, shape (n_joints, 16 + 3 H) (layout in the module docstring)."""
        n, H = self.n_joints, self.n_hidden
        out = np.zeros((n, RESIDUAL_UNIT_OFFSET + 3 * H))
        out[:, :9] = self.base.as_array()
        out[:, 9] = self.exp_level
        out[:, 10] = self.exp_velocity
        out[:, 11] = self.quadratic
        out[:, 12] = H
        out[:, 13] = self.bias
        out[:, 14] = self.velocity_low
        out[:, 15] = self.velocity_high
        units = np.stack([self.weights, self.offsets, self.amplitudes], axis=-1)
        out[:, RESIDUAL_UNIT_OFFSET:] = units.reshape(n, 3 * H)
        return out

    def level_mask(self) -> np.ndarray:
        """1.0 where an entry of :meth:`as_array` scales the torque linearly (the base's
        levels, F_e, F_q, b and the units' output weights a), 0.0 elsewhere."""
        n, H = self.n_joints, self.n_hidden
        out = np.zeros((n, RESIDUAL_UNIT_OFFSET + 3 * H))
        out[:, :9] = self.base.level_mask()
        out[:, [9, 11, 13]] = 1.0
        out[:, RESIDUAL_UNIT_OFFSET + 2::3] = 1.0
        return out

    def scaled(self, factor: float) -> ResidualFriction:
        """A copy with every level (see :meth:`level_mask`) times ``factor`` (>= 0)."""
        k = check_number("factor", factor, minimum=0.0, finite=True)
        return ResidualFriction(self.base.scaled(k), k * self.exp_level, self.exp_velocity,
                                k * self.quadratic, self.weights, self.offsets,
                                k * self.amplitudes, k * self.bias, self.velocity_low,
                                self.velocity_high)

    def with_base(self, base: LinearFrictionParams) -> ResidualFriction:
        """The same residual on another linear part (e.g. a controller's smoother switch)."""
        return ResidualFriction(base, self.exp_level, self.exp_velocity, self.quadratic,
                                self.weights, self.offsets, self.amplitudes, self.bias,
                                self.velocity_low, self.velocity_high)


@njit(cache=True, no_cfunc_wrapper=True)
def residual_joint_friction(v, fp, j):
    """Friction ``h`` and ``dh/dv`` of joint ``j`` for the :class:`ResidualFriction` row
    ``fp[j]``: the linear model of columns 0..8 plus the residual (module docstring)."""
    h, dh = linear_joint_friction(v, fp, j)
    fe = fp[j, 9]
    if fe != 0.0:
        eps = fp[j, 8]
        if eps > 0.0:
            t = np.tanh(v / eps)
            dt = (1.0 - t * t) / eps
        else:
            t = np.sign(v)
            dt = 0.0
        ve = fp[j, 10]
        e = np.exp(-abs(v) / ve)
        h += fe * t * e
        # d/dv exp(-|v|/v_e) = -sign(v)/v_e e; t(0) = 0 takes the kink at v = 0 out
        dh += fe * (dt * e - t * np.sign(v) / ve * e)
    fq = fp[j, 11]
    if fq != 0.0:
        h += fq * v * abs(v)
        dh += 2.0 * fq * abs(v)
    h += fp[j, 13]
    n_units = int(fp[j, 12] + 0.5)
    if n_units > 0:
        lo = fp[j, 14]
        hi = fp[j, 15]
        inside = 1.0
        vv = v
        if v <= lo:
            vv = lo
            inside = 0.0
        elif v >= hi:
            vv = hi
            inside = 0.0
        for k in range(n_units):
            b = 16 + 3 * k
            w = fp[j, b]
            a = fp[j, b + 2]
            t = np.tanh(w * vv + fp[j, b + 1])
            h += a * t
            dh += inside * a * w * (1.0 - t * t)
    return h, dh


@njit(cache=True, no_cfunc_wrapper=True)
def friction_torque_and_derivative(v, fk, fp):
    """Friction ``h(v)`` and ``dh/dv`` per joint; ``v`` shape (n,), ``fk`` the model's
    kernel and ``fp`` its array with ``n`` rows (module docstring)."""
    n = v.shape[0]
    h = np.empty(n)
    dh = np.empty(n)
    for j in range(n):
        h[j], dh[j] = fk(v[j], fp, j)
    return h, dh


@njit(cache=True, no_cfunc_wrapper=True)
def friction_torque(v, fk, fp):
    """Friction ``h(v)`` per joint (see :func:`friction_torque_and_derivative`)."""
    return friction_torque_and_derivative(v, fk, fp)[0]


@njit(cache=True, no_cfunc_wrapper=True)
def friction_rows(V, fk, fp):
    """Friction ``h(v)`` for each row of velocities ``V`` (n, n_joints)."""
    out = np.empty_like(V)
    for i in range(V.shape[0]):
        for j in range(V.shape[1]):
            out[i, j] = fk(V[i, j], fp, j)[0]
    return out


#: The friction model types the compiled consumers take.
FRICTION_MODELS = (LinearFrictionParams, TakagiSugenoFriction, ResidualFriction)


def friction_arrays(model) -> tuple:
    """``(kernel, array)`` of a friction model for the compiled consumers (for ``None``,
    "no friction model", use :func:`no_friction`)."""
    if model is None:
        raise TypeError("friction_arrays needs a model; use no_friction(n_joints) for None")
    if not isinstance(model, FRICTION_MODELS):
        raise TypeError(
            "a friction model must be LinearFrictionParams, TakagiSugenoFriction or "
            f"ResidualFriction (or None for no friction model), got {type(model).__name__}"
        )
    return model.kernel, model.as_array()


def no_friction(n_joints: int) -> tuple:
    """``(kernel, array)`` of "no friction model" on ``n_joints`` joints (zero torque)."""
    return linear_joint_friction, LinearFrictionParams.zero(n_joints).as_array()


def check_friction_model(name: str, model, n_joints: int):
    """``model`` if it is ``None`` or a friction model of ``n_joints`` joints, else a
    ``TypeError``/``ValueError`` that says what is allowed."""
    if model is None:
        return None
    if not isinstance(model, FRICTION_MODELS):
        raise TypeError(
            f"{name} must be None (no friction model), LinearFrictionParams, "
            f"TakagiSugenoFriction or ResidualFriction, got {type(model).__name__}"
        )
    if model.n_joints != n_joints:
        raise ValueError(f"{name} must have {n_joints} joints, got {model.n_joints}")
    return model


def _torque(model, v) -> np.ndarray:
    v = np.ascontiguousarray(np.asarray(v, dtype=np.float64))
    if v.shape != (model.n_joints,):
        raise ValueError(f"velocity must have shape ({model.n_joints},), got {v.shape}")
    return friction_torque(v, model.kernel, model.as_array())


def regressor(v, params: LinearFrictionParams) -> np.ndarray:
    """The regressor xi_F(v) of eq. (18), shape (..., n_joints, 6), so that
    ``h = (regressor(v) * params.theta()).sum(-1)`` (exact switch, or the smooth one
    when ``params.smoothing_velocity > 0``)."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1:] != (params.n_joints,):
        raise ValueError(
            f"velocity must have last dimension {params.n_joints} (one per joint), got {v.shape}"
        )
    vs = np.asarray(params.stribeck_velocity)
    s = np.exp(-np.abs(v / vs) ** params.stribeck_exponent)
    eps = params.smoothing_velocity
    if eps > 0:
        t = np.tanh(v / eps)
        mu = 0.5 * (1.0 + t)
    else:
        mu = (v >= 0).astype(np.float64)
        t = 2.0 * mu - 1.0
    xi = np.stack([t, v, t * s], axis=-1)  # = xi_P for v >= 0 and xi_N for v < 0 (exact)
    return np.concatenate([(1.0 - mu)[..., None] * xi, mu[..., None] * xi], axis=-1)


def _stable():
    from nmpc_gym._numba import ignore_literals, stable_keys

    stable_keys(linear_joint_friction, ts_joint_friction, residual_joint_friction)
    # plants call them with the joint as a constant (fk(v, fp, 0)), the estimator in a
    # loop: one specialisation for all
    ignore_literals(linear_joint_friction)
    ignore_literals(ts_joint_friction)
    ignore_literals(residual_joint_friction)


_stable()

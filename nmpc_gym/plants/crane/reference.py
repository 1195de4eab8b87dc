"""Flatness-based straight-line load moves of the 2D crane (Section 3, eq. 8-10).

The crane is differentially flat with the load position ``y = (x, z)`` as flat output.
A straight-line move from ``y0`` to ``y1`` in ``T_F`` seconds is::

    y(t) = y0 + (y1 - y0) s(tau),   tau = (t - t_start) / T_F

with the degree-11 polynomial of eq. (9) whose derivatives up to order 5 vanish at both
ends. The paper prints the coefficients (10) scaled by 1/1000 (they sum to 0.001); the
correct ones are::

    s(tau) = tau^6 (462 - 1980 tau + 3465 tau^2 - 3080 tau^3 + 1386 tau^4 - 252 tau^5)

The flatness map (8) gives the rope angle, the rope lengths ``L`` and the tensions from
``y`` and ``y''``; the rope rates and accelerations follow exactly by the chain rule with
the symbolically generated first and second derivatives of (8) (the paper used splines)::

    dL  = J(w) w'                      w   = (x, z, x'', z'')
    ddL = J(w) w'' + w'^T H(w) w'      w'  = (x', z', x''', z''''),  w'' = (x'', z'', x'''', z'''')

and the feedforward torques are ``u1 = T1 rho1 - J1/rho1 ddL1``,
``u2 = T3 rho2 - J2/rho2 (ddL2 + ddL3)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from nmpc_gym.plants.crane._generated import gen_flat_jet_into
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.crane.params import ALPHA, J1, J2, K_, L_, RHO1, RHO2, G, M
from nmpc_gym.validation import check_int, check_number, check_numbers

__all__ = [
    "CRANE_WORKSPACE",
    "FLATNESS_COEFFICIENTS",
    "FLAT_COLUMNS",
    "CraneMove",
    "CraneWorkspace",
    "flatness_map",
    "flatness_polynomial",
    "rest_rope_lengths",
]

#: Coefficients a6 .. a11 of eq. (9) (corrected: the paper prints them / 1000).
FLATNESS_COEFFICIENTS = (462.0, -1980.0, 3465.0, -3080.0, 1386.0, -252.0)

#: Columns of :func:`flatness_map` and :meth:`CraneMove.evaluate`.
FLAT_COLUMNS = (
    "x", "z", "L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2", "ddL3",
    "theta", "gamma", "beta", "d", "T1", "T3", "u1", "u2", "ddz_plus_g", "L3_signed",
)
_COL = {name: i for i, name in enumerate(FLAT_COLUMNS)}


@dataclass(frozen=True)
class CraneWorkspace:
    """Box of load positions where the default crane can hold the load at rest.

    With the default :class:`~nmpc_gym.plants.crane.model.CraneParams` a load at rest is
    physical for ``k sin(alpha) < x < (k + l) sin(alpha)`` (0.0716 .. 0.2228 m; the rope
    is vertical and the pulley at the load's x) and below the pulley (z_B = 0.14 m). The
    box keeps a margin of about 3 cm to both ends: at ``x = 0.19`` m ``cos(gamma) = 0.05``
    (T1 = 0.1 T3), at ``x = 0.10`` m ``L1 = 29 mm``, and ``L3 >= 0.14`` m everywhere.
    """

    x_min: float = 0.10
    """Smallest load x [m]."""
    x_max: float = 0.19
    """Largest load x [m]."""
    z_min: float = -0.45
    """Lowest load z [m]."""
    z_max: float = 0.0
    """Highest load z [m]."""
    min_rope_length: float = 0.01
    """Shortest allowed rope L1, L2, L3 during a move [m]."""
    max_rope_length: float = 0.8
    """Longest allowed rope L1, L2, L3 during a move [m]."""

    def __post_init__(self):
        vals = (self.x_min, self.x_max, self.z_min, self.z_max,
                self.min_rope_length, self.max_rope_length)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"CraneWorkspace bounds must be finite, got {vals}")
        if not (self.x_min < self.x_max and self.z_min < self.z_max):
            raise ValueError("CraneWorkspace needs x_min < x_max and z_min < z_max")
        if not 0 < self.min_rope_length < self.max_rope_length:
            raise ValueError("CraneWorkspace needs 0 < min_rope_length < max_rope_length")

    def contains(self, x: float, z: float) -> bool:
        """Whether the load position (x, z) lies in the box (bounds included)."""
        return bool(self.x_min <= x <= self.x_max and self.z_min <= z <= self.z_max)

    def describe(self) -> str:
        return (f"x in [{self.x_min:g}, {self.x_max:g}] m, "
                f"z in [{self.z_min:g}, {self.z_max:g}] m")


#: The documented at-rest workspace of the default crane.
CRANE_WORKSPACE = CraneWorkspace()


# --------------------------------------------------------------------------------------
# The polynomial of eq. (9)
# --------------------------------------------------------------------------------------
def _poly_derivative_coeffs(order: int) -> np.ndarray:
    """Coefficients (highest power first, for np.polyval) of d^order s / d tau^order."""
    c = np.zeros(12)
    c[6:] = FLATNESS_COEFFICIENTS
    poly = np.polynomial.Polynomial(c).deriv(order) if order else np.polynomial.Polynomial(c)
    return poly.coef[::-1].copy()


_POLY = tuple(_poly_derivative_coeffs(n) for n in range(6))
#: ``_POLY[0..4]`` as rows of one array for the compiled load jet, right-aligned (leading
#: zeros leave Horner's scheme exact: ``0 * tau + 0`` is 0 on [0, 1]).
_POLY_ROWS = np.zeros((5, 12))
for _n in range(5):
    _POLY_ROWS[_n, 12 - _POLY[_n].shape[0]:] = _POLY[_n]


@njit(cache=True)
def _load_jet_rows(tau, scale, y0, dy, coef):
    """``load_jet``'s rows from the normalised times ``tau`` (finite): for each order n
    the clamped ``s^(n)(tau)`` by Horner's scheme (``np.polyval``'s order of operations),
    divided by ``scale[n] = T_F**n`` and times ``dy``; the position plus ``y0``. The
    operations of :func:`flatness_polynomial` in the same order, so the rows are the ones
    numpy computes."""
    n_t = tau.shape[0]
    jet = np.empty((n_t, 10))
    for i in range(n_t):
        ti = tau[i]
        tc = min(max(ti, 0.0), 1.0)
        for n in range(5):
            v = 0.0
            for c in range(12):
                v = v * tc + coef[n, c]
            if n == 0:
                if ti <= 0.0:
                    v = 0.0
                elif ti >= 1.0:
                    v = 1.0
            elif ti <= 0.0 or ti >= 1.0:
                v = 0.0
            v = v / scale[n]
            jet[i, 2 * n] = v * dy[0]
            jet[i, 2 * n + 1] = v * dy[1]
        jet[i, 0] += y0[0]
        jet[i, 1] += y0[1]
    return jet


def flatness_polynomial(tau, order: int = 0) -> np.ndarray:
    """``s(tau)`` of eq. (9) (corrected coefficients) or its ``order``-th derivative.

    Parameters
    ----------
    tau:
        Normalised time(s), any shape. Outside [0, 1] the move is clamped: ``s = 0``
        before, ``1`` after, all derivatives 0.
    order:
        Derivative order w.r.t. ``tau``, 0 .. 5.

    Returns
    -------
    numpy.ndarray
        float64 array of the shape of ``tau``.
    """
    order = check_int("order (s is planned up to order 5)", order, minimum=0, maximum=5)
    tau = np.asarray(tau, dtype=np.float64)
    if not np.all(np.isfinite(tau)):
        raise ValueError("tau must be finite")
    tc = np.clip(tau, 0.0, 1.0)
    out = np.polyval(_POLY[order], tc)
    if order == 0:
        out = np.where(tau <= 0.0, 0.0, np.where(tau >= 1.0, 1.0, out))
    else:
        out = np.where((tau <= 0.0) | (tau >= 1.0), 0.0, out)
    return np.asarray(out, dtype=np.float64)


# --------------------------------------------------------------------------------------
# The flatness map (8)
# --------------------------------------------------------------------------------------
@njit(cache=True)
def crane_flatness_kernel(jet, p):
    """Flatness map (8) with exact rates, one row per sample.

    ``jet`` (N, 10): ``(x, z, x', z', x'', z'', x''', z''', x'''', z'''')``; ``p`` (9,)
    packed :class:`CraneParams`. Returns (N, 21) with columns :data:`FLAT_COLUMNS`;
    ``L3_signed`` is ``(C - B) . (S_theta, -C_theta)``, equal to ``L3`` where the load hangs
    below the pulley and negative where the map put it above (not a crane configuration).
    """
    n = jet.shape[0]
    out = np.empty((n, 21))
    alpha, kk, ll = p[ALPHA], p[K_], p[L_]
    j1, j2, rho1, rho2, m, g = p[J1], p[J2], p[RHO1], p[RHO2], p[M], p[G]
    w1 = np.empty(4)
    w2 = np.empty(4)
    fj = np.empty(67)  # the jet's val (7), jac (3, 4), hess (3, 4, 4): gen_flat_jet_into
    for i in range(n):
        gen_flat_jet_into(jet[i, 0], jet[i, 1], jet[i, 4], jet[i, 5], p, fj)
        w1[0] = jet[i, 2]
        w1[1] = jet[i, 3]
        w1[2] = jet[i, 6]
        w1[3] = jet[i, 7]
        w2[0] = jet[i, 4]
        w2[1] = jet[i, 5]
        w2[2] = jet[i, 8]
        w2[3] = jet[i, 9]
        out[i, 0] = jet[i, 0]
        out[i, 1] = jet[i, 1]
        for r in range(3):
            out[i, 2 + r] = fj[r]
            dl = 0.0
            ddl = 0.0
            for a in range(4):
                dl += fj[7 + 4 * r + a] * w1[a]
                ddl += fj[7 + 4 * r + a] * w2[a]
                for c in range(4):
                    ddl += w1[a] * fj[19 + 16 * r + 4 * a + c] * w1[c]
            out[i, 5 + r] = dl
            out[i, 8 + r] = ddl
        theta = fj[3]
        gamma = fj[4]
        out[i, 11] = theta
        out[i, 12] = gamma
        out[i, 13] = fj[5]
        out[i, 14] = fj[6]
        zg = jet[i, 5] + g
        t3 = m * (zg * math.cos(theta) - jet[i, 4] * math.sin(theta))
        t1 = 2.0 * math.cos(gamma) * t3
        out[i, 15] = t1
        out[i, 16] = t3
        out[i, 17] = t1 * rho1 - j1 / rho1 * out[i, 8]
        out[i, 18] = t3 * rho2 - j2 / rho2 * (out[i, 9] + out[i, 10])
        out[i, 19] = zg
        x_b = (kk + ll) * math.sin(alpha) - fj[1] * math.sin(alpha - fj[5])
        z_b = (kk + ll) * math.cos(alpha) - fj[1] * math.cos(alpha - fj[5])
        out[i, 20] = (jet[i, 0] - x_b) * math.sin(theta) - (jet[i, 1] - z_b) * math.cos(theta)
    return out


def _params(params) -> CraneParams:
    if params is None:
        return CraneParams()
    if not isinstance(params, CraneParams):
        raise TypeError(f"params must be a CraneParams, got {type(params).__name__}")
    return params


def _xz_rows(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be array-like of (x, z) pairs, got {value!r}") from None
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (2,) or (N, 2), got {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def flatness_map(params, y, dy, ddy, d3y, d4y) -> dict[str, np.ndarray]:
    """The flatness map (8) from the load trajectory to the crane's states and torques.

    Parameters
    ----------
    params:
        :class:`~nmpc_gym.plants.crane.model.CraneParams` (``None``: the default).
    y, dy, ddy, d3y, d4y:
        Load position (x, z) [m] and its time derivatives up to order 4, each of shape
        (2,) or (N, 2).

    Returns
    -------
    dict
        One float64 array of shape (N,) per name of :data:`FLAT_COLUMNS`: the rope
        lengths ``L1, L2, L3``, rates ``dL*``, accelerations ``ddL*``, the angles
        ``theta, gamma, beta``, the distance ``d`` of eq. (8), the tensions ``T1, T3``,
        the feedforward torques ``u1, u2`` and ``ddz_plus_g``. Values are NaN where the
        map is singular; nothing is checked for physical feasibility here (see
        :class:`CraneMove`).
    """
    pr = _params(params)
    rows = [_xz_rows(n, v) for n, v in
            (("y", y), ("dy", dy), ("ddy", ddy), ("d3y", d3y), ("d4y", d4y))]
    n = max(r.shape[0] for r in rows)
    if any(r.shape[0] not in (1, n) for r in rows):
        raise ValueError(f"derivative arrays must all have the same length, got "
                         f"{[r.shape[0] for r in rows]}")
    jet = np.ascontiguousarray(np.hstack([np.broadcast_to(r, (n, 2)) for r in rows]))
    out = crane_flatness_kernel(jet, pr.as_array())
    return {name: out[:, i].copy() for i, name in enumerate(FLAT_COLUMNS)}


def rest_rope_lengths(params, x: float, z: float) -> np.ndarray:
    """Rope lengths (L1, L2, L3) [m] holding the load at rest at (x, z) (eq. 8 with zero
    acceleration). Raises ``ValueError`` where the load cannot be held at rest."""
    return CraneModel(_params(params)).rest_state([x, z])[:3]


# --------------------------------------------------------------------------------------
# Straight-line moves
# --------------------------------------------------------------------------------------
def _point(name: str, value) -> tuple[float, float]:
    x, z = check_numbers(f"{name} (a load position (x, z) in metres)", value, 2)
    return (x, z)


def _seconds(name: str, value) -> float:
    return check_number(f"{name} [s]", value)


#: Shortest ``transfer_time`` a :class:`CraneMove` accepts [s]: the load jet divides by
#: its fourth power, which underflows for much shorter times; every feasible move of the
#: crane is longer by orders of magnitude.
MIN_TRANSFER_TIME = 1e-9


class CraneMove:
    """Straight-line load move from ``start`` to ``goal`` with the polynomial of eq. (9).

    The load rests at ``start`` until ``t_start``, moves in ``transfer_time`` seconds and
    rests at ``goal`` afterwards. The constructor checks the move on a fine time grid and
    raises ``ValueError`` naming the first violated condition: start or goal outside the
    at-rest ``workspace``, the load falling faster than gravity (``ddz + g <= 0``), the
    triangle A-P-B not existing (``|L1 - L2| >= l`` or ``L1 + L2 <= l``), rope L1 pushing
    (``gamma >= pi/2``, ``T1 <= 0``), a slack rope (``T3 <= 0``) or a rope length outside
    ``[min_rope_length, max_rope_length]`` of the workspace.

    Parameters
    ----------
    params:
        Crane parameters (``None``: the default).
    start, goal:
        Load positions (x, z) [m].
    transfer_time:
        ``T_F`` [s], > 0.
    t_start:
        Time the move begins [s].
    workspace:
        The at-rest box start and goal must lie in (default :data:`CRANE_WORKSPACE`,
        made for the default parameters).
    """

    columns = ("x", "z", "L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2", "ddL3",
               "ddx", "ddz")
    """Columns of :meth:`sample`: geometry-only quantities of the plan (independent of the
    load mass and the winch inertias; torques are computed by each controller from its own
    params, :func:`nmpc_gym.plants.crane.feedforward.crane_feedforward`)."""
    tracking_columns = (0, 1)
    _sample_index = tuple(_COL[c] for c in columns[:11])
    check_points = 201
    """Minimum number of grid points the move is checked on."""
    check_spacing = 5e-3
    """Largest spacing [s] of the check grid (the move's polynomial of degree 11 varies on
    time scales of T_F / 20 >= 30 ms for feasible moves; the env also checks every
    sample while it runs)."""

    def __init__(
        self,
        params: CraneParams | None,
        start,
        goal,
        transfer_time: float,
        t_start: float = 0.0,
        *,
        workspace: CraneWorkspace = CRANE_WORKSPACE,
    ):
        self._params = _params(params)
        if not isinstance(workspace, CraneWorkspace):
            raise TypeError(f"workspace must be a CraneWorkspace, got {type(workspace).__name__}")
        self._workspace = workspace
        self._start = _point("start", start)
        self._goal = _point("goal", goal)
        self._transfer_time = _seconds("transfer_time", transfer_time)
        if not self._transfer_time >= MIN_TRANSFER_TIME:
            # the load jet divides by transfer_time**4: a shorter move underflows it
            raise ValueError(f"transfer_time must be at least {MIN_TRANSFER_TIME:g} s (any "
                             f"feasible move is far longer), got {self._transfer_time:g}")
        self._t_start = _seconds("t_start", t_start)
        self._p = self._params.as_array()
        for name, pt in (("start", self._start), ("goal", self._goal)):
            if not workspace.contains(*pt):
                raise ValueError(
                    f"crane move infeasible: {name} (x, z) = ({pt[0]:g}, {pt[1]:g}) m is "
                    f"outside the at-rest workspace ({workspace.describe()})"
                )
        self._check()

    # --------------------------------------------------------------------- properties
    params = property(lambda self: self._params, doc="The crane parameters.")
    start = property(lambda self: self._start, doc="Start load position (x, z) [m].")
    goal = property(lambda self: self._goal, doc="Goal load position (x, z) [m].")
    transfer_time = property(lambda self: self._transfer_time, doc="T_F [s].")
    t_start = property(lambda self: self._t_start, doc="Time the move begins [s].")
    workspace = property(lambda self: self._workspace, doc="The at-rest workspace.")

    @property
    def duration(self) -> float:
        """Time the load arrives at the goal, ``t_start + transfer_time`` [s]."""
        return self._t_start + self._transfer_time

    def __repr__(self) -> str:
        return (f"CraneMove(start={self._start}, goal={self._goal}, "
                f"transfer_time={self._transfer_time:g}, t_start={self._t_start:g})")

    # --------------------------------------------------------------------- evaluation
    def _times(self, t) -> np.ndarray:
        try:
            t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        except (TypeError, ValueError):
            raise TypeError(f"t must be an array of times in seconds, got {t!r}") from None
        if t.ndim != 1:
            raise ValueError(f"t must be a scalar or a 1-D array of times, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t must be finite")
        return t

    def load_jet(self, t) -> np.ndarray:
        """Load position and its derivatives up to order 4 at times ``t``, shape (N, 10):
        ``(x, z, x', z', x'', z'', x''', z''', x'''', z'''')``."""
        t = self._times(t)
        tf = self._transfer_time
        tau = (t - self._t_start) / tf
        if not np.all(np.isfinite(tau)):  # as flatness_polynomial refuses it
            raise ValueError("tau must be finite")
        y0 = np.array(self._start)
        dy = np.array(self._goal) - y0
        scale = np.array([tf**n for n in range(5)])
        return _load_jet_rows(tau, scale, y0, dy, _POLY_ROWS)

    def evaluate(self, t) -> np.ndarray:
        """Everything the flatness map gives at times ``t``: shape (N, 21), columns
        :data:`FLAT_COLUMNS`."""
        return crane_flatness_kernel(self.load_jet(t), self._p)

    def sample(self, t) -> np.ndarray:
        """Reference rows at times ``t`` (scalar or 1-D), shape (N, 13), columns
        :attr:`columns`: load position, rope lengths, rates and accelerations, load
        acceleration."""
        jet = self.load_jet(t)
        out = np.empty((jet.shape[0], len(self.columns)))
        out[:, :11] = crane_flatness_kernel(jet, self._p)[:, self._sample_index]
        out[:, 11:] = jet[:, 4:6]
        return out

    # --------------------------------------------------------------------- feasibility
    def _check(self) -> None:
        n = max(self.check_points, int(math.ceil(self._transfer_time / self.check_spacing)) + 1)
        t = self._t_start + np.linspace(0.0, self._transfer_time, n)
        table = self.evaluate(t)
        c = _COL
        l1, l2, l3 = table[:, c["L1"]], table[:, c["L2"]], table[:, c["L3"]]
        ll = self._params.l
        ws = self._workspace
        with np.errstate(invalid="ignore"):
            finite = np.all(np.isfinite(table), axis=1)
            checks = (
                (table[:, c["ddz_plus_g"]] <= 0.0,
                 "the load would have to fall faster than gravity (ddz + g <= 0)",
                 "use a longer transfer_time"),
                (~finite | ~(l1 > 0) | ~(l2 > 0) | ~(l3 > 0) | ~(l1 + l2 > ll)
                 | ~(np.abs(l1 - l2) < ll) | ~(table[:, c["L3_signed"]] > 0.0),
                 "no crane geometry holds the load there (triangle inequality "
                 "|L1 - L2| < l < L1 + L2 violated, or the load above the pulley)",
                 "use a longer transfer_time or points farther from the workspace edges"),
                (~(table[:, c["gamma"]] < 0.5 * math.pi) | ~(table[:, c["T1"]] > 0.0),
                 "rope L1 would push (T1 <= 0, gamma >= pi/2)",
                 "use a longer transfer_time or points farther from the boom tip"),
                (~(table[:, c["T3"]] > 0.0),
                 "rope L2/L3 would be slack (T3 <= 0)",
                 "use a longer transfer_time"),
                ((np.minimum(np.minimum(l1, l2), l3) < ws.min_rope_length)
                 | (np.maximum(np.maximum(l1, l2), l3) > ws.max_rope_length),
                 f"a rope length would leave [{ws.min_rope_length:g}, "
                 f"{ws.max_rope_length:g}] m",
                 "use points farther from the workspace edges"),
            )
        first = None
        for bad, what, hint in checks:
            if np.any(bad):
                i = int(np.argmax(bad))
                if first is None or i < first[0]:
                    first = (i, what, hint)
        if first is not None:
            i, what, hint = first
            raise ValueError(
                f"crane move infeasible: {what} at t={t[i]:.3f} s "
                f"(move {self._start} -> {self._goal} m in {self._transfer_time:g} s); {hint}"
            )

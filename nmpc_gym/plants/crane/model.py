"""The small 2D cable crane of Section 3 of the paper, eq. (11)-(16).

Geometry (plane (x, z), z up, origin at the boom's pivot, gravity ``-g`` along z): the
boom is a straight line at angle ``alpha`` from the vertical; point A on it at distance
``k`` from the pivot, the boom tip P at distance ``k + l``::

    A = (k sin(alpha), k cos(alpha)),   P = ((k + l) sin(alpha), (k + l) cos(alpha))

A massless pulley B hangs on rope L1 (A to B, winch 1) and on rope L2 (tip P to B), which
runs on through the pulley to the load C (length L3); winch 2 pays out L2 + L3, both
parts carry the tension T3. Triangle A-P-B has sides l, L1, L2; the cosine theorem (12)
gives its angles::

    cos(gamma) = (l^2 - L1^2 - L2^2) / (2 L1 L2),   cos(beta) = (l^2 + L2^2 - L1^2) / (2 l L2)

Force balance at the pulley makes line AB bisect the angle 2 gamma between PB and BC, so
the rope angle is ``theta = pi - (2 gamma + (alpha - beta))`` and ``T1 = 2 cos(gamma) T3``.
The load position is eq. (13) (with the erratum that the bare ``L`` is ``L3``)::

    x = k S_alpha + L1 S_(gamma + alpha - beta) + L3 S_(2 gamma + alpha - beta)
    z = k C_alpha + L1 C_(gamma + alpha - beta) + L3 C_(2 gamma + alpha - beta)

State ``x = (L1, L2, L3, dL1, dL2, dL3)`` [m, m/s], input ``u = (u1, u2)`` winch motor
torques [N*m] (a positive torque reels the rope in), output ``y = (L1, L2 + L3, dL1,
dL2 + dL3)`` (the motor encoders). The dynamics are eq. (16)::

    A(L) ddL = b(L, dL) - (0, u1, u2)

whose rows are the load's force balance across the rope (14) and the winch equations
(11), ``J1/rho1 ddL1 = T1 rho1 - u1`` and ``J2/rho2 (ddL2 + ddL3) = T3 rho2 - u2``.
``A``, ``b`` and their derivatives are generated symbolically (see
``scripts/generate_crane_model.py``); the Jacobians follow from eq. (7) of the paper::

    d ddL / dL_j  = A^-1 (db/dL_j - dA/dL_j ddL)
    d ddL / d dL  = A^-1 db/d dL
    d ddL / du    = -A^-1 (0, I)^T

The compiled kernels (``crane_*``) take plain float64 arrays: the state (6,), the input
(2,), the parameters ``p = CraneParams.as_array()`` (9,) and, for the plant, the winch
friction model's kernel and array ``fk, fp`` (:func:`nmpc_gym.models.friction.
friction_arrays`; any friction model). :class:`CraneModel` wraps them with input
validation.

The model is only physical where both ropes pull: ``L1^2 + L2^2 < l^2`` (gamma < pi/2,
T1 > 0), the triangle inequality ``|L1 - L2| < l < L1 + L2`` and ``T3 > 0``. The formulas
stay finite well outside that region, so :meth:`CraneModel.check_state` must be used to
detect it.

The parts of the model: :mod:`nmpc_gym.plants.crane.params` (:class:`CraneParams`, the
default winch friction, the torque limits), :mod:`nmpc_gym.plants.crane.kinematics` (load
position and velocity, rope angle, winch speeds, rope geometry, rest lengths and split),
:mod:`nmpc_gym.plants.crane.dynamics` (eq. (16), its Jacobians, the plant with friction and
the compiled kernels of the plant description), :mod:`nmpc_gym.plants.crane.feedforward`
(the flatness torques of a planned move) and :mod:`nmpc_gym.plants.crane.safety` (the
holding input, the constraint excess); this module holds the facade :class:`CraneModel`
and the plant description :data:`CRANE_SPEC`.
"""

from __future__ import annotations

import math

import numpy as np

from nmpc_gym.models._validation import as_vector
from nmpc_gym.plants.crane._generated import gen_kinematics
from nmpc_gym.plants.crane.dynamics import (
    CRANE_STATE_REASONS,
    CRANE_WORK,
    _crane_friction_acting,
    _crane_measure,
    _crane_observe,
    _crane_penalty,
    _crane_status,
    _crane_track,
    crane_f,
    crane_jacobians,
    crane_plant_rhs,
    crane_plant_rhs_into,
    crane_plant_rhs_jacobians_into,
    crane_plant_step,
    crane_state_code,
    crane_tensions,
)
from nmpc_gym.plants.crane.feedforward import (
    CRANE_FEEDFORWARD_COLUMNS,
    _crane_initial_input,
    _crane_initial_input_kernel,
)
from nmpc_gym.plants.crane.kinematics import (
    _crane_estimate_state,
    crane_load_position,
    crane_load_velocity,
    crane_rest_lengths,
    crane_rope_angle,
)
from nmpc_gym.plants.crane.params import CRANE_LIMITS, CraneParams, default_winch_friction
from nmpc_gym.plants.crane.safety import _crane_constraint_excess, _crane_safe_input

__all__ = ["CRANE_SPEC", "CraneModel", "CraneParams"]


def _vector(name: str, value, n: int) -> np.ndarray:
    return as_vector(name, value, n)


def _friction_array(friction) -> tuple:
    """``(kernel, array)`` of a winch friction model; ``None``: no friction model."""
    from nmpc_gym.models.friction import check_friction_model, friction_arrays, no_friction

    model = check_friction_model("friction", friction, 2)
    return no_friction(2) if model is None else friction_arrays(model)


class CraneModel:
    """The 2D crane model (eq. 16) with validation around the compiled kernels.

    Parameters
    ----------
    params:
        Crane parameters; the paper's model by default.
    """

    nx = 6
    nu = 2
    ny = 4
    state_names = ("L1", "L2", "L3", "dL1", "dL2", "dL3")
    input_names = ("u1", "u2")
    output_names = ("L1", "L2+L3", "dL1", "dL2+dL3")
    reasons = CRANE_STATE_REASONS

    def __init__(self, params: CraneParams | None = None):
        if params is None:
            params = CraneParams()
        if not isinstance(params, CraneParams):
            raise TypeError(f"params must be a CraneParams, got {type(params).__name__}")
        self.params = params
        self._p = params.as_array()

    @property
    def p(self) -> np.ndarray:
        """The packed parameters for the kernels (a copy), shape (9,)."""
        return self._p.copy()

    # dynamics ------------------------------------------------------------------------
    def f(self, x, u) -> np.ndarray:
        """``dx/dt`` of eq. (16), shape (6,)."""
        return crane_f(_vector("x", x, 6), _vector("u", u, 2), self._p)

    def jacobians(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``(df/dx (6, 6), df/du (6, 2))``."""
        return crane_jacobians(_vector("x", x, 6), _vector("u", u, 2), self._p)

    def plant_rhs(self, x, u, friction=None) -> np.ndarray:
        """``dx/dt`` with winch friction (see :func:`crane_plant_rhs`), shape (6,)."""
        return crane_plant_rhs(
            _vector("x", x, 6), _vector("u", u, 2), self._p, *_friction_array(friction)
        )

    def plant_step(
        self, x, u, dt: float, n_sub: int = 1, friction=None
    ) -> np.ndarray:
        """One zero-order-hold step of ``dt`` seconds (RK4, ``n_sub`` substeps)."""
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt}")
        if int(n_sub) != n_sub or n_sub < 1:
            raise ValueError(f"n_sub must be an integer >= 1, got {n_sub}")
        return crane_plant_step(
            _vector("x", x, 6), _vector("u", u, 2), self._p, *_friction_array(friction),
            dt, int(n_sub),
        )

    # outputs and kinematics ----------------------------------------------------------
    @staticmethod
    def output_matrix() -> np.ndarray:
        """``C`` with ``y = C x``, shape (4, 6)."""
        c = np.zeros((4, 6))
        c[0, 0] = 1.0
        c[1, 1] = c[1, 2] = 1.0
        c[2, 3] = 1.0
        c[3, 4] = c[3, 5] = 1.0
        return c

    def output(self, x) -> np.ndarray:
        """Measured output ``(L1, L2 + L3, dL1, dL2 + dL3)``, shape (4,)."""
        x = _vector("x", x, 6)
        return np.array([x[0], x[1] + x[2], x[3], x[4] + x[5]])

    def load_position(self, x) -> np.ndarray:
        """Load position (x, z) [m], shape (2,)."""
        return crane_load_position(_vector("x", x, 6), self._p)

    def load_velocity(self, x) -> np.ndarray:
        """Load velocity [m/s], shape (2,)."""
        return crane_load_velocity(_vector("x", x, 6), self._p)

    def rope_angle(self, x) -> float:
        """Rope angle theta [rad] (see :func:`crane_rope_angle`)."""
        return float(crane_rope_angle(_vector("x", x, 6), self._p))

    def tensions(self, x, u) -> np.ndarray:
        """Rope tensions (T1, T3) [N], shape (2,)."""
        return crane_tensions(_vector("x", x, 6), _vector("u", u, 2), self._p)

    # rest states -----------------------------------------------------------------------
    def rest_state(self, load_xz) -> np.ndarray:
        """State holding the load at rest at ``load_xz = (x, z)``: rope lengths of the
        flatness map (8) with zero acceleration, zero rates.

        Raises
        ------
        ValueError
            If no physical configuration holds the load there (e.g. beyond the boom tip
            or point A horizontally, or above the pulley).
        """
        xz = _vector("load_xz", load_xz, 2)
        lengths = crane_rest_lengths(xz[0], xz[1], self._p)
        x = np.zeros(6)
        x[:3] = lengths
        reason = None if np.all(np.isfinite(lengths)) else "geometry_infeasible"
        if reason is None:
            reason = self.check_state(x, self.static_input(x))
        if reason is not None:
            a, tip = self.params.point_a, self.params.point_p
            raise ValueError(
                f"the load cannot be held at rest at (x, z) = ({xz[0]:g}, {xz[1]:g}) m: "
                f"{reason}; x must lie strictly between point A (x = {a[0]:.4f} m) and the "
                f"boom tip (x = {tip[0]:.4f} m) and the load below the pulley"
            )
        return x

    def static_input(self, x) -> np.ndarray:
        """Torques ``(T1 rho1, T3 rho2)`` of the static tensions ``T3 = m g cos(theta)``,
        ``T1 = 2 cos(gamma) T3`` of the rope configuration in ``x`` (rates ignored). At a
        rest state (theta = 0, zero rates) they keep the load at rest."""
        x = _vector("x", x, 6)
        ang = gen_kinematics(x, self._p)[3]
        pr = self.params
        t3 = pr.m * pr.g * math.cos(ang[0])
        return np.array([2.0 * ang[3] * t3 * pr.rho1, t3 * pr.rho2])

    def check_state(self, x, u=None) -> str | None:
        """``None`` if ``x`` (and, when given, ``u``) is physical, else a reason from
        :data:`CRANE_STATE_REASONS` (``"rope_slack"`` is only tested when ``u`` is given)."""
        x = _vector("x", x, 6)
        if u is None:
            code = crane_state_code(x, np.zeros(2), self._p, False)
        else:
            code = crane_state_code(x, _vector("u", u, 2), self._p, True)
        return None if code == 0 else CRANE_STATE_REASONS[code - 1]


def _build_spec():
    from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety, Signal
    from nmpc_gym.plants.spec import PlantKernels, PlantSpec

    return PlantSpec(
        name="crane",
        description="small 2D cable crane, eq. (12)-(16), with winch friction",
        params_cls=CraneParams,
        states=(Signal("L1", "m", "rope A-B (winch 1)"), Signal("L2", "m", "rope P-B"),
                Signal("L3", "m", "rope B-C to the load"), Signal("dL1", "m/s", "rate of L1"),
                Signal("dL2", "m/s", "rate of L2"), Signal("dL3", "m/s", "rate of L3")),
        inputs=(Signal("u1", "N*m", "winch 1 motor torque (positive reels in)"),
                Signal("u2", "N*m", "winch 2 motor torque (positive reels in)")),
        outputs=(Signal("L1", "m", "winch 1 encoder"),
                 Signal("L2+L3", "m", "winch 2 encoder (rope it paid out)"),
                 Signal("dL1", "m/s", "winch 1 encoder rate"),
                 Signal("dL2+dL3", "m/s", "winch 2 encoder rate")),
        tracked=(Signal("x", "m", "load position, horizontal (eq. 13)"),
                 Signal("z", "m", "load position, vertical, z up (eq. 13)")),
        u_low=CRANE_LIMITS[0],
        u_high=CRANE_LIMITS[1],
        kernels=PlantKernels(
            rhs=crane_plant_rhs_into, rhs_jac=crane_plant_rhs_jacobians_into, step=crane_plant_step,
            track=_crane_track,
            measure=_crane_measure, penalty=_crane_penalty,
            friction_acting=_crane_friction_acting, status=_crane_status,
            observe=_crane_observe,
        ),
        work_size=CRANE_WORK,
        n_penalty=1,
        plant_friction=default_winch_friction,
        controller_friction=lambda: default_winch_friction(0.02),
        feedforward=Feedforward(_crane_initial_input, kernel=_crane_initial_input_kernel,
                                columns=CRANE_FEEDFORWARD_COLUMNS),
        estimation=Estimation(_crane_estimate_state,
                              guess_columns=("L1", "L2", "L3", "dL1", "dL2", "dL3")),
        # the 1:80 model's ropes are at most about 1 m long and move at cm/s: beyond 5 m or
        # 10 m/s a state is an artefact of a singular geometry (L1 -> 0), not a crane
        safety=Safety(_crane_safe_input,
                      termination_reasons=CRANE_STATE_REASONS + ("load_out_of_workspace",),
                      state_bounds=(5.0, 5.0, 5.0, 10.0, 10.0, 10.0)),
        report=ReportMetric(
            "pushing_rope_margin", "-", "(L1^2 + L2^2) / l^2 >= 0.98 (pushes at 1)",
            _crane_constraint_excess,
            penalty_limit_description="pushing-rope margin (L1^2 + L2^2) / l^2 (pushes at 1)",
        ),
        symbolic="nmpc_gym.plants.casadi_forms:crane",
    )


#: The crane's plant description (registered as ``"crane"``).
CRANE_SPEC = _build_spec()

"""``nmpc_gym/Crane-v0``: the small 2D cable crane of Section 3 moving its load along a
flatness-planned straight line."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from numba import njit

from nmpc_gym.envs._kernels import all_finite, begin_step, finish_step, unpack
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec
from nmpc_gym.models._crane_generated import gen_kinematics
from nmpc_gym.models.crane import (
    CRANE_STATE_REASONS,
    CraneModel,
    CraneParams,
    crane_load_position,
    crane_plant_rhs_into,
    crane_plant_step,
    crane_state_code,
    crane_winch_velocity,
    default_winch_friction,
)
from nmpc_gym.models.friction import friction_torque
from nmpc_gym.references.crane import CRANE_WORKSPACE, CraneMove

__all__ = ["CraneEnv"]

DEFAULT_START = (0.12, -0.35)
DEFAULT_GOAL = (0.17, -0.20)


@njit(cache=True)
def crane_env_step(x, a, z_block, z_row, k, table, static, fp):
    """One env step in one compiled call (see ``nmpc_gym.envs._kernels``).

    Termination codes index ``CraneEnv.termination_reasons``; where the new state has no
    crane geometry (code 1) the load position, and so the tracking error, is that of the
    last physical state."""
    z = z_block[z_row]
    cfg, dt, n_sub, preview, noise_std, limits, p = unpack(static, 4, 4)
    ac, u, d, ua = begin_step(a, z, k * dt, cfg)
    xn = crane_plant_step(x, ua, p, fp, dt, n_sub)
    if not all_finite(xn):
        code = 5
        xn = x.copy()
    else:
        code = crane_state_code(xn, ua, p, False)
    if code == 0:
        pos, jac, quad, ang = gen_kinematics(xn, p)
        ddl = np.empty(6)
        crane_plant_rhs_into(xn, ua, p, fp, np.empty((3, 3)), np.empty(3), ddl)
        xdd = quad[0] + jac[0, 0] * ddl[3] + jac[0, 1] * ddl[4] + jac[0, 2] * ddl[5]
        zdd = quad[1] + jac[1, 0] * ddl[3] + jac[1, 1] * ddl[4] + jac[1, 2] * ddl[5]
        t3 = -np.sin(ang[0]) * xdd + np.cos(ang[0]) * (zdd + p[8])
        load = pos
        if not math.isfinite(t3):
            code = 5
        elif not t3 > 0.0:
            code = 3
        elif not (limits[0] <= pos[0] <= limits[1] and limits[2] <= pos[1] <= limits[3]):
            code = 4
    else:
        load = crane_load_position(x, p)
    fr = friction_torque(crane_winch_velocity(xn, p), fp)
    y = np.empty(4)
    y[0] = xn[0]
    y[1] = xn[1] + xn[2]
    y[2] = xn[3]
    y[3] = xn[4] + xn[5]
    return finish_step(xn, u, d, fr, load, y, code, ac, z, k, cfg, noise_std, table, preview)


class CraneEnv(TrackingEnv):
    """2D cable crane (eq. 12-16) with winch friction, input disturbance and encoder
    noise; the load follows a flatness-planned straight-line move (eq. 8-10).

    ## Dynamics
    State ``x = (L1, L2, L3, dL1, dL2, dL3)`` [m, m/s], inputs ``u = (u1, u2)`` winch
    torques [N*m]; eq. (16) with winch friction ``u_eff = u + d + h_f(omega)``
    (:func:`~nmpc_gym.models.crane.crane_plant_rhs`), RK4 with ``substeps`` (default 2)
    steps per sample ``dt = 0.002`` s (the paper's sample time).

    ## Action
    ``Box(-1, 1, (2,), float32)`` mapped to ``u_low = (-0.025, -0.025)`` ..
    ``u_high = (0.035, 0.075)`` N*m (action 0 is near the torques that hold the load).

    ## Observation (float32)
    | index  | meaning                                                          |
    |--------|------------------------------------------------------------------|
    | 0..3   | measured L1, L2+L3 [m], dL1, dL2+dL3 [m/s] (noise std 0.1 mm,    |
    |        | 0.1 mm, 2 mm/s, 2 mm/s)                                          |
    | 4 ...  | preview: rows for steps k .. k+P-1 of (x_d, z_d, L1_d, L2_d,     |
    |        | L3_d, dL1_d, dL2_d, dL3_d, u1_ff, u2_ff)                         |
    ``u_ff`` are the frictionless flatness torques of the planned move.

    ## Reward
    ``-min(|e / 5 mm|^2 + 0.01 |a|^2, 10)`` with ``e`` the load position error; a
    termination adds ``-10 * 1500``.

    ## Disturbance and friction
    ``|d0| <= (1.0, 1.5) mN*m``, ``|d1| <= (0.2, 0.3) mN*m/s``, ``std(w) = (0.1, 0.1) mN*m``.
    Friction: :func:`~nmpc_gym.models.crane.default_winch_friction`.

    ## Episode
    The load rests at ``start`` for ``move_start = 0.1`` s, moves to ``goal`` in
    ``transfer_time = 2`` s and then holds (registered ``max_episode_steps=1500``, 3 s).
    With ``reference_randomization=True`` start and goal are drawn in the workspace
    (:data:`~nmpc_gym.references.crane.CRANE_WORKSPACE`) at least 3 cm apart; otherwise
    the move is (0.12, -0.35) -> (0.17, -0.20) m. The crane starts at rest at ``start``.
    Terminations (``info["termination"]``): ``"geometry_infeasible"``, ``"rope_pushing"``,
    ``"rope_slack"`` (see :meth:`CraneModel.check_state`; T3 with the torques acting,
    friction included), ``"load_out_of_workspace"`` (load more than
    ``workspace_margin = 0.03`` m outside the workspace) and ``"numerical_divergence"``.

    ## Arguments
    As for every nmpc_gym env (see ``ArmEnv``); ``params`` is a ``CraneParams``.

    ## Reset options
    ``state``, ``reference`` (a ``CraneMove``), ``disturbance``, and ``start``, ``goal``
    (load positions (x, z) [m]), ``transfer_time`` [s], ``move_start`` [s].

    ## Version history
    v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    dt = 0.002
    default_episode_steps = 1500
    default_substeps = 2
    u_low = np.array([-0.025, -0.025])
    u_high = np.array([0.035, 0.075])
    measurement_std = np.array([1e-4, 1e-4, 2e-3, 2e-3])
    disturbance_spec = DisturbanceSpec((1.0e-3, 1.5e-3), (2e-4, 3e-4), (1e-4, 1e-4))
    error_scale = np.array([0.005, 0.005])
    extra_reset_options = ("start", "goal", "transfer_time", "move_start")
    workspace_margin = 0.03
    default_transfer_time = 2.0
    default_move_start = 0.1
    min_move_distance = 0.03
    termination_reasons = CRANE_STATE_REASONS + ("load_out_of_workspace", "numerical_divergence")
    _step_kernel = staticmethod(crane_env_step)

    def _kernel_limits(self):
        ws, m = CRANE_WORKSPACE, self.workspace_margin
        return (ws.x_min - m, ws.x_max + m, ws.z_min - m, ws.z_max + m)

    def _make_model(self, params):
        if params is not None and not isinstance(params, CraneParams):
            raise TypeError(f"params must be a CraneParams, got {type(params).__name__}")
        return CraneModel(params)

    def _default_friction(self):
        return default_winch_friction()

    def _reference_class(self):
        return CraneMove

    def _check_extra_options(self, options):
        for key in ("start", "goal"):
            if key in options:
                p = np.asarray(options[key], dtype=np.float64)
                if p.shape != (2,) or not np.all(np.isfinite(p)):
                    raise ValueError(
                        f"reset option {key!r} must be a load position (x, z) in metres, "
                        f"got {options[key]!r}"
                    )
        for key in ("transfer_time", "move_start"):
            if key in options:
                v = options[key]
                if isinstance(v, (bool, np.bool_)) or not isinstance(
                    v, (int, float, np.integer, np.floating)
                ):
                    raise ValueError(f"reset option {key!r} must be a number of seconds, got {v!r}")
                if not np.isfinite(v) or v < 0 or (key == "transfer_time" and v <= 0):
                    raise ValueError(f"reset option {key!r} must be finite and positive, got {v}")
        if "reference" in options and any(k in options for k in self.extra_reset_options):
            raise ValueError(
                "reset option 'reference' cannot be combined with 'start', 'goal', "
                "'transfer_time' or 'move_start'"
            )

    def _random_point(self) -> np.ndarray:
        ws = CRANE_WORKSPACE
        return self.np_random.uniform([ws.x_min, ws.z_min], [ws.x_max, ws.z_max])

    def _new_reference(self, options):
        if "reference" in options:
            ref = options["reference"]
            if not isinstance(ref, CraneMove):
                raise ValueError(f"reset option 'reference' must be a CraneMove, got {ref!r}")
            return ref
        t_f = float(options.get("transfer_time", self.default_transfer_time))
        t0 = float(options.get("move_start", self.default_move_start))
        if "start" in options or "goal" in options or not self.reference_randomization:
            start = options.get("start", DEFAULT_START)
            goal = options.get("goal", DEFAULT_GOAL)
            return CraneMove(self.params, start, goal, t_f, t_start=t0)
        for _ in range(100):
            start, goal = self._random_point(), self._random_point()
            if np.linalg.norm(goal - start) < self.min_move_distance:
                continue
            try:
                return CraneMove(self.params, start, goal, t_f, t_start=t0)
            except ValueError:
                continue
        raise RuntimeError("could not draw a feasible crane move in 100 tries")

    def _initial_state(self, reference):
        return self.model.rest_state(reference.start)

    def _friction_acting(self, x, u_applied):
        return friction_torque(crane_winch_velocity(x, self._p), self._fp)

    def _tracked(self, x):
        return crane_load_position(x, self._p)

    def _termination(self, x, u_applied, row):
        reason = self.model.check_state(x, u_applied)
        if reason is not None:
            return reason
        ws, m = CRANE_WORKSPACE, self.workspace_margin
        px, pz = crane_load_position(x, self._p)
        if not (ws.x_min - m <= px <= ws.x_max + m and ws.z_min - m <= pz <= ws.z_max + m):
            return "load_out_of_workspace"
        return None

    def _draw(self):
        from nmpc_gym.envs.rendering import draw_crane

        P = self.params
        r = self._get_renderer((-0.05, 0.35, -0.55, 0.55), "Crane-v0")
        x = self.state
        a, k, l = P.alpha, P.k, P.l
        tip = np.array([(k + l) * np.sin(a), (k + l) * np.cos(a)])
        point_a = np.array([k * np.sin(a), k * np.cos(a)])
        L1, L2 = x[0], x[1]
        cb = np.clip((l * l + L2 * L2 - L1 * L1) / (2.0 * l * L2), -1.0, 1.0)
        beta = np.arccos(cb)
        pulley = tip - L2 * np.array([np.sin(a - beta), np.cos(a - beta)])
        row = self._reference_rows(self._k, 1)[0]
        if getattr(self, "_path_for", None) is not self.reference:
            t = np.linspace(0.0, self.reference.t_start + self.reference.transfer_time, 200)
            self._path, self._path_for = self.reference.sample(t)[:, :2], self.reference
        path = self._path
        return draw_crane(
            r, np.zeros(2), tip, point_a, pulley, self._tracked(x), load_ref=row[:2],
            path=path, time=self.time,
        )

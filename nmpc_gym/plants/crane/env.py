"""``nmpc_gym/Crane-v0``: the small 2D cable crane of Section 3 moving its load along a
flatness-planned straight line."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from nmpc_gym._random import uniform
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec
from nmpc_gym.plants.crane.features import crane_feature_names, crane_features
from nmpc_gym.plants.crane.model import CraneModel
from nmpc_gym.plants.crane.reference import CRANE_WORKSPACE, CraneMove
from nmpc_gym.validation import check_number, check_vector

__all__ = ["CraneEnv"]

DEFAULT_START = (0.12, -0.35)
DEFAULT_GOAL = (0.17, -0.20)

#: The workspace's box, (x, z) lower and upper corners [m], for random start and goal.
_WS_LOW = (float(CRANE_WORKSPACE.x_min), float(CRANE_WORKSPACE.z_min))
_WS_HIGH = (float(CRANE_WORKSPACE.x_max), float(CRANE_WORKSPACE.z_max))


class CraneEnv(TrackingEnv):
    """2D cable crane (eq. 12-16) with winch friction, input disturbance and encoder
    noise; the load follows a flatness-planned straight-line move (eq. 8-10).

    ## Dynamics
    State ``x = (L1, L2, L3, dL1, dL2, dL3)`` [m, m/s], inputs ``u = (u1, u2)`` winch
    torques [N*m]; eq. (16) with winch friction ``u_eff = u + d + h_f(omega)``
    (:func:`~nmpc_gym.plants.crane.dynamics.crane_plant_rhs`), RK4 with ``substeps`` (default 2)
    steps per sample ``dt = 0.002`` s (the paper's sample time).

    ## Action
    ``action="residual"``: ``a`` is added (half the input range per unit) to the nominal
    model's feedforward (``feedforward_params``); ``control_steps`` holds an action for
    that many samples (see :mod:`nmpc_gym.envs.base`). Plain (default):
    ``Box(-1, 1, (2,), float32)`` mapped to ``u_low = (-0.025, -0.025)`` ..
    ``u_high = (0.035, 0.075)`` N*m (action 0 is near the torques that hold the load).

    ## Observation (float32)
    | index  | meaning                                                          |
    |--------|------------------------------------------------------------------|
    | 0..3   | measured L1, L2+L3 [m], dL1, dL2+dL3 [m/s] (noise std 0.1 mm,    |
    |        | 0.1 mm, 2 mm/s, 2 mm/s)                                          |
    | 4 ...  | preview: rows for steps k .. k+P-1 of (x_d, z_d, L1_d, L2_d,     |
    |        | L3_d, dL1_d, dL2_d, dL3_d, ddL1_d, ddL2_d, ddL3_d, ddx_d, ddz_d) |
    | then      | features (``observation="relative"``, the default; ``feature_names``): rope-length errors to the preview, rate errors, planned accelerations, the previous action |
    The preview holds only what the planner knows from the crane's geometry: the load's
    planned position and acceleration and the planned rope lengths, rates and
    accelerations. No torques: they depend on the load mass and the winch inertias, and a
    controller computes them from its own nominal params
    (:func:`~nmpc_gym.plants.crane.feedforward.crane_feedforward`), so two plants that differ only in
    load mass, inertia or friction give the same observation preview.

    ## Reward
    Dense and bounded (``reward="dense"``, see :mod:`nmpc_gym.envs.base`):
    ``0.5 max(0, 1 - |r| / 20) + 0.5 exp(-|r|^2) - 0.01 |a|^2 / 2`` with
    ``r = e / reward_scale`` (default the error scale 5 mm), ``e = the load position error``; no
    termination penalty. ``reward="cost"``: the first release's ``-min(|s|^2 + 0.01 |a|^2,
    10)`` with ``s = e / 5 mm`` and ``-10 * 1500`` on a termination.
    ``info["cost"]`` is ``|s|^2 + 0.01 |a|^2`` either way.

    ## Disturbance and friction
    ``|d0| <= (1.0, 1.5) mN*m``, ``|d1| <= (0.2, 0.3) mN*m/s``, ``std(w) = (0.1, 0.1) mN*m``.
    Friction: :func:`~nmpc_gym.plants.crane.params.default_winch_friction`.

    ## Episode
    The load rests at ``start`` for ``move_start = 0.1`` s, moves to ``goal`` in
    ``transfer_time = 2`` s and then holds (registered ``max_episode_steps=1500``, 3 s).
    With ``reference_randomization=True`` start and goal are drawn in the workspace
    (:data:`~nmpc_gym.plants.crane.reference.CRANE_WORKSPACE`) at least 3 cm apart; otherwise
    the move is (0.12, -0.35) -> (0.17, -0.20) m. The crane starts at rest at ``start``.
    Terminations (``info["termination"]``): ``"geometry_infeasible"``, ``"rope_pushing"``,
    ``"rope_slack"`` (see :meth:`CraneModel.check_state`; T3 with the torques acting,
    friction included), ``"load_out_of_workspace"`` (load more than
    ``workspace_margin = 0.03`` m outside the workspace) and ``"numerical_divergence"``.

    ## Arguments
    As for every nmpc_gym env (see ``ArmEnv``); ``params`` is a ``CraneParams``.

    ## Reset options
    ``state``, ``reference`` (a ``CraneMove``), ``disturbance``, and ``start``, ``goal``
    (load positions (x, z) [m]), ``transfer_time`` [s] in (0, 300] and ``move_start`` [s]
    in [0, 300] (at most 100 registered episodes). An infeasible move is a ``ValueError``
    naming the options and, where a longer move helps, the shortest feasible
    ``transfer_time``.

    ## Version history
    v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    plant = "crane"
    feature_kernel = staticmethod(crane_features)
    feature_names_of = staticmethod(crane_feature_names)
    velocity_filter_tau = 0.02
    dt = 0.002
    default_episode_steps = 1500
    default_substeps = 2
    measurement_std = np.array([1e-4, 1e-4, 2e-3, 2e-3])
    disturbance_spec = DisturbanceSpec((1.0e-3, 1.5e-3), (2e-4, 3e-4), (1e-4, 1e-4))
    error_scale = np.array([0.005, 0.005])
    extra_reset_options = ("start", "goal", "transfer_time", "move_start")
    workspace_margin = 0.03
    default_transfer_time = 2.0
    default_move_start = 0.1
    min_move_distance = 0.03

    def _status_limits(self):
        ws, m = CRANE_WORKSPACE, self.workspace_margin
        return (ws.x_min - m, ws.x_max + m, ws.z_min - m, ws.z_max + m)

    def _make_model(self, params):
        return CraneModel(params)

    def _reference_class(self):
        return CraneMove

    def _check_extra_options(self, options):
        for key in ("start", "goal"):
            if key in options:
                check_vector(f"reset option {key!r} (a load position (x, z) in metres)",
                             options[key], 2)
        episode = self.default_episode_steps * self.dt
        for key in ("transfer_time", "move_start"):
            if key in options:
                # bounded by the time a registered episode lasts, times 100: a longer move
                # never reaches its goal within an episode (and costs memory to plan)
                name = f"reset option {key!r} [s]"
                low = "(0" if key == "transfer_time" else "[0"
                allowed = (f"{name} must be in {low}, {100 * episode:g}] s (at most 100 times "
                           f"the registered episode of {episode:g} s)")
                try:
                    v = check_number(name, options[key])
                except OverflowError:  # an int beyond the float range
                    digits = len(str(abs(int(options[key]))))
                    raise ValueError(f"{allowed}, got an int of {digits} digits") from None
                if not ((v > 0.0 if key == "transfer_time" else v >= 0.0)
                        and v <= 100 * episode):
                    raise ValueError(f"{allowed}, got {v:g}")
        if "reference" in options and any(k in options for k in self.extra_reset_options):
            raise ValueError(
                "reset option 'reference' cannot be combined with 'start', 'goal', "
                "'transfer_time' or 'move_start'"
            )

    def _random_point(self) -> np.ndarray:
        """A load position uniform in the workspace's box."""
        return uniform(self.np_random, _WS_LOW, _WS_HIGH)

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
            try:
                return self._move(start, goal, t_f, t0)
            except ValueError as exc:
                raise ValueError(self._infeasible_message(options, start, goal, str(exc))) from None
        why = None
        for _ in range(100):
            start, goal = self._random_point(), self._random_point()
            if np.linalg.norm(goal - start) < self.min_move_distance:
                continue
            try:
                return self._move(start, goal, t_f, t0)
            except ValueError as exc:
                why = str(exc)
                continue
        msg = self._infeasible_message(
            options, DEFAULT_START, DEFAULT_GOAL,
            f"no feasible random crane move (start and goal in the workspace, at least "
            f"{self.min_move_distance:g} m apart) in 100 tries; the last one: {why}",
            default_move=True,
        )
        # an infeasible transfer_time is the caller's option; otherwise the params are
        raise (ValueError if "transfer_time" in options else RuntimeError)(msg)

    def _move(self, start, goal, t_f: float, t0: float) -> CraneMove:
        """The move, planned quietly: a transfer time so short that its derivatives
        overflow (e.g. 1e-100 s) is an infeasible move (``ValueError``), not a warning."""
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            return CraneMove(self.params, start, goal, t_f, t_start=t0)

    def _infeasible_message(self, options, start, goal, why: str,
                            default_move: bool = False) -> str:
        """The error of a reset whose crane move is infeasible: the options that chose the
        move, the reason, and the shortest feasible transfer time of the move (or of the
        default move, for random ones) when a longer transfer time would help."""
        given = [k for k in self.extra_reset_options if k in options]
        t_f = float(options.get("transfer_time", self.default_transfer_time))
        t0 = float(options.get("move_start", self.default_move_start))
        head = (f"reset option{'s' if len(given) > 1 else ''} "
                f"{', '.join(repr(k) for k in given)}" if given else "reset")
        timing = f"transfer_time = {t_f:g} s"
        if "move_start" in options:
            timing += f", move_start = {t0:g} s"
        msg = f"{head} ({timing}): {why}"
        shortest = self._shortest_transfer_time(start, goal, t0, t_f)
        if shortest is not None:
            which = (f"the default move {tuple(start)} -> {tuple(goal)} m" if default_move
                     else "this move")
            msg += (f". The shortest feasible transfer_time for {which} is about "
                    f"{shortest:.3g} s; use transfer_time >= {shortest:.3g} s"
                    + (" (longer for moves across the workspace)" if default_move else ""))
        return msg

    def _shortest_transfer_time(self, start, goal, t0: float, t_f: float) -> float | None:
        """The shortest transfer time (2 significant digits, rounded up) above ``t_f`` at
        which the move from ``start`` to ``goal`` is feasible, or ``None`` if none up to
        the option's bound is (a longer move does not help) or the points are invalid."""
        t_max = 100 * self.default_episode_steps * self.dt

        def feasible(t: float) -> bool:
            try:
                self._move(start, goal, t, t0)
            except (TypeError, ValueError):
                return False
            return True

        if not (0.0 < t_f < t_max) or feasible(t_f):
            return None
        lo, hi = t_f, min(2.0 * t_f, t_max)
        while not feasible(hi):  # bracket: double until feasible (the move slows down)
            if hi >= t_max:
                return None
            lo, hi = hi, min(2.0 * hi, t_max)
        for _ in range(40):
            if hi - lo <= 1e-3 * hi:
                break
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
        scale = 10.0 ** (np.floor(np.log10(hi)) - 1)
        rounded = float(np.ceil(hi / scale) * scale)
        return rounded if rounded <= t_max and feasible(rounded) else hi

    def _initial_state(self, reference, row0):
        return self.model.rest_state(reference.start)

    def _draw(self):
        from nmpc_gym.plants.crane.drawing import draw_crane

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

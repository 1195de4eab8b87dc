"""The paper's controller, NMPC + EKF, as a policy with the stable-baselines3 interface.

At every sample, for each env of the batch:

1. the extended Kalman filter (:mod:`nmpc_gym.agents.estimation`) predicts with the input
   applied last and corrects with the new measurement, giving the state ``x_0`` and the
   input-disturbance estimate (``d`` and, for the crane and the robot, its rate);
2. the optimal control problem of :mod:`nmpc_gym.agents.ocp` is built from the
   observation's reference preview and the plant's initial approximation, warm-started
   with the previous solution shifted left (the free last element taken from the initial
   approximation), and solved by :func:`nmpc_gym.agents.solver.solve_ocp`;
3. the first control of the horizon is applied. The prediction model already contains the
   controller's friction model and the disturbance estimate, so the friction and
   disturbance compensation of the paper's design step 5 is part of it.

A failed or non-finite solve never reaches the plant: the shifted previous sequence is
used (or, without one, the middle of the input range) and ``last_stats[i]["status"]``
says ``"failed"``. An estimator that fails (its estimate leaving the model's domain) is
restarted from the measurement (``"estimator": "reinitialised"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from nmpc_gym.agents.baselines import EnvLayout, parse_batch
from nmpc_gym.agents.estimation import EstimatorSettings, make_estimator
from nmpc_gym.agents.ocp import NMPCSettings, settings_for
from nmpc_gym.agents.solver import (
    METHODS,
    PLANT_ARM,
    PLANT_CRANE,
    PLANT_MOBILE_ROBOT,
    STATUS_FAILED,
    STATUS_MAX_ITERATIONS,
    STATUS_NAMES,
    STATUS_TIME_BUDGET,
    solve_ocp,
)
from nmpc_gym.models.arm import ArmParams, arm_bias, default_arm_friction
from nmpc_gym.models.crane import CraneParams, default_winch_friction
from nmpc_gym.models.friction import LinearFrictionParams, friction_torque
from nmpc_gym.models.mobile_robot import MobileRobotParams, default_drive_friction
from nmpc_gym.scaling import input_to_action

__all__ = ["NMPCPolicy"]


@dataclass(frozen=True)
class _Plant:
    name: str
    code: int
    params_cls: type
    default_friction: object
    tracked: tuple[str, ...]
    state_ref: tuple[str, ...]


_PLANTS = {
    "ArmEnv": _Plant("arm", PLANT_ARM, ArmParams, default_arm_friction,
                     ("q1", "q2"), ("q1", "q2", "dq1", "dq2")),
    "CraneEnv": _Plant("crane", PLANT_CRANE, CraneParams, default_winch_friction,
                       ("x", "z"), ("L1", "L2", "L3", "dL1", "dL2", "dL3")),
    "MobileRobotEnv": _Plant("mobile_robot", PLANT_MOBILE_ROBOT, MobileRobotParams,
                             default_drive_friction, ("x", "y"), ("x", "y", "theta")),
}

#: Smoothing velocity of the controller's friction switch, in each plant's joint units.
#: Wider than the simulators' so that the Euler prediction model sees a friction law that
#: is smooth on the scale of one sample (the optimiser converges fast); for the robot wide
#: enough (> F_c + F_s) that ``v - h_f(v)`` is monotonic and never saturates.
_CONTROLLER_SMOOTHING = {"arm": 0.05, "crane": 0.02, "mobile_robot": 0.08}


class NMPCPolicy:
    """NMPC + EKF with ``predict(observation, state=None, episode_start=None,
    deterministic=True) -> (action, state)``.

    Construct with :meth:`for_env`. ``last_stats`` holds, after each call, one dict per
    env of the batch with ``status``, ``iterations``, ``cost``, ``gradient_norm``,
    ``solve_time`` [s] and ``estimator`` (the EKF update status).

    :param layout: the env's layout (see :class:`EnvLayout`).
    :param settings: the plant's :class:`NMPCSettings` (defaults per plant).
    :param params: the controller's plant params (its nominal model; default: the
        paper's values, whatever the env simulates).
    :param friction: the controller's friction model (default: the plant's documented
        friction, smoothed); ``None`` for no friction model.
    :param estimator: :class:`EstimatorSettings` for the EKF (default per plant).
    """

    def __init__(
        self,
        layout: EnvLayout,
        settings: NMPCSettings | None = None,
        params=None,
        friction: LinearFrictionParams | None | str = "default",
        estimator: EstimatorSettings | None = None,
    ):
        if layout.env_name not in _PLANTS:
            raise ValueError(
                f"NMPCPolicy controls {sorted(_PLANTS)}, not {layout.env_name}"
            )
        plant = _PLANTS[layout.env_name]
        self.layout = layout
        self.plant = plant.name
        self._code = plant.code
        self.settings = settings_for(plant.name) if settings is None else settings
        if not isinstance(self.settings, NMPCSettings):
            raise TypeError(f"settings must be NMPCSettings, got {type(self.settings).__name__}")
        self.params = plant.params_cls() if params is None else params
        if not isinstance(self.params, plant.params_cls):
            raise TypeError(
                f"params must be {plant.params_cls.__name__}, got {type(self.params).__name__}"
            )
        if isinstance(friction, str):
            if friction == "neuro-fuzzy" and plant.name == "arm":
                from nmpc_gym.models.friction import load_shipped_neuro_fuzzy_friction

                friction = load_shipped_neuro_fuzzy_friction(_CONTROLLER_SMOOTHING["arm"])
            elif friction != "default":
                raise ValueError(f"friction must be 'default', 'neuro-fuzzy' (arm only), None, "
                                 f"LinearFrictionParams or TakagiSugenoFriction, got {friction!r}")
            else:
                friction = plant.default_friction(_CONTROLLER_SMOOTHING[plant.name])
        self.friction = friction
        self.estimator_settings = estimator
        N = self.settings.horizon
        if layout.preview_shape[0] < N + 1:
            raise ValueError(
                f"horizon N={N} needs a reference preview of N + 1 = {N + 1} rows, the env "
                f"gives {layout.preview_shape[0]}: make it with preview_steps={N + 1}"
            )
        cols = layout.reference_columns
        self._ty = [cols.index(c) for c in plant.tracked]
        self._tx = [cols.index(c) for c in plant.state_ref]
        self._cols = {c: i for i, c in enumerate(cols)}
        self._p = self.params.as_array()
        use_friction = self.settings.friction_compensation and friction is not None
        self._fp = (friction if use_friction else LinearFrictionParams.zero(2)).as_array()
        # the EKF uses the same friction model as the prediction (False: none)
        self._estimator_friction = friction if use_friction else False
        self._w = self.settings.arrays()
        self._lo = layout.u_low.copy()
        self._hi = layout.u_high.copy()
        self._method = METHODS[self.settings.method]
        self._memory: dict[int, dict] = {}
        self.last_stats: list[dict] = []
        #: When true, every solved problem's data (:meth:`problem_data`) is appended to
        #: :attr:`recorded` (for solver benchmarks).
        self.record_problems = False
        self.recorded: list[dict] = []

    @classmethod
    def for_env(cls, env, **options) -> NMPCPolicy:
        """An NMPC + EKF policy for ``env`` (an env instance or id); keyword options as in
        the constructor, plus NMPC settings fields (``horizon=20``, ``method="cg"``, ...)."""
        layout = EnvLayout.from_env(env)
        plant = _PLANTS.get(layout.env_name)
        if plant is None:
            raise ValueError(f"NMPCPolicy controls {sorted(_PLANTS)}, not {layout.env_name}")
        ctor = {k: options.pop(k) for k in ("settings", "params", "friction", "estimator")
                if k in options}
        if options:
            base = ctor.get("settings") or settings_for(plant.name)
            ctor["settings"] = base.replace(**options)
        return cls(layout, **ctor)

    def reset(self) -> None:
        """Forget all envs' estimators and warm starts."""
        self._memory.clear()

    # ------------------------------------------------------------------ per env
    def _new_memory(self, y: np.ndarray, preview: np.ndarray) -> dict:
        est = make_estimator(
            self.plant, self.layout.dt, params=self.params,
            friction=self._estimator_friction, settings=self.estimator_settings,
        )
        # the crane's L2 and L3 are not measured separately: start from the planned state
        guess = preview[0, self._tx].copy() if self.plant == "crane" else None
        est.reset_from_measurement(y, x_guess=guess)
        return {"est": est, "U": None, "u": None}

    def _disturbance(self, est) -> np.ndarray:
        N, T = self.settings.horizon, self.layout.dt
        D = np.zeros((N, 2))
        if self.settings.disturbance_compensation:
            _, d, rate = est.split()
            D[:] = d
            if rate is not None and rate.size:
                D += np.arange(N)[:, None] * T * rate
        return D

    def _initial_approximation(self, x0, preview, D) -> np.ndarray:
        """u_r of the module docstring, shape (N, 2)."""
        N = self.settings.horizon
        c = self._cols
        fp = self._fp
        if self.plant == "arm":
            q, dq = x0[:2], x0[2:]
            u = arm_bias(q, np.zeros(2), self._p) + friction_torque(dq.copy(), fp)
            return np.tile(u, (N, 1)) - D
        if self.plant == "crane":
            rows = preview[:N]
            u = rows[:, [c["u1"], c["u2"]]].copy()
            omega = np.column_stack([rows[:, c["dL1"]] / self.params.rho1,
                                     (rows[:, c["dL2"]] + rows[:, c["dL3"]]) / self.params.rho2])
            for i in range(N):
                u[i] -= friction_torque(np.ascontiguousarray(omega[i]), fp)
            return u - D
        rows = preview[:N]
        u = rows[:, [c["v"], c["omega"]]].copy()
        for i in range(N):
            u[i] += friction_torque(np.ascontiguousarray(u[i]), fp)
        return u - D

    def problem_data(self, x0, U0, D, Yd, Xd, Ur) -> dict:
        """The solver's arguments for one OCP (what :func:`solve_ocp` receives), e.g. to
        re-solve recorded problems with another method or a reference solver."""
        w = self._w
        return {
            "plant": self._code, "x0": x0, "U0": U0, "D": D, "p": self._p, "fp": self._fp,
            "T": self.layout.dt, "Yd": Yd, "Xd": Xd, "Ur": Ur, "q": w["q"], "s": w["s"],
            "r": w["r"], "qN": w["qN"], "sN": w["sN"], "pen": w["pen"], "lo": self._lo,
            "hi": self._hi,
        }

    def _solve(self, x0, U0, D, Yd, Xd, Ur):
        st = self.settings
        w = self._w
        args = (self._code, self._method, x0, U0, D, self._p, self._fp, self.layout.dt,
                Yd, Xd, Ur, w["q"], w["s"], w["r"], w["qN"], w["sN"], w["pen"],
                self._lo, self._hi)
        t0 = time.perf_counter()
        if st.time_budget is None:
            U, status, iters, cost, gnorm = solve_ocp(
                *args, st.max_iterations, st.tol_grad, st.tol_cost, st.levenberg
            )
            return U, status, iters, cost, gnorm, time.perf_counter() - t0
        # numba code cannot read the clock, so the budget is kept from outside: one
        # iteration is timed, then as many as fit in the rest of the budget run in one call
        # (so CG keeps its conjugate directions), repeated while time is left
        iters = 0
        U = U0
        status, cost, gnorm = STATUS_FAILED, np.inf, np.inf
        chunk = 1
        while iters < st.max_iterations:
            args = args[:3] + (U,) + args[4:]
            t_chunk = time.perf_counter()
            U, status, k, cost, gnorm = solve_ocp(
                *args, min(chunk, st.max_iterations - iters), st.tol_grad, st.tol_cost,
                st.levenberg,
            )
            iters += k
            now = time.perf_counter()
            if status != STATUS_MAX_ITERATIONS or k == 0:  # converged, stalled or failed
                break
            left = st.time_budget - (now - t0)
            per_iteration = (now - t_chunk) / k
            if left < per_iteration:
                if iters < st.max_iterations:
                    status = STATUS_TIME_BUDGET
                break
            chunk = max(1, int(left / per_iteration))
        return U, status, iters, cost, gnorm, time.perf_counter() - t0

    def _control(self, i: int, y: np.ndarray, preview: np.ndarray, start: bool) -> tuple:
        mem = self._memory.get(i)
        if start or mem is None:
            mem = self._memory[i] = self._new_memory(y, preview)
            est_status = "initialised"
        else:
            try:
                mem["est"].predict(mem["u"])
                est_status = mem["est"].update(y).status
            except (FloatingPointError, ValueError):
                # the estimate left the model's domain: start the filter again from y
                fresh = self._new_memory(y, preview)
                mem["est"] = fresh["est"]
                est_status = "reinitialised"
        est = mem["est"]
        x0 = np.ascontiguousarray(est.x_hat, dtype=np.float64)
        N = self.settings.horizon
        D = self._disturbance(est)
        Ur = self._initial_approximation(x0, preview, D)
        shifted = None if mem["U"] is None else np.vstack([mem["U"][1:], mem["U"][-1:]])
        if mem["U"] is None:
            U0 = Ur.copy()
        else:
            U0 = np.vstack([mem["U"][1:], Ur[-1:]])
        U0 = np.clip(U0, self._lo, self._hi)
        rows = preview[: N + 1]
        Yd = np.ascontiguousarray(rows[:, self._ty])
        Xd = np.zeros((N + 1, x0.shape[0]))
        Xd[:, : len(self._tx)] = rows[:, self._tx]
        # the solver weighs u - u_r with R; the arm uses R |u|^2 as eq. (1)
        Ur_cost = np.zeros_like(Ur) if self.plant == "arm" else Ur
        if self.record_problems:
            self.recorded.append(self.problem_data(x0, U0.copy(), D, Yd, Xd, Ur_cost))
        U, status, iters, cost, gnorm, dt = self._solve(x0, U0, D, Yd, Xd, Ur_cost)
        if status == STATUS_FAILED or not np.all(np.isfinite(U)):
            # never pass a failed solve on: the shifted previous sequence, else hold the
            # middle of the input range
            if shifted is not None and np.all(np.isfinite(shifted)):
                U = shifted
            elif np.all(np.isfinite(U0)):
                U = U0
            else:
                U = np.tile(0.5 * (self._lo + self._hi), (N, 1))
            status = STATUS_FAILED
        mem["U"] = U
        mem["u"] = U[0].copy()
        stats = {
            "status": STATUS_NAMES[status],
            "iterations": int(iters),
            "cost": float(cost),
            "gradient_norm": float(gnorm),
            "solve_time": float(dt),
            "estimator": est_status,
        }
        return U[0], stats

    # ------------------------------------------------------------------ SB3 API
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions in [-1, 1] for a batch (or a single observation), and ``state``
        unchanged (the per-env memory lives in the policy).

        Pass ``episode_start`` (as ``evaluate_policy`` does) so that each env's EKF and
        warm start restart with its episodes; without it an env's memory is only
        initialised on its first call (call :meth:`reset` between episodes)."""
        obs, single, starts = parse_batch(observation, episode_start, self.layout.obs_dim)
        n = obs.shape[0]
        y, preview = self.layout.split(obs)
        actions = np.empty((n, 2), dtype=np.float32)
        stats = []
        for i in range(n):
            u, s = self._control(i, y[i], preview[i], bool(starts[i]))
            actions[i] = np.clip(input_to_action(u, self._lo, self._hi), -1.0, 1.0)
            stats.append(s)
        self.last_stats = stats
        return (actions[0] if single else actions), state

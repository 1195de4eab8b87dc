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

With an estimator that also estimates plant parameters
(:func:`~nmpc_gym.agents.estimator_settings.adaptive_settings`: the crane's load mass,
the arm's ``m2``), the prediction model and the initial approximation use the current
estimates in place of the nominal values (``last_stats[i]["theta"]``).

A failed or non-finite solve never reaches the plant: the shifted previous sequence is
used (or, without one, the initial approximation, else the plant's safe input at the
estimate, :func:`~nmpc_gym.agents.fallback.safe_fallback`) and ``last_stats[i]["status"]``
says ``"failed"``. The same holds where no problem can be set up (a crane reference
without a rope geometry has no flatness torques, an overflow in the set-up): no solve,
the shifted previous sequence or the safe input. ``last_stats[i]["fallback"]`` (and
:attr:`NMPCPolicy.last_fallback`) says what was applied and why (``None``: the solution).
An estimator that fails (its estimate leaving the model's domain) is restarted from the
measurement (``"estimator": "reinitialised"``).

So ``predict`` never raises on a finite observation of the right shape; a non-finite one
raises a ``ValueError`` naming its entries (:meth:`EnvLayout.parse
<nmpc_gym.agents.layout.EnvLayout.parse>`).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

from nmpc_gym._background import BackgroundCompile, background_enabled
from nmpc_gym._numba import bind, compile_notices, is_cached
from nmpc_gym.agents.augmented import FRICTION_SCALE
from nmpc_gym.agents.control_step import control_setup
from nmpc_gym.agents.estimation import EstimatorSettings, make_estimator
from nmpc_gym.agents.fallback import NUMERICAL_ERRORS, RAISE, safe_fallback
from nmpc_gym.agents.layout import EnvLayout
from nmpc_gym.agents.ocp import NMPCSettings, settings_for
from nmpc_gym.agents.records import (
    FusedStep,
    InputBounds,
    PredictionModel,
    SetupInputs,
    Tracking,
)
from nmpc_gym.agents.solver import ocp_plant, solve_ocp
from nmpc_gym.agents.status import SetupOutcome, SolverStatus
from nmpc_gym.models.friction import friction_arrays, no_friction
from nmpc_gym.plants.spec import DEFAULT, get_plant
from nmpc_gym.scaling import action_to_input, input_to_action

__all__ = ["NMPCPolicy"]


class NMPCPolicy:
    """NMPC + EKF with ``predict(observation, state=None, episode_start=None,
    deterministic=True) -> (action, state)``.

    Construct with :meth:`for_env`. ``last_stats`` holds, after each call, one dict per
    env of the batch with ``status``, ``iterations``, ``cost``, ``gradient_norm``,
    ``solve_time`` [s], ``estimator`` (the EKF update status) and ``fallback`` (``None``,
    or what was applied in place of a solution and why: see the module docstring).

    :param layout: the env's layout (see :class:`~nmpc_gym.agents.layout.EnvLayout`); the
        plant's description is looked up by ``layout.plant``.
    :param settings: the plant's :class:`NMPCSettings` (default: :func:`settings_for`).
    :param params: the controller's plant params (its nominal model; default: the spec's
        defaults -- for the paper's plants the paper's values -- whatever the env
        simulates).
    :param friction: the controller's friction model: ``DEFAULT`` (the spec's controller
        friction: the plant's documented friction with a smoother switch), ``None`` (no
        friction model), a :class:`~nmpc_gym.models.friction.LinearFrictionParams` or a
        :class:`~nmpc_gym.models.friction.TakagiSugenoFriction` (e.g. the shipped
        neuro-fuzzy model, ``load_shipped_neuro_fuzzy_friction(0.05)``).
    :param estimator: :class:`EstimatorSettings` for the EKF (default per plant).

    On a batch of ``n > 1`` envs the rows whose compiled path applies run their EKF
    steps, set-ups and solves together in one call on numba's threads
    (:mod:`nmpc_gym.agents.batched`, compiled at the first batch), with the same
    arithmetic as ``n`` single-env calls: each row's action and statistics are those of
    a policy that controls that env alone (``solve_time`` aside: a batched row reports
    the call's wall time shared among its rows). ``batched = False`` runs the rows one by
    one.
    """

    #: ``predict`` on a batch gives per row what a single-env policy gives for that env
    #: (the evaluation runs such policies' episodes together in one vector env)
    batch_equivalent = True

    def __init__(
        self,
        layout: EnvLayout,
        settings: NMPCSettings | None = None,
        params=None,
        friction=DEFAULT,
        estimator: EstimatorSettings | None = None,
    ):
        if not isinstance(layout, EnvLayout):
            raise TypeError(f"layout must be an EnvLayout, got {type(layout).__name__}")
        layout.require_plain("NMPCPolicy")
        spec = get_plant(layout.plant)
        self.layout = layout
        self.spec = spec
        self.plant = spec.name
        self.settings = settings_for(spec) if settings is None else settings
        if not isinstance(self.settings, NMPCSettings):
            raise TypeError(f"settings must be NMPCSettings, got {type(self.settings).__name__}")
        sizes = (self.settings.ny, self.settings.nx, self.settings.nu)
        if sizes != (spec.n_tracked, spec.nx, spec.nu):
            raise ValueError(
                f"settings are sized for (ny, nx, nu) = {sizes}, the {spec.name} has "
                f"{(spec.n_tracked, spec.nx, spec.nu)}: use settings_for({spec.name!r})"
            )
        self.params = spec.check_params(params)
        self.friction = spec.friction_for(friction)
        self.estimator_settings = estimator
        N = self.settings.horizon
        if layout.preview_shape[0] < N + 1:
            raise ValueError(
                f"horizon N={N} needs a reference preview of N + 1 = {N + 1} rows, the env "
                f"gives {layout.preview_shape[0]}: make it with preview_steps={N + 1}"
            )
        cols = layout.reference_columns
        missing = [c for c in spec.tracked_names if c not in cols]
        if missing:
            raise ValueError(f"the env's reference lacks the tracked outputs {missing}")
        self._ty = [cols.index(c) for c in spec.tracked_names]
        # states with a reference column are weighted against it (S); the others need S = 0
        self._sx = [i for i, n in enumerate(spec.state_names) if n in cols]
        self._tx = [cols.index(spec.state_names[i]) for i in self._sx]
        unref = [spec.state_names[i] for i in range(spec.nx) if i not in self._sx]
        weighted = [n for i, n in enumerate(spec.state_names) if n in unref and (
            self.settings.state_weight[i] or self.settings.terminal_state_weight[i])]
        if weighted:
            raise ValueError(f"state weights on {weighted}, which the reference does not give")
        self._guess = [cols.index(c) for c in spec.estimation.guess_columns]
        self._p = self.params.as_array()
        use_friction = self.settings.friction_compensation and self.friction is not None
        self._fk, self._fp = (friction_arrays(self.friction) if use_friction
                              else no_friction(spec.nu))
        # the EKF uses the same friction model as the prediction (None: none)
        self._estimator_friction = self.friction if use_friction else None
        self._plant = ocp_plant(spec)
        # the compiled per-sample set-up (control_setup), where the plant has a compiled
        # initial approximation and the reference has its columns
        self._init_kernel = spec.feedforward.kernel
        if any(c not in cols for c in spec.feedforward.columns):
            self._init_kernel = None  # the Python path says which column is missing
        self._init_idx = np.array([cols.index(c) for c in spec.feedforward.columns
                                   if c in cols], dtype=np.int64)
        # the column indices as int64 arrays: numpy's fancy indexing and the compiled
        # set-up take the same ones
        self._ty, self._sx, self._tx = (np.array(v, dtype=np.int64)
                                        for v in (self._ty, self._sx, self._tx))
        self._setup_fn = None
        #: whether samples take the compiled set-up where it applies (the Python path
        #: computes the same numbers; tests compare the two)
        self.compiled_setup = True
        self._w = self.settings.arrays()
        self._weights = self.settings.weights()
        self._options = self.settings.solver_options()
        self._lo = layout.u_low.copy()
        self._hi = layout.u_high.copy()
        input_to_action(self._lo, self._lo, self._hi)  # checks the limits
        self._bounds = InputBounds(self._lo, self._hi)
        #: the nominal prediction model (params, friction, sample time)
        self._model = PredictionModel(self._p, self._fk, self._fp, float(layout.dt))
        self._span = self._hi - self._lo
        self._lo_list, self._span_list = self._lo.tolist(), self._span.tolist()
        self._solve_fn = None
        #: the background compile of the set-up (None: not tried; False: none runs)
        self._background = None
        #: the batched kernel (:mod:`nmpc_gym.agents.batched`), made at the first batch
        self._batch = None
        self._batch_model = None  # the filter model the batched rows share
        #: whether batches of n > 1 envs run their compiled rows in one parallel call
        #: (the single-env path gives the same actions; tests compare the two)
        self.batched = True
        #: numba's threads for the batched call (None: numba's thread count, the CPU
        #: count unless ``NUMBA_NUM_THREADS`` says otherwise); 1 where the cores are busy
        #: with other work (the rows then run one after the other in the one call)
        self.batch_threads: int | None = None
        self._memory: dict[int, dict] = {}
        #: time ahead of each horizon step [s], shape (N, 1)
        self._ramp = np.arange(N, dtype=np.float64)[:, None] * layout.dt
        self.last_stats: list[dict] = []
        #: the envs (rows) of the last call that ran in the batched compiled call
        self.last_batched: tuple[int, ...] = ()
        #: When true, every solved problem's data (:meth:`problem_data`) is appended to
        #: :attr:`recorded` (for solver benchmarks).
        self.record_problems = False
        self.recorded: list[dict] = []

    def __getstate__(self) -> dict:
        """The policy for pickling (e.g. to a process pool), without its compiled entry
        points (caches: bound again on first use); the copy continues bit for bit."""
        state = self.__dict__.copy()
        state.update(_solve_fn=None, _setup_fn=None, _batch=None, _batch_model=None,
                     _background=None)
        return state

    def __setstate__(self, state: dict) -> None:
        """Restore a pickled policy (one pickled before batches existed gets their
        defaults)."""
        self.__dict__.update({"_batch": None, "_batch_model": None, "batched": True,
                              "batch_threads": None, "last_batched": ()})
        self.__dict__.update(state)

    @classmethod
    def for_env(cls, env, **options) -> NMPCPolicy:
        """An NMPC + EKF policy for the env instance ``env``; keyword options as in the
        constructor, plus NMPC settings fields (``horizon=20``, ``method="cg"``, ...).

        ``env`` is a single env, wrapped or not, or a vector env (stable-baselines3
        ``VecEnv``, Gymnasium ``VectorEnv``, :class:`~nmpc_gym.envs.vector.TrackingVectorEnv`);
        a wrapper that changes observations or actions is refused with a ``ValueError``
        (see :meth:`EnvLayout.from_env <nmpc_gym.agents.layout.EnvLayout.from_env>`)."""
        layout = EnvLayout.from_env(env)
        ctor = {k: options.pop(k) for k in ("settings", "params", "friction", "estimator")
                if k in options}
        if options:
            base = ctor.get("settings") or settings_for(layout.plant)
            ctor["settings"] = base.replace(**options)
        return cls(layout, **ctor)

    def reset(self) -> None:
        """Forget all envs' estimators and warm starts."""
        self._memory.clear()

    @property
    def last_fallback(self) -> list[str | None]:
        """``last_stats[i]["fallback"]`` of each env of the last call (the attribute every
        shipped policy has, see :mod:`nmpc_gym.agents.fallback`)."""
        return [s["fallback"] for s in self.last_stats]

    def estimator(self, i: int = 0):
        """The EKF of env ``i`` of the batch (a
        :class:`~nmpc_gym.agents.estimation.PlantEstimator`; its ``x_hat``, ``d_hat``,
        ``theta_hat``, ``R``), or None before its first call."""
        mem = self._memory.get(i)
        return None if mem is None else mem["est"]

    def planned_inputs(self, i: int = 0) -> np.ndarray | None:
        """The input sequence env ``i``'s last call decided, in the plant's units, shape
        ``(N, nu)``: row 0 is the input it returned, row k the input it plans for k samples
        later (the solver's prediction, or the fallback plan where the solve failed). A
        copy; None before env ``i``'s first call. A real-time plant applies rows 1, 2, ...
        when the next command is late (:mod:`nmpc_gym.realtime`)."""
        mem = self._memory.get(_row(i))
        return None if mem is None or mem["U"] is None else np.array(mem["U"], dtype=np.float64)

    def planned_actions(self, i: int = 0) -> np.ndarray | None:
        """:meth:`planned_inputs` scaled to actions in [-1, 1] (float32, shape ``(N, nu)``)
        the way :meth:`predict` scales row 0; None before env ``i``'s first call."""
        U = self.planned_inputs(i)
        if U is None:
            return None
        return np.clip(input_to_action(U, self._lo, self._hi), -1.0, 1.0).astype(np.float32)

    def _per_input(self, what: str, value, unit: str) -> np.ndarray:
        """``value`` as ``nu`` finite float64 numbers, else a ValueError naming ``what``."""
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (self.spec.nu,) or not np.isfinite(arr).all():
            raise ValueError(f"{what} must be {self.spec.nu} finite numbers {unit}, got "
                             f"{value!r}")
        return arr

    def set_applied_input(self, u, i: int = 0) -> None:
        """Tell env ``i``'s EKF the input really applied since its last call (plant units,
        shape ``(nu,)``): its next prediction step uses ``u`` instead of the input this
        policy returned. For anything that changes the NMPC's action before the plant
        gets it (a residual policy on top, a late real-time command, a saturation): without
        it the EKF's disturbance estimate absorbs the change and the NMPC cancels it.
        ``u`` is clipped to the input limits (the plant applies no more). Call it after
        :meth:`predict` and before the next one; it does not change the warm start (the
        plan)."""
        i = _row(i)
        mem = self._memory.get(i)
        if mem is None or mem["u"] is None:
            raise ValueError(f"env {i} has no last input to replace: call predict() "
                             f"first")
        u = self._per_input("the applied input", u, "(plant units)")
        mem["u"] = np.minimum(np.maximum(u, self._lo), self._hi)

    def set_applied_action(self, action, i: int = 0) -> None:
        """:meth:`set_applied_input` for an action in [-1, 1] (scaled with the shared
        :func:`~nmpc_gym.scaling.action_to_input`; clipped to [-1, 1] first)."""
        a = self._per_input("the applied action", action, "in [-1, 1]")
        self.set_applied_input(action_to_input(np.clip(a, -1.0, 1.0), self._lo, self._hi), i)

    def set_known_disturbance(self, r, i: int = 0) -> None:
        """A known input disturbance ``r`` of env ``i`` (plant units, shape ``(nu,)``),
        added to the EKF's disturbance estimate over the whole horizon in the next solves:
        the NMPC plans with ``D = d_hat + r`` (``d_hat`` with its rate where the EKF has
        one) and keeps its input limits. The EKF is not told: it keeps estimating ``d``
        from the input applied (``r`` is a correction of the prediction model, not an
        input: an EKF that predicted with ``u + r`` would converge to ``d - r`` and cancel
        it). Where the limits are not active the plan moves by about ``-r``.

        Call it after :meth:`predict`; it holds until it is set again and ends with env
        ``i``'s episode (its memory is restarted at an episode start and by
        :meth:`reset`). ``None`` or zeros clear it (the solves are then bit for bit those
        without it)."""
        i = _row(i)
        mem = self._memory.get(i)
        if mem is None:
            raise ValueError(f"env {i} has no memory to hold a known disturbance: call "
                             f"predict() first")
        if r is None:
            mem["r"] = None
            return
        r = self._per_input("the known disturbance", r, "(plant units)")
        mem["r"] = r.copy() if np.any(r != 0.0) else None

    def known_disturbance(self, i: int = 0) -> np.ndarray | None:
        """The known input disturbance env ``i``'s next solve adds (a copy; None: none)."""
        mem = self._memory.get(int(i))
        r = None if mem is None else mem.get("r")
        return None if r is None else r.copy()

    def _with_known(self, r: np.ndarray, setup: tuple, U_prev) -> tuple:
        """The set-up ``(x0, D, Ur, U0, Yd, Xd, Ur_cost)`` with the known disturbance
        ``r`` added to ``D`` and what depends on it recomputed as the set-up computes it:
        the initial approximation ``Ur`` (minus the disturbance), the warm start's rows
        taken from it (all without a previous solution, the last one with it; clipped)
        and ``Ur_cost``."""
        x0, D, Ur, U0, Yd, Xd, Ur_cost = setup
        D = D + r
        Ur = Ur - r
        U0 = np.array(U0, dtype=np.float64)
        rows = slice(None) if U_prev is None else slice(-1, None)
        U0[rows] = np.minimum(np.maximum(Ur[rows], self._lo), self._hi)
        Ur_cost = (np.ascontiguousarray(Ur) if self.spec.feedforward.weight_on_deviation
                   else np.zeros_like(Ur))
        return x0, D, Ur, U0, Yd, Xd, Ur_cost

    # ------------------------------------------------------------------ per env
    def _start_estimator(self, y: np.ndarray, preview: np.ndarray, status: str):
        """A new EKF started from the measurement ``y`` (unmeasured states such as the
        crane's L2, L3 from the planned state); where ``y`` admits no state of the model
        (e.g. a stuck sensor) from the reference's planned state instead. Returns
        ``(estimator, status)`` (status ``"restarted_from_reference"`` in that case)."""
        est = make_estimator(
            self.spec, self.layout.dt, params=self.params,
            friction=self._estimator_friction, settings=self.estimator_settings,
        )
        guess = preview[0, self._guess].copy() if self._guess else None
        try:
            with np.errstate(**RAISE):
                est.reset_from_measurement(y, x_guess=guess)
            if np.all(np.isfinite(est.x)):
                return est, status
        except (ValueError, *NUMERICAL_ERRORS):
            pass
        z0 = np.zeros(est.dim_x)
        z0[self._sx] = preview[0, self._tx]
        z0[est.model.nx + est.model.nd:] = est.model.nominal_theta()
        est.reset(z0, est.P0)
        return est, "restarted_from_reference"

    def _disturbance(self, est) -> np.ndarray:
        """``D`` over the horizon: the estimate ``d`` plus its rate times the time ahead
        (zero without disturbance compensation)."""
        if not self.settings.disturbance_compensation:
            return np.zeros((self.settings.horizon, self.spec.nu))
        _, d, rate = est.split()
        return d + self._ramp * rate

    def _model_params(self, est):
        """``(params, packed params, friction array)`` of the prediction model: the
        controller's own, with the EKF's estimates of ``estimated_params`` (and of the
        friction scale) in place where it estimates any."""
        model = est.model
        if not model.n_params:
            return self.params, self._p, self._fp
        theta = est.theta_hat
        params = replace(self.params, **{n: float(v) for n, v in
                                         zip(model.estimated_params, theta)
                                         if n != FRICTION_SCALE})
        fp = self._fp
        if FRICTION_SCALE in model.estimated_params and self._estimator_friction is not None:
            fp = np.ascontiguousarray(est.friction_hat)
        return params, np.ascontiguousarray(est.params_hat), fp

    def _initial_approximation(self, x0, preview, D, params=None, fp=None) -> np.ndarray:
        """u_r of the module docstring, shape (N, nu): the spec's initial approximation
        from the controller's own params and friction model (with any estimated ones),
        minus the disturbance."""
        N = self.settings.horizon
        params = self.params if params is None else params
        fp = self._fp if fp is None else fp
        u = self.spec.feedforward.initial_input(params, self._fk, fp, x0, preview[:N],
                                                self.layout.reference_columns)
        return np.asarray(u, dtype=np.float64) - D

    def problem_data(self, x0, U0, D, Yd, Xd, Ur, p=None, fp=None) -> dict:
        """The solver's arguments for one OCP (what :func:`solve_ocp` receives, the plant
        by name), e.g. to re-solve recorded problems with another method or a reference
        solver."""
        w = self._w
        return {
            "plant": self.spec.name, "x0": x0, "U0": U0, "D": D,
            "p": self._p if p is None else p,
            "fk": self._fk, "fp": self._fp if fp is None else fp, "T": self.layout.dt,
            "Yd": Yd, "Xd": Xd,
            "Ur": Ur, "q": w["q"], "s": w["s"], "r": w["r"], "qN": w["qN"], "sN": w["sN"],
            "pen": w["pen"], "lo": self._lo, "hi": self._hi,
        }

    def _solve(self, x0, U0, D, Yd, Xd, Ur, p=None, fp=None):
        st = self.settings
        model = self._model
        if (p is not None and p is not model.p) or (fp is not None and fp is not model.fp):
            model = model._replace(p=model.p if p is None else p,
                                   fp=model.fp if fp is None else fp)
        ref = Tracking(Yd, Xd, Ur)
        opts = self._options
        if self._solve_fn is None:  # the solver specialised to this plant, dispatch-free
            self._solve_fn = bind(solve_ocp, self._plant, x0, U0, D, model, ref,
                                  self._weights, self._bounds, opts, label=self.spec.name)
        solve = self._solve_fn
        t0 = time.perf_counter()
        if st.time_budget is None:
            U, status, iters, cost, gnorm = solve(self._plant, x0, U0, D, model, ref,
                                                  self._weights, self._bounds, opts)
            return U, status, iters, cost, gnorm, time.perf_counter() - t0
        # numba code cannot read the clock, so the budget is kept from outside: one
        # iteration is timed, then as many as fit in the rest of the budget run in one call
        # (so CG keeps its conjugate directions), repeated while time is left
        iters = 0
        U = U0
        status, cost, gnorm = SolverStatus.FAILED, np.inf, np.inf
        chunk = 1
        while iters < st.max_iterations:
            t_chunk = time.perf_counter()
            U, status, k, cost, gnorm = solve(
                self._plant, x0, U, D, model, ref, self._weights, self._bounds,
                opts._replace(max_iter=int(min(chunk, st.max_iterations - iters))))
            iters += k
            now = time.perf_counter()
            if status != SolverStatus.MAX_ITERATIONS or k == 0:  # converged, stalled, failed
                break
            left = st.time_budget - (now - t0)
            per_iteration = (now - t_chunk) / k
            if left < per_iteration:
                if iters < st.max_iterations:
                    status = SolverStatus.TIME_BUDGET
                break
            chunk = max(1, int(left / per_iteration))
        return U, status, iters, cost, gnorm, time.perf_counter() - t0

    def _compiled_setup(self, mem: dict, y: np.ndarray, preview: np.ndarray):
        """EKF step and OCP set-up in one compiled call (:func:`control_setup`):
        ``(estimator status, (x0, D, Ur, U0, Yd, Xd, Ur_cost))``, or None where it does
        not apply (no compiled initial approximation, estimated parameters, arguments of
        other types); raises what the EKF's step raises, and FloatingPointError for a
        non-finite estimate, as the Python path does."""
        est = mem["est"]
        args = self._setup_args(mem, y, preview)
        if args is None:
            return None
        fn = self._setup_fn
        if fn is None:  # specialised to the plant, without per-call dispatch
            self._await_background()
            fn = self._setup_fn = bind(control_setup, *args, label=self.spec.name)
        out = fn(*args)
        status = est.take_step(out[0], y).status
        if out[1] != SetupOutcome.READY:
            raise FloatingPointError("non-finite estimate")
        return status, out[2:]

    def _setup_args(self, mem: dict, y: np.ndarray, preview: np.ndarray) -> tuple | None:
        """The arguments of :func:`control_setup` for env memory ``mem`` (its estimator,
        last input and previous solution), or None where the compiled set-up does not
        apply (see :meth:`_compiled_setup`)."""
        est = mem["est"]
        if self._init_kernel is None or est.model.n_params:
            return None
        eargs = est.fused_args(mem["u"], y)
        if eargs is None:
            return None
        rows = preview[: self.settings.horizon + 1]
        if not (rows.flags.c_contiguous and rows.flags.writeable):
            rows = np.array(rows, dtype=np.float64)
        U_prev = mem["U"]
        has_prev = U_prev is not None
        if not has_prev:
            U_prev = self._ramp  # unused; any (N, k) float64 array keeps the types
        elif not (U_prev.flags.c_contiguous and U_prev.flags.writeable):
            U_prev = np.array(U_prev, dtype=np.float64)
        inputs = SetupInputs(rows, self._init_idx, self._ty, self._sx, self._tx, U_prev,
                             has_prev, self._ramp,
                             bool(self.spec.feedforward.weight_on_deviation),
                             bool(self.settings.disturbance_compensation))
        return (self._init_kernel, *eargs, inputs, self._model, self._bounds)

    def _start_background(self, mem: dict, y: np.ndarray, preview: np.ndarray) -> None:
        """At an episode's first sample, where the compiled set-up (:func:`control_setup`)
        of this plant is not in numba's cache yet: compile it in a second process
        (:mod:`nmpc_gym._background`) while this one compiles the solver for the first
        sample, so the two large first-use compilations run on two cores. Tried once per
        policy; the next sample's set-up waits for it (:meth:`_await_background`)."""
        self._background = False  # tried
        if self._setup_fn is not None or not background_enabled():
            return
        probe = dict(mem, u=np.zeros(self.spec.nu))  # an input of the applied input's type
        args = self._setup_args(probe, y, preview)
        if args is None:
            return
        sig = tuple(control_setup.typeof_pyval(a) for a in args)
        if is_cached(control_setup, sig) is not False:  # in the cache (or unknown): load it
            return
        label = f"{self.spec.name} control_setup"
        try:
            self._background = BackgroundCompile(
                _compile_setup_in_child, self, np.array(y, dtype=np.float64),
                np.array(preview, dtype=np.float64), label=label)
        except (TypeError, OSError):  # not picklable, no process: compile here as usual
            return
        if compile_notices():
            print(f"nmpc_gym: compiling {label} in a second process meanwhile",
                  file=sys.stderr, flush=True)

    def _await_background(self) -> None:
        """Wait for the background compile of the set-up, if one runs (its code is then
        loaded from the cache; where it failed, this process compiles it)."""
        job = getattr(self, "_background", None)
        if not job:
            return
        self._background = False
        ok = job.wait()
        if compile_notices():
            print(f"nmpc_gym: {job.label} compiled in the second process "
                  f"({job.seconds:.1f} s)" if ok else
                  f"nmpc_gym: the second process did not compile {job.label} "
                  f"({job.error}); compiling it here", file=sys.stderr, flush=True)

    def _python_setup(self, est, preview: np.ndarray, U_prev):
        """What :meth:`_compiled_setup` computes after the EKF step, in Python:
        ``(x0, D, Ur, U0, Yd, Xd, Ur_cost, p, fp)``."""
        x0 = np.ascontiguousarray(est.x_hat, dtype=np.float64)
        N = self.settings.horizon
        D = self._disturbance(est)
        params, p, fp = self._model_params(est)
        Ur = self._initial_approximation(x0, preview, D, params, fp)
        if U_prev is None:
            U0 = Ur.copy()
        else:  # the previous solution shifted by one sample, the last row from u_r
            U0 = np.empty_like(Ur)
            U0[:-1] = U_prev[1:]
            U0[-1] = Ur[-1]
        np.minimum(np.maximum(U0, self._lo, out=U0), self._hi, out=U0)  # np.clip, in place
        rows = preview[: N + 1]
        Yd = np.ascontiguousarray(rows[:, self._ty])
        Xd = np.zeros((N + 1, x0.shape[0]))
        Xd[:, self._sx] = rows[:, self._tx]
        # the solver weighs u - u_r with R; where the spec says so, R |u|^2 as eq. (1)
        Ur_cost = Ur if self.spec.feedforward.weight_on_deviation else np.zeros_like(Ur)
        U0 = np.ascontiguousarray(U0, dtype=np.float64)
        Ur_cost = np.ascontiguousarray(Ur_cost, dtype=np.float64)
        return x0, D, Ur, U0, Yd, Xd, Ur_cost, p, fp

    def _estimator_step(self, mem: dict, y: np.ndarray, preview: np.ndarray):
        """The EKF's step with the new measurement (compiled together with the OCP set-up
        where that applies): ``(estimator status, compiled set-up or None)``; a filter
        whose estimate leaves the model's domain is started again."""
        setup = None
        try:
            with np.errstate(**RAISE):
                if self.compiled_setup:
                    setup = self._compiled_setup(mem, y, preview)
                if setup is None:
                    est_status = mem["est"].step(mem["u"], y).status
                    if not np.isfinite(mem["est"].x).all():
                        raise FloatingPointError("non-finite estimate")
                else:
                    est_status, setup = setup
        except (ValueError, *NUMERICAL_ERRORS):
            # the estimate left the model's domain: start the filter again
            mem["est"], est_status = self._start_estimator(y, preview, "reinitialised")
            setup = None
        return est_status, setup

    def _fallback_plan(self, est, U_prev, U0, preview: np.ndarray) -> tuple[np.ndarray, str]:
        """What replaces a solution (see the module docstring): ``(U (N, nu), what)``."""
        shifted = None if U_prev is None else np.vstack([U_prev[1:], U_prev[-1:]])
        if shifted is not None and np.isfinite(shifted).all():
            return shifted, "previous_plan"
        if U0 is not None and np.isfinite(U0).all():
            return U0, "initial_approximation"
        planned = np.zeros(self.spec.nx)
        planned[self._sx] = preview[0, self._tx]
        u, what = safe_fallback(self.spec, self.params, (est.x_hat, planned),
                                self._lo, self._hi)
        return np.tile(u, (self.settings.horizon, 1)), what

    def _control(self, i: int, y: np.ndarray, preview: np.ndarray, start: bool) -> tuple:
        mem = self._memory.get(i)
        setup = None
        if start or mem is None:
            est, est_status = self._start_estimator(y, preview, "initialised")
            mem = self._memory[i] = {"est": est, "U": None, "u": None}
            if getattr(self, "_background", None) is None:
                self._start_background(mem, y, preview)
        else:
            est_status, setup = self._estimator_step(mem, y, preview)
        return self._finish(mem, est_status, setup, preview)

    def _finish(self, mem: dict, est_status: str, setup, preview: np.ndarray,
                solved: tuple | None = None) -> tuple:
        """The sample after the EKF step: the set-up (the compiled one ``setup``, or the
        Python one where it is None), the solve (or its result ``solved`` from the batched
        call), the fallback checks and the statistics: ``(u, stats)``."""
        est = mem["est"]
        U_prev = mem["U"]
        why = None
        U0 = None
        try:
            with np.errstate(**RAISE):
                if setup is None:
                    *setup, p, fp = self._python_setup(est, preview, U_prev)
                    check = (setup[0], setup[1], setup[2], setup[3])
                else:
                    p, fp = self._p, self._fp
                    # x0 and D come from the estimate, whose finiteness the compiled
                    # set-up has checked: the feedforward parts are left to check
                    check = (setup[2], setup[3])
                known = mem.get("r")
                if known is not None:  # set_known_disturbance: D + r and what uses D
                    setup = self._with_known(known, tuple(setup), U_prev)
                    check = (*check, setup[1], setup[2], setup[3])
                x0, D, Ur, U0, Yd, Xd, Ur_cost = setup
            if not all(np.isfinite(a).all() for a in check):
                why = "no problem: the initial approximation is not finite"
        except NUMERICAL_ERRORS as err:
            why = f"no problem: the set-up raised {type(err).__name__} ({err})"
        if why is None:
            if self.record_problems:
                self.recorded.append(self.problem_data(x0, U0.copy(), D, Yd, Xd, Ur_cost,
                                                       p, fp))
            if solved is not None:
                U, status, iters, cost, gnorm, dt = solved
            else:
                try:
                    U, status, iters, cost, gnorm, dt = self._solve(x0, U0, D, Yd, Xd,
                                                                    Ur_cost, p, fp)
                except (ZeroDivisionError, FloatingPointError):  # a singularity hit exactly
                    U, status, iters, cost, gnorm, dt = (U0, SolverStatus.FAILED, 0, np.inf,
                                                         np.inf, 0.0)
            if status == SolverStatus.FAILED or not np.isfinite(U).all():
                why = "the solve failed"
        else:
            U0 = U0 if U0 is not None and np.isfinite(U0).all() else None
            status, iters, cost, gnorm, dt = SolverStatus.FAILED, 0, np.inf, np.inf, 0.0
        fallback = None
        if why is not None:  # never pass a failed solve on
            U, what = self._fallback_plan(est, U_prev, U0, preview)
            status, fallback = SolverStatus.FAILED, f"{what}: {why}"
        mem["U"] = U
        mem["u"] = U[0].copy()
        stats = {
            "status": SolverStatus(status).label,
            "iterations": int(iters),
            "cost": float(cost),
            "gradient_norm": float(gnorm),
            "solve_time": float(dt),
            "estimator": est_status,
            "fallback": fallback,
        }
        if est.model.n_params:
            stats["theta"] = dict(zip(est.model.estimated_params, map(float, est.theta_hat)))
        return U[0], stats

    # ------------------------------------------------------------------ batches
    def _batchable(self, mem: dict) -> bool:
        """Whether env ``mem``'s next sample can run in the batched call: an estimator
        without estimated parameters whose filter model is the policy's (the same params
        and friction as every other row's: the batched call takes one), checked once per
        estimator."""
        est = mem["est"]
        if mem.get("batch_est") is est:
            return True
        if est.model.n_params:
            return False
        m, ref = est.model, self._batch_model
        if ref is None:
            self._batch_model = ref = m
        same = m is ref or (
            m._rhs_jac is ref._rhs_jac and m._rhs is ref._rhs and m._measure is ref._measure
            and m._fk is ref._fk and m.dt == ref.dt and m.n_sub == ref.n_sub
            and m.nx == ref.nx and m._order == ref._order
            and all(np.array_equal(a, b) for a, b in ((m._p, ref._p), (m._fp, ref._fp),
                                                      (m._fmask, ref._fmask),
                                                      (m._pidx, ref._pidx))))
        if same:
            mem["batch_est"] = est
        return same

    def _control_batch(self, y: np.ndarray, preview: np.ndarray, starts) -> dict | None:
        """``{env index: (u, stats)}`` of the envs of a batch whose EKF step, set-up and
        solve ran in one parallel compiled call (:mod:`nmpc_gym.agents.batched`), or None
        where fewer than two rows qualify; the other rows take :meth:`_control`."""
        if (not self.batched or not self.compiled_setup or self._init_kernel is None
                or self.settings.time_budget is not None or self.record_problems):
            return None
        N = self.settings.horizon
        picked, eargs, rows, prevs = [], [], [], []
        for i in range(y.shape[0]):
            mem = self._memory.get(i)
            if starts[i] or mem is None or mem.get("r") is not None \
                    or not self._batchable(mem):
                continue  # (a known disturbance is added by the single-env path)
            a = mem["est"].fused_args(mem["u"], y[i])
            if a is None:
                continue
            r = preview[i][: N + 1]
            if not (r.flags.c_contiguous and r.flags.writeable):
                r = np.array(r, dtype=np.float64)
            picked.append(i)
            eargs.append(a)
            rows.append(r)
            prevs.append(mem["U"])
        if len(picked) < 2:
            return None
        if self._batch is None:
            from nmpc_gym.agents.batched import BatchedControl

            self._batch = BatchedControl(self.spec.name)
        try:
            res = self._batch(self._init_kernel, eargs, rows, prevs,
                              (self._init_idx, self._ty, self._sx, self._tx), self._ramp,
                              bool(self.spec.feedforward.weight_on_deviation),
                              bool(self.settings.disturbance_compensation), self._model,
                              self._bounds, self._plant, self._weights, self._options,
                              self.batch_threads)
        except (SystemError, ZeroDivisionError, FloatingPointError):
            # a row raised on one of numba's threads (e.g. a division by zero hit exactly
            # in the solve) and the parallel region returned with the error set (numba
            # reports it as a SystemError): every row takes the single-env path, which
            # handles the error where it arises; the call changed no row's state
            return None
        out = {}
        for k, i in enumerate(picked):
            if not res.done(k):
                continue  # it raised in the compiled call: the single-env path redoes it
            out[i] = self._finish_batched(self._memory[i], res, k, y[i], preview[i])
        return out

    def _finish_batched(self, mem: dict, res, k: int, y: np.ndarray,
                        preview: np.ndarray) -> tuple:
        """Row ``k`` of the batched call ``res`` for the env whose memory is ``mem``: what
        :meth:`_estimator_step` and :meth:`_control` do after the compiled call."""
        est = mem["est"]
        setup = solved = None
        try:
            with np.errstate(**RAISE):
                est_status = est.take_step(FusedStep(*res.step(k)), y).status
                if res.outcome(k) != SetupOutcome.READY:
                    raise FloatingPointError("non-finite estimate")
            setup = res.setup(k)
            solved = res.solution(k)
        except (ValueError, *NUMERICAL_ERRORS):
            # the estimate left the model's domain: start the filter again
            mem["est"], est_status = self._start_estimator(y, preview, "reinitialised")
        return self._finish(mem, est_status, setup, preview, solved)

    # ------------------------------------------------------------------ SB3 API
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions in [-1, 1] for a batch (or a single observation), and ``state``
        unchanged (the per-env memory lives in the policy).

        Pass ``episode_start`` (as ``evaluate_policy`` does) so that each env's EKF and
        warm start restart with its episodes; without it an env's memory is only
        initialised on its first call (call :meth:`reset` between episodes).

        A finite observation of the right shape always gives a finite action in [-1, 1]
        (``last_fallback`` says where it is no solution); another shape or a non-finite
        entry raises a ``ValueError``."""
        obs, single, starts = self.layout.parse(observation, episode_start)
        n = obs.shape[0]
        y, preview = self.layout.split(obs)
        actions = np.empty((n, self.spec.nu), dtype=np.float32)
        stats = []
        lo, span = self._lo_list, self._span_list
        batch = self._control_batch(y, preview, starts) if n > 1 else None
        self.last_batched = () if batch is None else tuple(batch)
        for i in range(n):
            if batch is not None and i in batch:
                u, s = batch[i]
            else:
                u, s = self._control(i, y[i], preview[i], bool(starts[i]))
            # input_to_action(u, lo, hi) (the limits were checked once, at construction),
            # in Python floats: the same operations, a fraction of numpy's per-call cost
            row = actions[i]
            for k, uk in enumerate(u.tolist()):
                row[k] = min(max(2.0 * (uk - lo[k]) / span[k] - 1.0, -1.0), 1.0)
            stats.append(s)
        self.last_stats = stats
        return (actions[0] if single else actions), state


def _row(i) -> int:
    """The env row ``i`` of a batch as an int; TypeError for anything else."""
    if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
        raise TypeError(f"i must be an int (the env's row in the batch), got {i!r}")
    return int(i)


def _compile_setup_in_child(policy: NMPCPolicy, y: np.ndarray, preview: np.ndarray) -> None:
    """What a background compile runs (:meth:`NMPCPolicy._start_background`): starts the
    estimator of ``policy`` (a pickled copy) on the first sample ``y, preview`` and
    compiles (into numba's cache) the set-up for the arguments the next sample takes."""
    policy.reset()
    est, _ = policy._start_estimator(y, preview, "initialised")
    mem = {"est": est, "U": None, "u": np.zeros(policy.spec.nu)}
    args = policy._setup_args(mem, y, preview)
    if args is None:
        raise ValueError("the compiled set-up does not apply to this policy")
    bind(control_setup, *args, label=policy.spec.name)

"""The extended Kalman filter of a plant (:class:`PlantEstimator`, made by
:func:`make_estimator`) on its augmented-state model (:mod:`nmpc_gym.agents.augmented`,
:func:`make_augmented_model`): the state together with the input disturbance of design
step 4 of the paper and, optionally, estimated plant parameters; started from a first
measurement (:mod:`nmpc_gym.agents.initial_estimate`, :func:`initial_estimate`).

Use, once per sample (``u_k`` the input applied over the sample that just ended)::

    est = make_estimator("arm", env.dt, params=my_params, friction=my_friction)  # or a spec
    est.reset_from_measurement(y_0)
    ...
    est.predict(u_k)
    est.update(y_k1)                 # -> UpdateResult
    x_hat, d_hat, d_rate_hat = est.split()
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from nmpc_gym._numba import bind
from nmpc_gym.agents.augmented import (
    FRICTION_SCALE,
    AugmentedModel,
    _fused_step,
    make_augmented_model,
)
from nmpc_gym.agents.ekf import ExtendedKalmanFilter, UpdateResult
from nmpc_gym.agents.estimator_settings import (
    DISTURBANCE_MODELS,
    EstimatorSettings,
    _spec,
    default_settings,
)
from nmpc_gym.agents.initial_estimate import _ORDER, initial_estimate, split_estimate
from nmpc_gym.agents.records import FilterModel, FilterSettings, FilterState, FilterWork, FusedStep
from nmpc_gym.plants.spec import DEFAULT

#: ``initial_estimate``, ``split_estimate`` (:mod:`nmpc_gym.agents.initial_estimate`) and
#: ``make_augmented_model`` (:mod:`nmpc_gym.agents.augmented`) stay importable from here,
#: as the estimator settings' names do (:mod:`nmpc_gym.agents.estimator_settings`).
__all__ = [
    "DISTURBANCE_MODELS",
    "EstimatorSettings",
    "PlantEstimator",
    "default_settings",
    "initial_estimate",
    "make_augmented_model",
    "make_estimator",
    "split_estimate",
]


# --------------------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------------------
class PlantEstimator(ExtendedKalmanFilter):
    """:class:`ExtendedKalmanFilter` on an :class:`AugmentedModel`, with the plant-level
    views of the estimate. Build it with :func:`make_estimator`.

    Attributes
    ----------
    model:
        The augmented model.
    settings:
        The settings it was built with.
    """

    def __init__(
        self,
        model: AugmentedModel,
        settings: EstimatorSettings,
        z0: ArrayLike,
        P0: ArrayLike,
        Q: ArrayLike,
        R: ArrayLike,
    ):
        bounds = None
        if model.n_params:
            lo = np.full(model.nz, -np.inf)
            hi = np.full(model.nz, np.inf)
            k = model.nx + model.nd
            lo[k:] = [b[0] for b in settings.param_bounds]
            hi[k:] = [b[1] for b in settings.param_bounds]
            bounds = (lo, hi)
        super().__init__(
            model.transition, model.measurement, z0, P0, Q, R,
            gate=settings.gate_probability, max_rejections=settings.max_rejections,
            bounds=bounds, adaptive_noise=settings.adaptive_noise,
            # the EKF's bounds are relative to its initial R, the settings' to r
            noise_bounds=(min(1.0, settings.noise_bounds[0] / settings.initial_noise_scale),
                          max(1.0, settings.noise_bounds[1] / settings.initial_noise_scale)),
        )
        self.model = model
        self.settings = settings
        self._P0 = np.asarray(P0, dtype=np.float64).copy()
        # the box of the fused step (no bounds: the whole line)
        self._box = bounds if bounds is not None else (np.full(model.nz, -np.inf),
                                                       np.full(model.nz, np.inf))
        self._fused_fn = None
        self._filter_model = None  # the model's record for the fused step (built on use)
        self._filter_work = None  # its work arrays (the model's scratch, built on use)

    def __getstate__(self) -> dict:
        """The filter for pickling, without its compiled fused step (a cache: bound again
        on first use); its model pickles the same way."""
        state = self.__dict__.copy()
        state["_fused_fn"] = None
        return state

    @property
    def P0(self) -> np.ndarray:
        """The settings' initial covariance ``diag(p0^2)`` (a copy)."""
        return self._P0.copy()

    @property
    def plant(self) -> str:
        return self.model.plant

    @property
    def x_hat(self) -> np.ndarray:
        """Estimated plant state."""
        return self._x[: self.model.nx].copy()

    @property
    def d_hat(self) -> np.ndarray:
        """Estimated input disturbance (zeros for ``"none"``)."""
        return self.model.split(self._x)[1]

    @property
    def d_rate_hat(self) -> np.ndarray:
        """Estimated disturbance rate (zeros unless ``"constant_plus_linear"``)."""
        return self.model.split(self._x)[2]

    def split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_hat, d_hat, d_rate_hat)``."""
        return self.model.split(self._x)

    @property
    def theta_hat(self) -> np.ndarray:
        """Estimated parameters (``settings.estimated_params``; empty without any)."""
        return self.model.theta(self._x)

    @property
    def friction_hat(self) -> np.ndarray:
        """The friction model's array with the estimated friction scale (what the
        prediction model should use)."""
        return self.model.friction_array(self._x)

    @property
    def params_hat(self) -> np.ndarray:
        """The model's packed params with the estimated ones in place (what the
        prediction model should use)."""
        return self.model.params_array(self._x)

    def step(self, u: object, y: ArrayLike) -> UpdateResult:
        """``predict(u)`` then ``update(y)`` in one compiled call (the same kernels, the
        same numbers and statuses, the same errors; a test checks it against the two
        steps), for the controller's hot path. Arguments that are not float64 arrays of
        the right shapes take the two-step path with its checks and messages."""
        args = self.fused_args(u, y)
        if args is None:
            return super().step(u, y)
        fn = self._fused_fn
        if fn is None:  # specialised to the plant, without per-call dispatch
            fn = self._fused_fn = bind(_fused_step, *args, label=self.model.spec.name)
        return self.take_step(fn(*args), y)

    def fused_args(self, u: object, y: object) -> tuple | None:
        """The arguments of the compiled fused step (``_fused_step``: the records of the
        model, the estimate, the settings and the work arrays, and ``u``, ``y``), or None
        where ``u`` and ``y`` are not writeable float64 arrays of the right shapes (the
        bound kernel does not check types: a read-only array is another type); for
        compiled callers such as the NMPC's per-sample set-up."""
        m = self.model
        if (type(y) is not np.ndarray or y.dtype != np.float64 or y.shape != (self._m,)
                or type(u) is not np.ndarray or u.dtype != np.float64
                or u.shape != (m.nu,) or not (u.flags.writeable and y.flags.writeable)):
            return None
        lo, hi = self._box
        force = self._rejections >= self.max_rejections
        fm = getattr(self, "_filter_model", None)  # (absent in a filter pickled before)
        if fm is None or fm.p is not m._p or fm.fp is not m._fp:
            fm = self._filter_model = FilterModel(
                m._rhs_jac, m._rhs, m._measure, m._p, m._fk, m._fp, m._fmask, m.dt,
                m.n_sub, m.nx, m._order, m._pidx)
        fw = getattr(self, "_filter_work", None)  # the model's scratch, built once
        if fw is None or fw.w is not m._w:
            fw = self._filter_work = FilterWork(m._w, m._y, m._Hx, m._H)
        return (fm, FilterState(np.ascontiguousarray(self._x), self._P),
                np.ascontiguousarray(u), np.ascontiguousarray(y),
                FilterSettings(lo, hi, self._Q, self._R, self._threshold, force), fw)

    def take_step(self, step: FusedStep, y) -> UpdateResult:
        """Apply the result of the fused step (:meth:`fused_args`, a
        :class:`~nmpc_gym.agents.records.FusedStep`) for the measurement ``y``: what
        :meth:`step` does with it (the same statuses and errors)."""
        finite, code, nis, zp, Pp, zn, Pn, v, H = step
        if not finite:
            raise FloatingPointError(
                "EKF prediction is not finite (the transition diverged or was evaluated "
                "outside its domain); the previous estimate is kept"
            )
        self._x = zp
        self._P = Pp
        return self._finish_update(code, nis, zn, Pn, v, H, y)

    def reset_from_measurement(
        self, y: ArrayLike, x_guess: ArrayLike | None = None, P0: ArrayLike | None = None
    ) -> None:
        """Restart from :meth:`AugmentedModel.initial_state` of ``y`` with ``P0`` (the
        settings' initial covariance when None)."""
        z0 = self.model.initial_state(y, x_guess)
        self.reset(z0, self._P0 if P0 is None else P0)


def _diag(values: list[tuple[float, ...]]) -> np.ndarray:
    return np.diag(np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1)
                                   for v in values]) ** 2)


def make_estimator(
    plant,
    dt: float,
    params=None,
    friction=DEFAULT,
    settings: EstimatorSettings | None = None,
    z0: ArrayLike | None = None,
) -> PlantEstimator:
    """An augmented-state EKF for ``plant`` (see the module docstring).

    Parameters
    ----------
    plant:
        A registered plant name or a :class:`~nmpc_gym.plants.spec.PlantSpec`.
    dt:
        Sample time T [s] (the env's ``dt``).
    params:
        The controller's plant parameters (defaults when None).
    friction:
        The controller's friction model; ``DEFAULT``: the spec's controller friction,
        ``None``: no friction model.
    settings:
        Noise model and discretisation (:func:`default_settings` of the plant when None).
    z0:
        Initial augmented estimate (zeros when None; usually set with
        :meth:`PlantEstimator.reset_from_measurement` at the first measurement).

    Returns
    -------
    PlantEstimator
        The filter, with ``Q = T diag(q^2)``, ``R = diag((k r)^2)`` (``k`` the settings'
        ``initial_noise_scale``, 1 by default), ``P0 = diag(p0^2)``.

    Raises
    ------
    ValueError
        For an unknown plant, a bad ``dt``, or settings whose lengths do not fit the plant.
    TypeError
        For params or friction of the wrong type.
    """
    spec = _spec(plant)
    if settings is None:
        settings = default_settings(spec)
    if not isinstance(settings, EstimatorSettings):
        raise TypeError(
            f"settings must be EstimatorSettings or None, got {type(settings).__name__}"
        )
    if settings.estimated_params:
        lo_hi = list(zip(settings.estimated_params, settings.param_bounds))
        nominal = spec.check_params(params)
        for name, (lo, hi) in lo_hi:
            value = 1.0 if name == FRICTION_SCALE else getattr(nominal, name, None)
            if value is not None and not lo <= value <= hi:
                raise ValueError(
                    f"the model's {name} = {value} lies outside its estimation bounds "
                    f"{(lo, hi)} (settings.param_bounds)"
                )
    for name, n in (("q_state", spec.nx), ("p0_state", spec.nx), ("r", spec.ny),
                    ("q_disturbance", spec.nu), ("q_disturbance_rate", spec.nu),
                    ("p0_disturbance", spec.nu), ("p0_disturbance_rate", spec.nu)):
        if len(getattr(settings, name)) != n:
            raise ValueError(
                f"settings.{name} for plant {spec.name!r} needs {n} entries, "
                f"got {len(getattr(settings, name))}"
            )
    model = make_augmented_model(spec, dt, params, friction, settings)
    order = _ORDER[settings.disturbance_model]
    q = [settings.q_state, settings.q_disturbance, settings.q_disturbance_rate][: 1 + order]
    p0 = [settings.p0_state, settings.p0_disturbance, settings.p0_disturbance_rate][
        : 1 + order
    ]
    q.append(settings.q_params)
    p0.append(settings.p0_params)
    Q = model.dt * _diag(q)
    R = settings.initial_noise_scale ** 2 * _diag([settings.r])
    P0 = _diag(p0)
    if z0 is None:
        z0 = np.zeros(model.nz)
    return PlantEstimator(model, settings, z0, P0, Q, R)

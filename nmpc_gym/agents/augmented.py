"""The augmented-state model of the paper (Sections 1-4) that the extended Kalman filter
of :mod:`nmpc_gym.agents.estimation` runs on: its compiled kernels (transition with its
exact Jacobian, measurement, the fused predict + update step) and
:class:`AugmentedModel` (:func:`make_augmented_model`).

Design step 4 of the paper reduces the unknown disturbance on the plant input ("output of
the controller") and estimates it together with the state. With the plant
``dx/dt = f(x, u + d)`` (friction included, see below) and the disturbance models

- ``"constant"``: ``dd/dt = w_d`` (random walk; the paper's arm), ``z = (x, d)``;
- ``"constant_plus_linear"``: ``dd/dt = r + w_d``, ``dr/dt = w_r`` (the paper's "constant
  plus linear" disturbance of the crane and the mobile robot), ``z = (x, d, r)``;
- ``"none"``: no disturbance states (ablation), ``z = x``;

the augmented continuous-time model is ``dz/dt = f_a(z, u)`` with Jacobian::

            | A_x   B_d   0 |          A_x = df/dx (friction derivative included)
    A_a  =  |  0     0    I |          B_d = df/dd
            |  0     0    0 |

(the last block row and column only for ``"constant_plus_linear"``). It is discretised
by explicit Euler over ``n_sub`` substeps of ``h = T / n_sub``, the input held over the
sample (eq. 4 of the paper)::

    z_{j+1} = z_j + h f_a(z_j, u),        F = prod_j (I + h A_a(z_j, u))

(later substeps multiply from the left), so ``F`` is the exact Jacobian of the discrete
map. Process noise ``Q = T diag(q^2)`` from white-noise densities ``q`` (standard
deviations per square-root second), measurement noise ``R = diag(r^2)``.

The plant part ``f``, ``A_x = df/dx`` and ``B_d = df/dd`` (which equals ``df/du``, as
the disturbance acts on the input) come from the plant description's ``rhs_jac`` kernel
(:mod:`nmpc_gym.plants.spec`), so friction enters exactly as in the environments and the
prediction model of the NMPC, with its derivative; the output ``y = h(x)`` and its
Jacobian come from its ``measure`` kernel.

The models are built from the controller's own parameters and friction model, which may
differ from the plant's (model mismatch).

Parameter estimation (``EstimatorSettings.estimated_params``, off in the paper's
settings; :func:`~nmpc_gym.agents.estimator_settings.adaptive_settings` turns on each
plant's documented choice, e.g. the crane's load mass): the named plant parameters
``theta`` are appended to the state, ``z = (x, d, [r,] theta)``, as random walks
(``dtheta/dt = w_theta``, density ``q_params``), starting at the model's nominal values
with std ``p0_params``, projected onto ``param_bounds`` after every step. The model uses
them in place of the nominal values (``f(x, u + d; theta)``, ``y = h(x; theta)``); the
Jacobian's columns ``df/dtheta`` and ``dh/dtheta`` are central differences of the
compiled ``rhs`` and ``measure`` kernels with a step of ``6e-6 |theta|`` (error about
``1e-10`` relative, far below the filter's own linearisation error; a test checks the
whole ``F`` against finite differences of the discrete map). The constant input
disturbance and a parameter that enters only through a static force cannot be told
apart at rest; they separate through the motion (a load mass through the accelerations
and the change of the rope angle), which is why the estimate converges during the move.
The pseudo-parameter ``"friction_scale"`` (:data:`FRICTION_SCALE`, nominal 1) multiplies
the levels of the controller's friction model (``level_mask`` of the friction model:
Coulomb, viscous and Stribeck levels, a Takagi-Sugeno model's consequents), i.e. the
model friction ``k h_f(v)`` in place of ``h_f(v)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from nmpc_gym._numba import bind
from nmpc_gym.agents.ekf_kernels import _predict_kernel, _update_kernel
from nmpc_gym.agents.estimator_settings import EstimatorSettings, _spec, default_settings
from nmpc_gym.agents.initial_estimate import _ORDER, _initial_plant_state, _split
from nmpc_gym.agents.records import FusedStep
from nmpc_gym.agents.status import UpdateCode
from nmpc_gym.models.friction import friction_arrays, no_friction
from nmpc_gym.plants.spec import DEFAULT, PlantSpec, param_index
from nmpc_gym.validation import check_number

__all__ = ["FRICTION_SCALE", "AugmentedModel", "make_augmented_model"]

#: The pseudo-parameter of ``estimated_params`` that scales the friction model's levels
#: (1 = the controller's friction model; its ``level_mask`` says which entries scale).
FRICTION_SCALE = "friction_scale"


# --------------------------------------------------------------------------------------
# compiled models
# --------------------------------------------------------------------------------------
@njit(cache=True, no_cfunc_wrapper=True)
def _param_step(theta):
    """Central-difference step of an estimated parameter: ``eps^(1/3)`` relative (about
    ``6e-6 |theta|``), so truncation and round-off error are both near ``eps^(2/3)``
    (about ``4e-11``) relative."""
    return 6e-6 * max(abs(theta), 1e-6)


@njit(cache=True, no_cfunc_wrapper=True)
def _scaled_friction(fp, fmask, scale):
    """The friction array with its levels (``fmask``) multiplied by ``scale``."""
    return fp * (1.0 + (scale - 1.0) * fmask)


@njit(cache=True, no_cfunc_wrapper=True)
def _augmented_rhs(rhs_jac, rhs, z, u, p, fk, fp, nx, order, pidx, fmask, w):
    """Continuous-time ``(dz/dt, A_a)`` of the augmented model.

    ``pidx`` holds, per estimated parameter (the last ``len(pidx)`` entries of ``z``,
    constant in time: ``dtheta/dt = 0`` plus the process noise), its index into ``p``,
    or -1 for the friction scale (the friction levels, ``fmask``, times ``theta``);
    their columns ``df/dtheta`` are central differences of ``rhs``."""
    n = z.shape[0]
    nu = u.shape[0]
    npar = pidx.shape[0]
    nd = nu * order
    x = z[:nx].copy()
    ud = u.copy()
    if order >= 1:
        for j in range(nu):
            ud[j] += z[nx + j]
    pp = p.copy()
    fscale = 1.0
    for j in range(npar):
        if pidx[j] >= 0:
            pp[pidx[j]] = z[nx + nd + j]
        else:
            fscale = z[nx + nd + j]
    ffp = fp if fscale == 1.0 else _scaled_friction(fp, fmask, fscale)
    f = np.empty(nx)
    A = np.empty((nx, nx))
    Bd = np.empty((nx, nu))
    rhs_jac(x, ud, pp, fk, ffp, w, f, A, Bd)
    dz = np.zeros(n)
    Aa = np.zeros((n, n))
    for i in range(nx):  # loops: numba's slice assignments are slow to compile
        dz[i] = f[i]
        for j in range(nx):
            Aa[i, j] = A[i, j]
        if order >= 1:
            for j in range(nu):
                Aa[i, nx + j] = Bd[i, j]
    if order == 2:
        for j in range(nu):
            dz[nx + j] = z[nx + nu + j]
            Aa[nx + j, nx + nu + j] = 1.0
    if npar > 0:
        fa = np.empty(nx)
        fb = np.empty(nx)
        for j in range(npar):
            k = pidx[j]
            if k >= 0:
                theta = pp[k]
                h = _param_step(theta)
                pp[k] = theta + h
                rhs(x, ud, pp, fk, ffp, w, fa)
                pp[k] = theta - h
                rhs(x, ud, pp, fk, ffp, w, fb)
                pp[k] = theta
            else:
                h = _param_step(fscale)
                rhs(x, ud, pp, fk, _scaled_friction(fp, fmask, fscale + h), w, fa)
                rhs(x, ud, pp, fk, _scaled_friction(fp, fmask, fscale - h), w, fb)
            for i in range(nx):
                Aa[i, nx + nd + j] = (fa[i] - fb[i]) / (2.0 * h)
    return dz, Aa


@njit(cache=True, no_cfunc_wrapper=True)
def _augmented_step(rhs_jac, rhs, z, u, p, fk, fp, dt, n_sub, nx, order, pidx, fmask, w):
    """Explicit Euler over ``n_sub`` substeps and the exact Jacobian of the map (the
    parameter columns to the accuracy of their central differences)."""
    n = z.shape[0]
    h = dt / n_sub
    zc = z.copy()
    F = np.eye(n)
    Fn = np.empty((n, n))
    for _ in range(n_sub):
        dz, Aa = _augmented_rhs(rhs_jac, rhs, zc, u, p, fk, fp, nx, order, pidx, fmask, w)
        # F <- (I + h A_a) F, written out (small matrices: cheaper than a BLAS call)
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Aa[i, k] * F[k, j]
                Fn[i, j] = F[i, j] + h * acc
        F, Fn = Fn, F
        for i in range(n):
            zc[i] += h * dz[i]
    return zc, F


@njit(cache=True, no_cfunc_wrapper=True)
def _augmented_measure(measure, z, p, nx, nd, pidx, y, Hx, H):
    """``(y, H)`` of the augmented state: the plant's output at the estimated parameters,
    ``H = [dh/dx, 0, dh/dtheta]`` (the parameter columns by central differences; zero
    where the output does not depend on the parameter)."""
    npar = pidx.shape[0]
    x = z[:nx].copy()
    pp = p.copy()
    for j in range(npar):
        if pidx[j] >= 0:
            pp[pidx[j]] = z[nx + nd + j]
    measure(x, pp, y, Hx)
    ny = y.shape[0]
    Hout = H.copy()
    for i in range(Hx.shape[0]):
        for j in range(nx):
            Hout[i, j] = Hx[i, j]
    yout = y.copy()
    if npar > 0:
        ya = np.empty(ny)
        yb = np.empty(ny)
        for j in range(npar):
            k = pidx[j]
            if k < 0:  # the friction does not enter the output
                continue
            theta = pp[k]
            h = _param_step(theta)
            pp[k] = theta + h
            measure(x, pp, ya, Hx)
            pp[k] = theta - h
            measure(x, pp, yb, Hx)
            pp[k] = theta
            for i in range(ny):
                Hout[i, nx + nd + j] = (ya[i] - yb[i]) / (2.0 * h)
    return yout, Hout


@njit(cache=True, no_cfunc_wrapper=True)
def _fused_step(model, state, u, y, settings, work):
    """Predict (``_augmented_step``, ``_predict_kernel``, projection onto ``[lo, hi]``)
    and update (``_augmented_measure``, ``_update_kernel``) in one call: the same kernels
    as the filter's two steps, so the same numbers. ``model``, ``state``, ``settings``,
    ``work``: the records :class:`~nmpc_gym.agents.records.FilterModel`,
    :class:`~nmpc_gym.agents.records.FilterState`,
    :class:`~nmpc_gym.agents.records.FilterSettings`,
    :class:`~nmpc_gym.agents.records.FilterWork`; ``u`` the input applied last, ``y`` the
    measurement. Returns a :class:`~nmpc_gym.agents.records.FusedStep`."""
    rhs_jac, rhs, measure = model.rhs_jac, model.rhs, model.measure
    p, fk, fp, fmask, pidx = model.p, model.fk, model.fp, model.fmask, model.pidx
    dt, n_sub, nx, order = model.dt, model.n_sub, model.nx, model.order
    z, P = state.z, state.P
    lo, hi, Q, R = settings.lo, settings.hi, settings.Q, settings.R
    threshold, force = settings.threshold, settings.force
    w, ym, Hx, H = work.w, work.ym, work.Hx, work.H
    nd = u.shape[0] * order
    zp, F = _augmented_step(rhs_jac, rhs, z, u, p, fk, fp, dt, n_sub, nx, order, pidx,
                            fmask, w)
    Pp, finite = _predict_kernel(zp, P, F, Q)
    if not finite:  # (the code is not read: the filter raises)
        return FusedStep(False, UpdateCode.UPDATED, np.nan, z, P, z, P, np.zeros(y.shape[0]),
                         H)
    zp = np.minimum(np.maximum(zp, lo), hi)
    y_pred, Hm = _augmented_measure(measure, zp, p, nx, nd, pidx, ym, Hx, H)
    code, nis, zn, Pn, v = _update_kernel(zp, Pp, y, y_pred, Hm, R, threshold, force)
    return FusedStep(True, code, nis, zp, Pp, zn, Pn, v, Hm)


# --------------------------------------------------------------------------------------
# the augmented model
# --------------------------------------------------------------------------------------
def _check_dt(dt: object) -> float:
    return check_number("dt", dt, minimum=0.0, exclusive_minimum=True)


class AugmentedModel:
    """The discrete-time augmented model of one plant (see the module docstring).

    Build it with :func:`make_augmented_model`. ``transition`` and ``measurement`` have
    the signatures :class:`~nmpc_gym.agents.ekf.ExtendedKalmanFilter` expects.

    Attributes
    ----------
    spec:
        The plant description.
    plant, dt, n_sub, disturbance_model:
        The plant's name and the arguments.
    nx, nu, nd, nz, ny:
        Plant states, inputs, disturbance-related states (0, nu or 2 nu), augmented
        states, outputs.
    estimated_params, n_params:
        Names of the estimated parameters (fields of the plant's params dataclass, the
        last ``n_params`` entries of ``z``, named ``theta_<name>``) and their number.
    state_names:
        Names of the entries of ``z``.
    params, friction:
        The controller's model parameters and friction model (``None``: none).
    """

    def __init__(self, spec: PlantSpec, dt: float, params, friction, n_sub: int,
                 disturbance_model: str, estimated_params: tuple[str, ...] = ()):
        self.spec = spec
        self.plant = spec.name
        self.dt = dt
        self.n_sub = n_sub
        self.disturbance_model = disturbance_model
        self.params = params
        self.friction = friction
        self._order = _ORDER[disturbance_model]
        self.nx, self.nu, self.ny = spec.nx, spec.nu, spec.ny
        self.nd = self.nu * self._order
        index = param_index(spec.params_cls)
        unknown = [n for n in estimated_params if n not in index and n != FRICTION_SCALE]
        if unknown or len(set(estimated_params)) != len(estimated_params):
            raise ValueError(
                f"estimated_params for plant {spec.name!r} must be distinct fields of "
                f"{spec.params_cls.__name__} {tuple(index)} or {FRICTION_SCALE!r}, got "
                f"{tuple(estimated_params)}"
            )
        if FRICTION_SCALE in estimated_params and friction is None:
            raise ValueError(f"estimating {FRICTION_SCALE!r} needs a friction model")
        self.estimated_params = tuple(estimated_params)
        self.n_params = len(self.estimated_params)
        self._pidx = np.array([index.get(n, -1) for n in self.estimated_params],
                              dtype=np.int64)
        self.nz = self.nx + self.nd + self.n_params
        names = spec.state_names
        if self._order >= 1:
            names = names + tuple(f"d_{n}" for n in spec.input_names)
        if self._order == 2:
            names = names + tuple(f"dd_{n}" for n in spec.input_names)
        names = names + tuple(f"theta_{n}" for n in self.estimated_params)
        self.state_names = names
        self._p = params.as_array()
        self._fk, self._fp = no_friction(self.nu) if friction is None else friction_arrays(
            friction)
        self._fmask = (np.zeros_like(self._fp) if friction is None
                       else np.ascontiguousarray(friction.level_mask(), dtype=np.float64))
        self._rhs_jac = spec.kernels.rhs_jac
        self._rhs = spec.kernels.rhs
        self._measure = spec.kernels.measure
        self._w = np.zeros(max(spec.work_size, 1))
        self._y = np.empty(self.ny)
        self._Hx = np.empty((self.ny, self.nx))
        self._H = np.zeros((self.ny, self.nz))
        self._step_fn = None
        self._measure_fn = None

    def __getstate__(self) -> dict:
        """The model for pickling, without its compiled entry points (caches: bound again
        on first use)."""
        state = self.__dict__.copy()
        state.update(_step_fn=None, _measure_fn=None)
        return state

    def _z(self, z: ArrayLike) -> np.ndarray:
        if type(z) is not np.ndarray or z.dtype != np.float64 or z.shape != (self.nz,):
            z = np.asarray(z, dtype=np.float64)
            if z.shape != (self.nz,):
                raise ValueError(f"z must have shape ({self.nz},), got {z.shape}")
        return z

    def _u(self, u: ArrayLike) -> np.ndarray:
        if type(u) is not np.ndarray or u.dtype != np.float64:
            u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.nu,):
            raise ValueError(f"u must have shape ({self.nu},), got {u.shape}")
        return u

    def transition(self, z: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``(z_next, F)``: Euler map over one sample and its exact Jacobian."""
        args = (self._rhs_jac, self._rhs, np.ascontiguousarray(self._z(z)),
                np.ascontiguousarray(self._u(u)), self._p, self._fk, self._fp, self.dt,
                self.n_sub, self.nx, self._order, self._pidx, self._fmask, self._w)
        if self._step_fn is None:  # specialised to the plant, without per-call dispatch
            self._step_fn = bind(_augmented_step, *args, label=self.spec.name)
        return self._step_fn(*args)

    def measurement(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, H)``: the measured output of the plant part and its Jacobian."""
        z = self._z(z)
        if self.n_params:
            args = (self._measure, np.ascontiguousarray(z), self._p, self.nx, self.nd,
                    self._pidx, self._y, self._Hx, self._H)
            if self._measure_fn is None:
                self._measure_fn = bind(_augmented_measure, *args,
                                                label=self.spec.name)
            return self._measure_fn(*args)
        self._measure(z[: self.nx].copy(), self._p, self._y, self._Hx)
        H = self._H.copy()
        H[:, : self.nx] = self._Hx
        return self._y.copy(), H

    def rhs(self, z: ArrayLike, u: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time ``(dz/dt, A_a)`` of the augmented model."""
        return _augmented_rhs(
            self._rhs_jac, self._rhs, self._z(z), self._u(u), self._p, self._fk, self._fp,
            self.nx, self._order, self._pidx, self._fmask, self._w,
        )

    def split(self, z: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_hat, d_hat, d_rate_hat)`` of an augmented vector (zeros for the parts the
        disturbance model does not have)."""
        return _split(self._z(z), self.nx, self.nu, self._order)

    def theta(self, z: ArrayLike) -> np.ndarray:
        """The estimated parameters of an augmented vector (empty without any)."""
        return self._z(z)[self.nx + self.nd :].copy()

    def params_array(self, z: ArrayLike) -> np.ndarray:
        """The packed params (``params.as_array()``) with the estimated ones of ``z``."""
        p = self._p.copy()
        theta = self.theta(z)
        real = self._pidx >= 0
        p[self._pidx[real]] = theta[real]
        return p

    def friction_array(self, z: ArrayLike) -> np.ndarray:
        """The friction model's array with the estimated friction scale of ``z`` (the
        model's own array without one)."""
        theta = self.theta(z)
        scale = [t for t, k in zip(theta, self._pidx) if k < 0]
        if not scale:
            return self._fp
        return _scaled_friction(self._fp, self._fmask, float(scale[0]))

    def nominal_theta(self) -> np.ndarray:
        """The model's values of the estimated parameters (1 for the friction scale)."""
        real = self._pidx >= 0
        out = np.ones(self.n_params)
        out[real] = self._p[self._pidx[real]]
        return out

    def initial_state(self, y: ArrayLike, x_guess: ArrayLike | None = None) -> np.ndarray:
        """``z0`` from a first measurement (disturbance states zero, estimated parameters
        at the model's nominal values), see :func:`initial_estimate`."""
        x0 = _initial_plant_state(self.spec, y, self.params, x_guess)
        z0 = np.zeros(self.nz)
        z0[: self.nx] = x0
        z0[self.nx + self.nd :] = self.nominal_theta()
        return z0


def make_augmented_model(
    plant,
    dt: float,
    params=None,
    friction=DEFAULT,
    settings: EstimatorSettings | None = None,
) -> AugmentedModel:
    """The augmented model of ``plant`` with the controller's ``params`` and ``friction``.

    Parameters
    ----------
    plant:
        A registered plant name (``"arm"``, ``"crane"``, ``"mobile_robot"``, ...) or a
        :class:`~nmpc_gym.plants.spec.PlantSpec`.
    dt:
        Sample time T [s].
    params:
        The controller's params instance (the spec's defaults when None).
    friction:
        The controller's friction model; ``DEFAULT``: the spec's controller friction;
        ``None``: no friction model.
    settings:
        Only ``n_sub``, ``disturbance_model`` and ``estimated_params`` are used;
        :func:`default_settings` when None.
    """
    spec = _spec(plant)
    dt = _check_dt(dt)
    params = spec.check_params(params)
    fr = spec.friction_for(friction)
    if settings is None:
        settings = default_settings(spec)
    if not isinstance(settings, EstimatorSettings):
        raise TypeError(f"settings must be EstimatorSettings or None, got {type(settings)}")
    return AugmentedModel(spec, dt, params, fr, settings.n_sub, settings.disturbance_model,
                          settings.estimated_params)

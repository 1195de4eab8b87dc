"""One description of a plant, read by the simulator, the controllers, the estimator, the
reference solver and the reports.

A :class:`PlantSpec` says everything the machinery needs to know about a plant: its
parameter dataclass, the names and units of its states, inputs, measured outputs and
tracked outputs, its input limits, its compiled kernels (:class:`PlantKernels`: the
dynamics *with* friction and their exact Jacobians, the tracked and the measured output
maps, the state-constraint penalties, the simulator step, the friction acting and the
physical-domain check), its default friction models, its safe action and the pieces of
its *initial approximation* (the feedforward a controller computes from its own nominal
parameters). Specs are registered by name (:func:`register_plant`) and looked up with
:func:`get_plant`; the three plants of the paper register on import of their packages
(:mod:`nmpc_gym.plants.arm`, ...), and a plant written outside the package registers itself the same
way (see ``examples/pendulum.py``).

Kernel signatures (all arrays float64; ``ud = u + d`` is the input acting on the plant,
disturbance included; ``fk, fp`` the friction model's kernel and array, see
:func:`nmpc_gym.models.friction.friction_arrays`; ``w`` a work array of ``work_size``
floats the kernel may use as scratch)::

    rhs(x, ud, p, fk, fp, w, f)                 f <- dx/dt
    rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu)     f <- dx/dt, Fx <- df/dx, Fu <- df/dud
    step(x, ud, p, fk, fp, dt, n_sub) -> x_next RK4 over dt with n_sub substeps, ud held
    track(x, p, w, y, C)                        y <- g(x) (tracked output), C <- dg/dx
    measure(x, p, y, H)                         y <- h(x) (measured output), H <- dh/dx
    penalty(x, p, pen, w, r, J)                 r <- penalty residuals (cost |r|^2 / 2),
                                                J <- dr/dx; pen = (weight, limit)
    friction_acting(x, ud, p, fk, fp, out)      out <- the friction acting, per input
    status(x, ud, p, fk, fp, limits) -> int     0 if x is physical, else 1 + the index of
                                                the reason in ``termination_reasons``
    observe(kern, x, ud, p, fk, fp, limits, w, yt, C, ym, H, fr) -> int
                                                status, track, measure and friction_acting
                                                in one call (optional: the default
                                                ``observe_parts`` calls the four kernels)

Every kernel reads the parameters from ``p = params.as_array()`` by named index constants
of the plant's module, generated from the dataclass's field order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np
from numba import njit
from numba.core.registry import CPUDispatcher

from nmpc_gym._numba import stable_keys
from nmpc_gym.validation import check_int, check_numbers

__all__ = ["DEFAULT", "PlantKernels", "PlantSpec", "get_plant", "measure_first_states",
           "param_index", "plant_names", "register_plant", "track_first_states"]


class _Default:
    """The type of :data:`DEFAULT`."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "DEFAULT"

    def __reduce__(self):
        return (_Default, ())


#: "The plant's documented default" for an argument whose ``None`` has a meaning of its
#: own (``friction=None`` is "no friction model"; ``friction=DEFAULT`` is the spec's).
DEFAULT = _Default()


@njit(cache=True)
def track_first_states(x, p, w, y, C):
    """A ``track`` kernel for plants whose tracked output is the first ``len(y)`` states:
    ``y = x[:len(y)]``, ``C = [I 0]``."""
    C[:, :] = 0.0
    for i in range(y.shape[0]):
        y[i] = x[i]
        C[i, i] = 1.0


@njit(cache=True)
def measure_first_states(x, p, y, H):
    """A ``measure`` kernel for plants whose sensors read the first ``len(y)`` states:
    ``y = x[:len(y)]``, ``H = [I 0]``."""
    H[:, :] = 0.0
    for i in range(y.shape[0]):
        y[i] = x[i]
        H[i, i] = 1.0


@njit(cache=True)
def observe_parts(kern, x, ud, p, fk, fp, limits, w, yt, C, ym, H, fr):
    """The default ``observe`` kernel: ``status``, ``track``, ``measure`` and
    ``friction_acting`` of ``kern`` at the state ``x`` after a step (``ud`` the input that
    acted), results into ``yt``, ``C``, ``ym``, ``H``, ``fr``; returns the status code."""
    code = kern.status(x, ud, p, fk, fp, limits)
    kern.track(x, p, w, yt, C)
    kern.measure(x, p, ym, H)
    kern.friction_acting(x, ud, p, fk, fp, fr)
    return code


class PlantKernels(NamedTuple):
    """The compiled kernels of a plant (signatures in the module docstring)."""

    rhs: Any
    rhs_jac: Any
    step: Any
    track: Any
    measure: Any
    penalty: Any
    friction_acting: Any
    status: Any
    observe: Any = observe_parts
    """What the env computes after each step in one call (a plant may fuse the four
    kernels to share work, e.g. the crane's kinematics); default :func:`observe_parts`."""


def param_index(params_cls: type) -> dict[str, int]:
    """``{field name: index}`` of ``params_cls.as_array()`` (its dataclass field order)."""
    return {f.name: i for i, f in enumerate(fields(params_cls))}


def _names(owner: str, name: str, value) -> tuple[str, ...]:
    if isinstance(value, str) or not all(isinstance(v, str) for v in value):
        raise TypeError(f"{owner}.{name} must be a tuple of strings, got {value!r}")
    return tuple(value)


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """A plant, described once (see the module docstring).

    The callables beside the kernels work on one sample in Python (they are not on any
    compiled hot path); ``params`` is always the caller's own params instance, so a
    controller's feedforward comes from its nominal model and never from the plant's.
    """

    name: str
    """Registry name, e.g. ``"crane"``."""
    params_cls: type
    """Frozen params dataclass with ``as_array()``; ``params_cls()`` are the defaults."""
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_names: tuple[str, ...]
    """Measured outputs (what the env's observation carries)."""
    output_units: tuple[str, ...]
    tracked_names: tuple[str, ...]
    """Tracked outputs ``g(x)``: the reference's first columns and the tracking error."""
    tracked_units: tuple[str, ...]
    u_low: tuple[float, ...]
    """Lower input limits (physical units)."""
    u_high: tuple[float, ...]
    kernels: PlantKernels
    work_size: int
    """Floats of scratch the kernels need (``w``)."""
    n_penalty: int
    """Number of penalty residuals."""
    termination_reasons: tuple[str, ...]
    """Reasons of ``status`` codes 1, 2, ...; the env appends ``"numerical_divergence"``."""
    plant_friction: Callable[[], Any]
    """Default friction of the simulated plant (a friction model, or None)."""
    controller_friction: Callable[[], Any]
    """Default friction model of the controllers (usually a smoother switch), or None."""
    safe_input: Callable[..., np.ndarray]
    """``safe_input(params, x, x_hold=None)``: the input that holds the plant safely,
    computed from the plant's own state as a drive-level safety function would: feedback
    that holds it at ``x_hold`` (the state where holding began; ``None``: ``x``) against
    what disturbs it, within the input limits."""
    initial_input: Callable[..., np.ndarray]
    """``initial_input(params, fk, fp, x0, rows, columns)``: the initial approximation
    ``u_r`` (N, nu) for the reference ``rows`` (N, n_ref) with ``columns`` names, from
    ``params`` (the caller's nominal model) and its friction; without the disturbance."""
    estimate_state: Callable[..., np.ndarray]
    """``estimate_state(params, y, x_guess)``: a state consistent with the measurement
    ``y`` (unmeasured parts from ``x_guess`` when given), to start an estimator."""
    initial_input_kernel: Any = None
    """Optional compiled form of :attr:`initial_input` for the controller's hot path
    (one compiled set-up per sample): ``kernel(x0, rows, idx, p, fk, fp, out)`` writes
    ``u_r`` (N, nu) into ``out`` for the reference ``rows`` (N, n_ref), ``idx`` the
    positions of :attr:`initial_input_columns` among the reference's columns, ``p`` the
    packed params; the same numbers as :attr:`initial_input`. ``None``: the controller
    calls :attr:`initial_input`."""
    initial_input_columns: tuple[str, ...] = ()
    """The reference columns :attr:`initial_input_kernel` reads (``idx``), in order."""
    state_bounds: tuple[float, ...] | None = None
    """``|x_i|`` beyond which a state is outside the model's physical domain (the env ends
    the episode with ``"numerical_divergence"`` at the last state inside); ``None``: only
    non-finite states are."""
    state_guess_columns: tuple[str, ...] = ()
    """Reference columns that give ``x_guess`` for :attr:`estimate_state` (empty: none)."""
    penalty_limit_description: str = ""
    """What the penalty's ``limit`` means (reports)."""
    constraint: tuple[str, str, str] = ("", "", "")
    """(name, unit, description) of the state-constraint metric of the reports."""
    constraint_excess: Callable[..., np.ndarray] | None = None
    """``constraint_excess(params, states, errors) -> (n,)``: how far each step is beyond
    the constraint (0 inside)."""
    nmpc_defaults: Mapping[str, Any] = field(default_factory=dict)
    """Default NMPC settings (horizon, weights, penalty) for this plant."""
    estimator_defaults: Mapping[str, Any] = field(default_factory=dict)
    """Default EKF settings (noise densities, initial covariance, disturbance model)."""
    adaptive_estimator: Mapping[str, Any] = field(default_factory=dict)
    """What the adaptive NMPC's EKF adds to ``estimator_defaults``
    (:func:`nmpc_gym.agents.estimator_settings.adaptive_settings`): the uncertain
    parameters it estimates (``estimated_params``, ``q_params``, ``p0_params``,
    ``param_bounds``) and the measurement-noise adaptation (``adaptive_noise``,
    ``noise_bounds``)."""
    input_weight_on_deviation: bool = True
    """Whether the NMPC's ``R`` weighs ``u - u_r`` (True) or ``u`` itself (eq. 1)."""
    symbolic: str | None = None
    """``"module:function"`` that builds the CasADi form for the reference solver."""
    description: str = ""

    def __post_init__(self):
        owner = f"PlantSpec({self.name!r})"
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"PlantSpec.name must be an identifier, got {self.name!r}")
        for n in ("state_names", "state_units", "input_names", "input_units",
                  "output_names", "output_units", "tracked_names", "tracked_units",
                  "termination_reasons", "state_guess_columns", "initial_input_columns"):
            object.__setattr__(self, n, _names(owner, n, getattr(self, n)))
        pairs = (("state_names", "state_units"), ("input_names", "input_units"),
                 ("output_names", "output_units"), ("tracked_names", "tracked_units"))
        for a, b in pairs:
            if len(getattr(self, a)) != len(getattr(self, b)):
                raise ValueError(f"{owner}: {a} and {b} must have the same length")
        nu = len(self.input_names)
        lo = np.asarray(self.u_low, dtype=np.float64)
        hi = np.asarray(self.u_high, dtype=np.float64)
        if lo.shape != (nu,) or hi.shape != (nu,):
            raise ValueError(f"{owner}: u_low and u_high need {nu} entries (one per input)")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise ValueError(f"{owner}: input limits must be finite with u_high > u_low")
        object.__setattr__(self, "u_low", tuple(float(v) for v in lo))
        object.__setattr__(self, "u_high", tuple(float(v) for v in hi))
        if not isinstance(self.kernels, PlantKernels):
            raise TypeError(f"{owner}.kernels must be a PlantKernels")
        for n in ("work_size", "n_penalty"):
            v = getattr(self, n)
            check_int(f"{owner}.{n}", v, minimum=0)
        if self.state_bounds is None:
            object.__setattr__(self, "state_bounds", (math.inf,) * len(self.state_names))
        bounds = check_numbers(f"{owner}.state_bounds", self.state_bounds,
                               len(self.state_names), minimum=0.0, exclusive_minimum=True,
                               finite=False)
        object.__setattr__(self, "state_bounds", bounds)
        if not hasattr(self.params_cls, "as_array"):
            raise TypeError(f"{owner}.params_cls must have an as_array() method")
        if self.initial_input_kernel is not None:
            if not isinstance(self.initial_input_kernel, CPUDispatcher):
                raise TypeError(f"{owner}.initial_input_kernel must be a numba-compiled "
                                f"function or None, got {self.initial_input_kernel!r}")
            stable_keys(self.initial_input_kernel)
        stable_keys(*self.kernels)

    def __reduce_ex__(self, protocol):
        """A registered spec pickles as its name and unpickles as the registered object
        (:func:`get_plant`; in another process once the plant's module is imported, as
        unpickling an env of the plant does): its callables (lambdas among them) and
        compiled kernels never travel. An unregistered spec pickles field by field."""
        if _REGISTRY.get(self.name) is self:
            return (get_plant, (self.name,))
        return super().__reduce_ex__(protocol)

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def ny(self) -> int:
        return len(self.output_names)

    @property
    def n_tracked(self) -> int:
        return len(self.tracked_names)

    def friction_for(self, friction, role: str = "controller"):
        """Resolve a ``friction`` argument: :data:`DEFAULT` is the spec's default of
        ``role`` (``"controller"`` or ``"plant"``), ``None`` no friction model, else a
        friction model of :attr:`nu` joints (checked)."""
        from nmpc_gym.models.friction import check_friction_model

        if role not in ("controller", "plant"):
            raise ValueError(f"role must be 'controller' or 'plant', got {role!r}")
        if friction is DEFAULT:
            friction = (self.controller_friction if role == "controller"
                        else self.plant_friction)()
        return check_friction_model("friction", friction, self.nu)

    def check_params(self, params, owner: str = "params"):
        """``params`` if it is a :attr:`params_cls` instance, ``params_cls()`` for None,
        else a ``TypeError``."""
        if params is None:
            return self.params_cls()
        if not isinstance(params, self.params_cls):
            raise TypeError(
                f"{owner} for the {self.name} must be a {self.params_cls.__name__} or None, "
                f"got {type(params).__name__}"
            )
        return params


_REGISTRY: dict[str, PlantSpec] = {}


def register_plant(spec: PlantSpec) -> PlantSpec:
    """Register ``spec`` under ``spec.name`` (again with the same object is a no-op)."""
    if not isinstance(spec, PlantSpec):
        raise TypeError(f"register_plant needs a PlantSpec, got {type(spec).__name__}")
    old = _REGISTRY.get(spec.name)
    if old is not None and old is not spec:
        raise ValueError(f"a different plant is already registered as {spec.name!r}")
    _REGISTRY[spec.name] = spec
    return spec


def _shipped_plants() -> tuple[str, ...]:
    """Names of the plant packages shipped in :mod:`nmpc_gym.plants`."""
    import pkgutil

    import nmpc_gym.plants as package

    return tuple(m.name for m in pkgutil.iter_modules(package.__path__) if m.ispkg)


def _import_shipped(name: str) -> None:
    if name in _shipped_plants():
        import importlib

        importlib.import_module(f"nmpc_gym.plants.{name}")


def get_plant(name: str | PlantSpec) -> PlantSpec:
    """The registered spec ``name`` (a spec is returned as it is); a plant shipped as
    ``nmpc_gym.plants.<name>`` is imported (and so registered) on first use."""
    if isinstance(name, PlantSpec):
        return name
    if not isinstance(name, str):
        raise TypeError(f"a plant is named by a string, got {name!r}")
    if name not in _REGISTRY:
        _import_shipped(name)
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; registered: {sorted(plant_names())}") from None


def plant_names() -> tuple[str, ...]:
    """Names of the registered plants (the shipped ones imported)."""
    for name in _shipped_plants():
        _import_shipped(name)
    return tuple(sorted(_REGISTRY))

"""One description of a plant, read by the simulator, the controllers, the estimator, the
reference solver and the reports.

A :class:`PlantSpec` says everything the machinery needs to know about a plant, in parts
that are each checked when the spec is built (the parts: :mod:`nmpc_gym.plants.parts`):

- its name and parameter dataclass (``params_cls``; the kernels read ``p =
  params.as_array()`` by named index constants of the plant's module, generated from the
  dataclass's field order);
- its **signals** (:class:`Signals` of :class:`Signal`, a name with its unit): the states,
  the inputs, the measured outputs (what the env's observation carries) and the tracked
  outputs (the reference's first columns and the tracking error);
- its input limits ``u_low``, ``u_high`` (physical units of the inputs);
- its compiled **kernels** (:class:`PlantKernels`: the dynamics *with* friction and their
  exact Jacobians, the tracked and the measured output maps, the state-constraint
  penalties, the simulator step, the friction acting and the physical-domain check) with
  the sizes of their scratch (``work_size``) and penalty (``n_penalty``) arrays; a plant
  that gives no ``step`` gets the generic compiled RK4 step on its ``rhs``
  (:func:`nmpc_gym.plants.kernels.rk4_step`);
- its default plant and controller friction models;
- its **feedforward** (:class:`Feedforward`: the *initial approximation* a controller
  computes from its own nominal parameters), its **estimation** extension
  (:class:`Estimation`: a state from a measurement, to start an estimator), its
  **safety** (:class:`Safety`: the safe action, the termination reasons of ``status``,
  the physical domain of the states) and its **report** metric (:class:`ReportMetric`:
  the state constraint the reports count; optional).

The machinery reads the parts (``spec.states.units``, ``spec.feedforward.kernel``,
``spec.safety.termination_reasons``); the names and sizes, read everywhere, also have
read-only shortcuts (``spec.state_names``, ``spec.nx``, ...). Specs are registered by name
(:func:`register_plant`) and looked up with :func:`get_plant`; the three plants of the
paper register on import of their packages (:mod:`nmpc_gym.plants.arm`, ...), and a plant
written outside the package registers itself the same way (see ``examples/pendulum.py``).

Kernel signatures (all arrays float64; ``ud = u + d`` is the input acting on the plant,
disturbance included; ``fk, fp`` the friction model's kernel and array, see
:func:`nmpc_gym.models.friction.friction_arrays`; ``w`` a work array of ``work_size``
floats the kernel may use as scratch)::

    rhs(x, ud, p, fk, fp, w, f)                 f <- dx/dt
    rhs_jac(x, ud, p, fk, fp, w, f, Fx, Fu)     f <- dx/dt, Fx <- df/dx, Fu <- df/dud
    step(x, ud, p, fk, fp, dt, n_sub) -> x_next RK4 over dt with n_sub substeps, ud held
                                                (optional: the generic RK4 on ``rhs``)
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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple

from numba import njit

from nmpc_gym._numba import stable_keys
from nmpc_gym.plants.parts import (
    Estimation,
    Feedforward,
    ReportMetric,
    Safety,
    Signals,
    _callable,
    _compiled,
    _text,
)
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


@njit(cache=True, no_cfunc_wrapper=True)
def track_first_states(x, p, w, y, C):
    """A ``track`` kernel for plants whose tracked output is the first ``len(y)`` states:
    ``y = x[:len(y)]``, ``C = [I 0]``."""
    C[:, :] = 0.0
    for i in range(y.shape[0]):
        y[i] = x[i]
        C[i, i] = 1.0


@njit(cache=True, no_cfunc_wrapper=True)
def measure_first_states(x, p, y, H):
    """A ``measure`` kernel for plants whose sensors read the first ``len(y)`` states:
    ``y = x[:len(y)]``, ``H = [I 0]``."""
    H[:, :] = 0.0
    for i in range(y.shape[0]):
        y[i] = x[i]
        H[i, i] = 1.0


@njit(cache=True, no_cfunc_wrapper=True)
def observe_parts(kern, x, ud, p, fk, fp, limits, w, yt, C, ym, H, fr):
    """The default ``observe`` kernel: ``status``, ``track``, ``measure`` and
    ``friction_acting`` of ``kern`` at the state ``x`` after a step (``ud`` the input that
    acted), results into ``yt``, ``C``, ``ym``, ``H``, ``fr``; returns the status code."""
    code = kern.status(x, ud, p, fk, fp, limits)
    kern.track(x, p, w, yt, C)
    kern.measure(x, p, ym, H)
    kern.friction_acting(x, ud, p, fk, fp, fr)
    return code


class _KernelFields(NamedTuple):
    rhs: Any
    rhs_jac: Any
    step: Any
    track: Any
    measure: Any
    penalty: Any
    friction_acting: Any
    status: Any
    observe: Any


class PlantKernels(_KernelFields):
    """The compiled kernels of a plant (signatures in the module docstring), a named tuple
    the compiled machinery takes as one argument.

    Given by keyword: ``rhs``, ``rhs_jac``, ``track``, ``measure``, ``penalty``,
    ``friction_acting`` and ``status`` are required; ``step`` is optional (``None``: the
    spec fills in the generic compiled RK4 step on ``rhs``,
    :func:`nmpc_gym.plants.kernels.rk4_step`), and so is ``observe`` (what the env
    computes after each step in one call; a plant may fuse the four kernels to share work,
    e.g. the crane's kinematics; default :func:`observe_parts`). Positional arguments are
    taken in the field order (``rhs, rhs_jac, step, track, measure, penalty,
    friction_acting, status, observe``)."""

    __slots__ = ()

    # Explicit parameters (not *args, **kwargs): numba binds this signature when compiled
    # code rebuilds the tuple (its parallel loops do).
    def __new__(cls, rhs=None, rhs_jac=None, step=None, track=None, measure=None,
                penalty=None, friction_acting=None, status=None, observe=observe_parts):
        values = dict(rhs=rhs, rhs_jac=rhs_jac, step=step, track=track, measure=measure,
                      penalty=penalty, friction_acting=friction_acting, status=status,
                      observe=observe)
        missing = [n for n, v in values.items() if v is None and n not in ("step", "observe")]
        if missing:
            raise TypeError(f"PlantKernels needs the kernels {missing} (only step and "
                            "observe are optional)")
        if observe is None:
            values["observe"] = observe_parts
        return super().__new__(cls, **values)


def param_index(params_cls: type) -> dict[str, int]:
    """``{field name: index}`` of ``params_cls.as_array()`` (its dataclass field order)."""
    return {f.name: i for i, f in enumerate(fields(params_cls))}


def _part(owner: str, name: str, value, cls: type):
    if not isinstance(value, cls):
        raise TypeError(f"{owner}.{name} must be a {cls.__name__}, got "
                        f"{type(value).__name__}")
    return value


def _signals(owner: str, role: str, value) -> Signals:
    """``value`` (a :class:`Signals`, or a tuple of :class:`Signal`) as a Signals."""
    if isinstance(value, Signals):
        return value
    try:
        return Signals(value)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"{owner}.{role}: {exc}") from None


@dataclass(frozen=True, eq=False)
class PlantSpec:
    """A plant, described once in parts (see the module docstring).

    Required: ``name``, ``params_cls``, the signals (``states``, ``inputs``, ``outputs``,
    ``tracked``), the input limits (``u_low``, ``u_high``), ``kernels`` with ``work_size``
    and ``n_penalty``, the default friction (``plant_friction``, ``controller_friction``),
    ``feedforward``, ``estimation`` and ``safety``. Optional: ``report`` (no state
    constraint), ``symbolic`` (no CasADi form), ``description``.
    """

    name: str
    """Registry name, e.g. ``"crane"`` (a Python identifier)."""
    params_cls: type
    """Frozen params dataclass with ``as_array()``; ``params_cls()`` are the defaults."""
    states: Signals
    """The states ``x`` (a :class:`Signals`, or a tuple of :class:`Signal`)."""
    inputs: Signals
    """The inputs ``u`` (one per actuator)."""
    outputs: Signals
    """The measured outputs ``h(x)`` (what the env's observation carries)."""
    tracked: Signals
    """The tracked outputs ``g(x)``: the reference's first columns and the tracking
    error."""
    u_low: tuple[float, ...]
    """Lower input limits, one per input (the inputs' units)."""
    u_high: tuple[float, ...]
    """Upper input limits, one per input, > :attr:`u_low`."""
    kernels: PlantKernels
    """The compiled kernels; a missing ``step`` is filled in with the generic RK4."""
    work_size: int
    """Floats of scratch the kernels need (``w``)."""
    n_penalty: int
    """Number of penalty residuals."""
    plant_friction: Callable[[], Any]
    """Default friction of the simulated plant (a friction model, or None)."""
    controller_friction: Callable[[], Any]
    """Default friction model of the controllers (usually a smoother switch), or None."""
    feedforward: Feedforward
    """The initial approximation (:class:`Feedforward`)."""
    estimation: Estimation
    """How an estimator starts (:class:`Estimation`)."""
    safety: Safety
    """Safe action, termination reasons and physical domain (:class:`Safety`)."""
    report: ReportMetric = field(default_factory=ReportMetric)
    """The state-constraint metric of the reports (:class:`ReportMetric`; default none)."""
    symbolic: str | None = None
    """``"module:function"`` that builds the CasADi form for the reference solver."""
    description: str = ""
    """The plant in a line, for listings and reports."""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"PlantSpec.name must be an identifier, got {self.name!r}")
        owner = f"PlantSpec({self.name!r})"
        if not isinstance(self.params_cls, type) or not hasattr(self.params_cls, "as_array"):
            raise TypeError(f"{owner}.params_cls must be a class with an as_array() method, "
                            f"got {self.params_cls!r}")
        for role in ("states", "inputs", "outputs", "tracked"):
            object.__setattr__(self, role, _signals(owner, role, getattr(self, role)))
        nu = len(self.inputs)
        lo = check_numbers(f"{owner}.u_low", self.u_low, finite=True)
        hi = check_numbers(f"{owner}.u_high", self.u_high, finite=True)
        if len(lo) != nu or len(hi) != nu:
            raise ValueError(f"{owner}: u_low and u_high need {nu} entries (one per input), "
                             f"got {len(lo)} and {len(hi)}")
        if not all(h > v for v, h in zip(lo, hi)):
            raise ValueError(f"{owner}: input limits must be finite with u_high > u_low, got "
                             f"u_low={lo}, u_high={hi}")
        object.__setattr__(self, "u_low", lo)
        object.__setattr__(self, "u_high", hi)
        for n in ("work_size", "n_penalty"):
            object.__setattr__(self, n, check_int(f"{owner}.{n}", getattr(self, n),
                                                  minimum=0))
        kernels = _part(owner, "kernels", self.kernels, PlantKernels)
        for n, k in zip(kernels._fields, kernels):
            _compiled(f"{owner}.kernels.{n}", k, optional=(n == "step"))
        if kernels.step is None:
            from nmpc_gym.plants.kernels import rk4_step

            kernels = kernels._replace(step=rk4_step(kernels.rhs, self.work_size))
            object.__setattr__(self, "kernels", kernels)
        for n in ("plant_friction", "controller_friction"):
            _callable(f"{owner}.{n}", getattr(self, n))
        _part(owner, "feedforward", self.feedforward, Feedforward)
        _part(owner, "estimation", self.estimation, Estimation)
        safety = _part(owner, "safety", self.safety, Safety)
        _part(owner, "report", self.report, ReportMetric)
        nx = len(self.states)
        guess = self.estimation.guess_columns
        if guess and len(guess) != nx:
            raise ValueError(f"{owner}.estimation.guess_columns give x_guess: one column per "
                             f"state ({nx}), got {len(guess)}")
        if safety.state_bounds is None:
            object.__setattr__(self, "safety", replace(safety, state_bounds=(math.inf,) * nx))
        elif len(safety.state_bounds) != nx:
            raise ValueError(f"{owner}.safety.state_bounds need one bound per state ({nx}), "
                             f"got {len(safety.state_bounds)}")
        if self.symbolic is not None:
            _text(f"{owner}.symbolic", self.symbolic)
        _text(f"{owner}.description", self.description)
        stable_keys(*self.kernels)

    def __reduce_ex__(self, protocol):
        """A registered spec pickles as its name and unpickles as the registered object
        (:func:`get_plant`; in another process once the plant's module is imported, as
        unpickling an env of the plant does): its callables (lambdas among them) and
        compiled kernels never travel. An unregistered spec pickles field by field."""
        if _REGISTRY.get(self.name) is self or self._declared():
            return (get_plant, (self.name,))
        return super().__reduce_ex__(protocol)

    def _declared(self) -> bool:
        """Whether the registry's plant of this name (declared, perhaps not looked up yet)
        is this spec."""
        try:
            return get_plant(self.name) is self
        except (ValueError, TypeError, ImportError, AttributeError):
            return False

    # read-only shortcuts to the names and sizes of the signals
    @property
    def state_names(self) -> tuple[str, ...]:
        """``states.names``."""
        return self.states.names

    @property
    def input_names(self) -> tuple[str, ...]:
        """``inputs.names``."""
        return self.inputs.names

    @property
    def output_names(self) -> tuple[str, ...]:
        """``outputs.names`` (the measured outputs)."""
        return self.outputs.names

    @property
    def tracked_names(self) -> tuple[str, ...]:
        """``tracked.names``."""
        return self.tracked.names

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def ny(self) -> int:
        """Number of measured outputs."""
        return len(self.outputs)

    @property
    def n_tracked(self) -> int:
        """Number of tracked outputs."""
        return len(self.tracked)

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


#: The registered specs by name: the registry's (:mod:`nmpc_gym.plants.registry`), read
#: here by :meth:`PlantSpec.__reduce_ex__`.
from nmpc_gym.plants.registry import _SPECS as _REGISTRY  # noqa: E402


def register_plant(spec, **offers):
    """Declare a plant: :func:`nmpc_gym.plants.registry.register_plant` (the spec, and
    what the plant offers: its env, baseline, figure, mismatch, sweeps, tuning,
    training)."""
    from nmpc_gym.plants import registry

    return registry.register_plant(spec, **offers)


def get_plant(name: str | PlantSpec) -> PlantSpec:
    """The registered spec ``name`` (a spec is returned as it is); a plant shipped as
    ``nmpc_gym.plants.<name>`` is imported (and so registered) on first use
    (:func:`nmpc_gym.plants.registry.get_plant`)."""
    from nmpc_gym.plants import registry

    return registry.get_plant(name)


def plant_names() -> tuple[str, ...]:
    """Names of the registered plants (the shipped ones imported)."""
    from nmpc_gym.plants import registry

    return registry.plant_names()

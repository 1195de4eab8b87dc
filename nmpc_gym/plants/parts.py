"""The parts of a plant description (:class:`~nmpc_gym.plants.spec.PlantSpec`), each
checked when it is built: the signals (:class:`Signals` of :class:`Signal`, a name with its
unit), the feedforward (:class:`Feedforward`, the initial approximation), the estimation
extension (:class:`Estimation`, a state from a measurement), the safety
(:class:`Safety`: the safe action, the termination reasons, the physical domain) and the
report metric (:class:`ReportMetric`), with the small checks they share."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.core.registry import CPUDispatcher

from nmpc_gym._numba import stable_keys
from nmpc_gym.validation import check_numbers

__all__ = ["Estimation", "Feedforward", "ReportMetric", "Safety", "Signal", "Signals"]

# --------------------------------------------------------------------------------------
# small checks shared by the parts
# --------------------------------------------------------------------------------------
def _text(owner: str, value, *, empty: bool = True) -> str:
    """``value`` if it is a string (non-empty unless ``empty``), else a TypeError or
    ValueError naming ``owner``."""
    if not isinstance(value, str):
        raise TypeError(f"{owner} must be a string, got {value!r}")
    if not empty and not value.strip():
        raise ValueError(f"{owner} must be a non-empty string, got {value!r}")
    return value


def _label(owner: str, value) -> str:
    """A name: a non-empty string without surrounding whitespace."""
    _text(owner, value, empty=False)
    if value != value.strip():
        raise ValueError(f"{owner} must not start or end with whitespace, got {value!r}")
    return value


def _labels(owner: str, value, *, identifiers: bool = False) -> tuple[str, ...]:
    """``value`` (a tuple or list of unique names, see :func:`_label`; Python identifiers
    where ``identifiers``) as a tuple."""
    if isinstance(value, str) or not isinstance(value, (tuple, list)):
        raise TypeError(f"{owner} must be a tuple of strings, got {value!r}")
    out = tuple(_label(f"{owner}[{i}]", v) for i, v in enumerate(value))
    if identifiers:
        for v in out:
            if not v.isidentifier():
                raise ValueError(f"{owner} must hold Python identifiers, got {v!r}")
    if len(set(out)) != len(out):
        dup = sorted({v for v in out if out.count(v) > 1})
        raise ValueError(f"{owner} must not repeat a name, got {dup} more than once")
    return out


def _callable(owner: str, value, *, optional: bool = False):
    if value is None and optional:
        return None
    if not callable(value):
        raise TypeError(f"{owner} must be callable{' or None' if optional else ''}, "
                        f"got {value!r}")
    return value


def _compiled(owner: str, value, *, optional: bool = False):
    if value is None and optional:
        return None
    if not isinstance(value, CPUDispatcher):
        raise TypeError(f"{owner} must be a numba-compiled function (numba.njit)"
                        f"{' or None' if optional else ''}, got {value!r}")
    return value


# --------------------------------------------------------------------------------------
# the parts
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Signal:
    """A named quantity of the plant with its unit, e.g. ``Signal("theta", "rad")``."""

    name: str
    """Its name: a non-empty string without surrounding whitespace (``"q1"``,
    ``"L2+L3"``), unique within its group."""
    unit: str
    """Its unit (``"rad/s"``, ``"N*m"``; ``"-"`` for a dimensionless one): non-empty."""
    description: str = ""
    """What it is, in words (optional)."""

    def __post_init__(self):
        _label("Signal.name", self.name)
        _text(f"Signal({self.name!r}).unit", self.unit, empty=False)
        _text(f"Signal({self.name!r}).description", self.description)


@dataclass(frozen=True)
class Signals:
    """The signals of one role (the states, the inputs, the measured or the tracked
    outputs), in the order of the plant's arrays: ``Signals((Signal("theta", "rad"),
    Signal("omega", "rad/s")))``. Iterates, indexes and measures (``len``) like the
    tuple of :class:`Signal` it holds."""

    signals: tuple[Signal, ...]
    """The signals, at least one, with unique names."""

    def __post_init__(self):
        value = self.signals
        if isinstance(value, Signal):
            value = (value,)
        if not isinstance(value, (tuple, list)) or not all(isinstance(s, Signal)
                                                           for s in value):
            raise TypeError(f"Signals needs a tuple of Signal (a name with its unit), got "
                            f"{value!r}")
        if not value:
            raise ValueError("Signals needs at least one Signal")
        object.__setattr__(self, "signals", tuple(value))
        _labels("Signals names", self.names)

    @property
    def names(self) -> tuple[str, ...]:
        """The names, in order."""
        return tuple(s.name for s in self.signals)

    @property
    def units(self) -> tuple[str, ...]:
        """The units, in the order of :attr:`names`."""
        return tuple(s.unit for s in self.signals)

    def index(self, name: str) -> int:
        """The position of the signal ``name`` (a ValueError naming the known ones)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no signal {name!r}; the signals are {list(self.names)}") \
                from None

    def __len__(self) -> int:
        return len(self.signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self.signals)

    def __getitem__(self, i):
        return self.signals[i]


@dataclass(frozen=True)
class Feedforward:
    """The plant's *initial approximation*: the input a controller computes from the
    reference with its own nominal parameters (eq. 1's ``u_r``), without the disturbance.
    The callables get the caller's own params, so a controller's feedforward comes from
    its nominal model and never from the plant's."""

    initial_input: Callable[..., np.ndarray]
    """``initial_input(params, fk, fp, x0, rows, columns)``: ``u_r`` (N, nu) in the
    inputs' units for the reference ``rows`` (N, n_ref) with ``columns`` names, from
    ``params`` and its friction model's ``fk, fp``, starting at the state ``x0``."""
    kernel: Any = None
    """Optional compiled form of :attr:`initial_input` for the controller's hot path
    (one compiled set-up per sample): ``kernel(x0, rows, idx, p, fk, fp, out)`` writes
    ``u_r`` (N, nu) into ``out`` for the reference ``rows`` (N, n_ref), ``idx`` the
    positions of :attr:`columns` among the reference's columns, ``p`` the packed params;
    the same numbers as :attr:`initial_input`. ``None``: the controller calls
    :attr:`initial_input`."""
    columns: tuple[str, ...] = ()
    """The reference columns :attr:`kernel` reads (its ``idx``), in order."""
    weight_on_deviation: bool = True
    """Whether the NMPC's ``R`` weighs ``u - u_r`` (True) or ``u`` itself (eq. 1)."""

    def __post_init__(self):
        _callable("Feedforward.initial_input", self.initial_input)
        if self.kernel is not None:
            _compiled("Feedforward.kernel", self.kernel, optional=True)
            stable_keys(self.kernel)
        object.__setattr__(self, "columns", _labels("Feedforward.columns", self.columns))
        if self.columns and self.kernel is None:
            raise ValueError("Feedforward.columns are the reference columns its compiled "
                             "kernel reads: give a kernel, or no columns")
        if not isinstance(self.weight_on_deviation, bool):
            raise TypeError(f"Feedforward.weight_on_deviation must be True or False, got "
                            f"{self.weight_on_deviation!r}")


@dataclass(frozen=True)
class Estimation:
    """How an estimator starts: a state consistent with a measurement."""

    estimate_state: Callable[..., np.ndarray]
    """``estimate_state(params, y, x_guess=None)``: a state (nx,) consistent with the
    measurement ``y`` (ny,), the unmeasured parts from ``x_guess`` when given."""
    guess_columns: tuple[str, ...] = ()
    """Reference columns that give ``x_guess`` (one per state, in the states' order;
    empty: no guess from the reference)."""

    def __post_init__(self):
        _callable("Estimation.estimate_state", self.estimate_state)
        object.__setattr__(self, "guess_columns",
                           _labels("Estimation.guess_columns", self.guess_columns))


@dataclass(frozen=True)
class Safety:
    """What keeps the plant safe: the safe action and where the model stops being a
    plant."""

    safe_input: Callable[..., np.ndarray]
    """``safe_input(params, x, x_hold=None)``: the input (nu,) that holds the plant
    safely, computed from the plant's own state as a drive-level safety function would:
    feedback that holds it at ``x_hold`` (the state where holding began; ``None``: ``x``)
    against what disturbs it, within the input limits."""
    termination_reasons: tuple[str, ...] = ()
    """Reasons of the ``status`` kernel's codes 1, 2, ... (Python identifiers, unique);
    the env appends ``"numerical_divergence"``."""
    state_bounds: tuple[float, ...] | None = None
    """``|x_i|`` (the states' units) beyond which a state is outside the model's physical
    domain (the env ends the episode with ``"numerical_divergence"`` at the last state
    inside), one per state, > 0 (``inf`` allowed); ``None``: only non-finite states are
    (the spec fills in ``inf`` for every state)."""

    def __post_init__(self):
        _callable("Safety.safe_input", self.safe_input)
        reasons = _labels("Safety.termination_reasons", self.termination_reasons,
                          identifiers=True)
        if "numerical_divergence" in reasons:
            raise ValueError("Safety.termination_reasons must not hold "
                             "'numerical_divergence': the env appends it")
        object.__setattr__(self, "termination_reasons", reasons)
        if self.state_bounds is not None:
            object.__setattr__(self, "state_bounds", check_numbers(
                "Safety.state_bounds", self.state_bounds, minimum=0.0,
                exclusive_minimum=True, finite=False))


@dataclass(frozen=True)
class ReportMetric:
    """The state-constraint metric of the reports (how long and how far each episode is
    beyond the plant's state constraint) and what the NMPC penalty's limit means.
    ``ReportMetric()``: the plant has no state constraint to report."""

    name: str = ""
    """The constraint's name in the reports (a Python identifier, ``"joint_speed"``);
    ``""`` with no constraint."""
    unit: str = ""
    """The unit of its excess (``"rad/s"``; ``"-"`` for a dimensionless one)."""
    description: str = ""
    """The constraint in words, as the reports print it (``"|dq_j| > 7 rad/s"``)."""
    excess: Callable[..., np.ndarray] | None = None
    """``excess(params, states, errors) -> (n,)``: how far each step is beyond the
    constraint, in :attr:`unit` (<= 0 inside), from the states (n, nx) and the tracking
    errors (n, n_tracked); ``None`` with no constraint."""
    penalty_limit_description: str = ""
    """What the penalty's ``limit`` means, with its unit (optional)."""

    def __post_init__(self):
        _text("ReportMetric.penalty_limit_description", self.penalty_limit_description)
        if self.excess is None:
            if self.name or self.unit or self.description:
                raise ValueError("ReportMetric: a constraint (name, unit, description) "
                                 "needs its excess function; with none, leave all four "
                                 "unset")
            return
        _callable("ReportMetric.excess", self.excess)
        _label("ReportMetric.name", self.name)
        if not self.name.isidentifier():
            raise ValueError(f"ReportMetric.name must be a Python identifier, got "
                             f"{self.name!r}")
        _text("ReportMetric.unit", self.unit, empty=False)
        _text("ReportMetric.description", self.description, empty=False)

    @property
    def has_constraint(self) -> bool:
        """Whether the plant has a state constraint to report."""
        return self.excess is not None

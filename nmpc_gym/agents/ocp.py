"""Settings and assembly of the NMPC's optimal control problem for each plant.

The problem (solved by :mod:`nmpc_gym.agents.solver`) is eq. (1)-(4) of the paper in the
output-tracking form of Section 1::

    2 L_i = |g(x_i) - y_d,i|^2_Q + |x_i - x_d,i|^2_S + |u_i - u_r,i|^2_R + penalties
    2 Phi = |g(x_N) - y_d,N|^2_QN + |x_N - x_d,N|^2_SN + penalties

over ``N`` Euler steps of the sample time. The references come from the observation's
preview (``y_d`` and ``x_d``, by column name). ``u_r`` is the plant's *initial
approximation* (Sections 2-4, the spec's ``initial_input``) computed from the
controller's own nominal params and friction model, minus the estimated disturbance: the
flatness torques of the planned move plus friction compensation for the crane, the
reference robot's ``(v_r, omega_r)`` with friction compensation for the mobile robot,
gravity and friction compensation for the arm; where the spec says so (the arm) ``R``
weighs ``|u|^2`` as in eq. (1) instead of ``|u - u_r|^2``. The initial approximation
also starts every solve's first horizon.

:class:`NMPCSettings` holds horizon, weights, penalties and solver options, validated on
construction; :func:`settings_for` gives a plant's documented defaults (the tuning it
declares, :class:`~nmpc_gym.agents.tuning.PlantTuning`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from nmpc_gym.agents.records import OCPWeights, SolverOptions
from nmpc_gym.agents.solver import METHODS
from nmpc_gym.validation import check_bool, check_choice, check_int, check_number, check_numbers

__all__ = ["NMPCSettings", "settings_for"]


def _vec(name: str, value, n: int) -> tuple[float, ...]:
    """``n`` weights (a single number is one for all)."""
    vals = check_numbers(name, value, minimum=0.0)
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise ValueError(f"{name} needs {n} entries (or one for all), got {len(vals)}")
    return vals


#: The default relative cost tolerance of each method (``NMPCSettings.tol_cost``).
TOL_COST_DEFAULTS = {"gauss-newton": 1e-8, "cg": 1e-9, "gradient": 1e-9}


@dataclass(frozen=True)
class NMPCSettings:
    """NMPC settings; :func:`settings_for` gives a plant's documented defaults."""

    horizon: int = 10
    """N: number of prediction steps (the preview must hold N + 1 rows)."""
    method: str = "gauss-newton"
    """"gauss-newton" (default), "cg" (the paper's conjugate gradients) or "gradient"."""
    max_iterations: int = 20
    """Iteration cap per solve."""
    tol_grad: float = 1e-4
    """Stop when the projected gradient norm is below this."""
    tol_cost: float | None = None
    """Stop when an iteration decreases the cost (Gauss-Newton: or its model predicts a
    decrease) by less than this, relatively. None: the method's default,
    :data:`TOL_COST_DEFAULTS` (1e-8 for Gauss-Newton, whose last iterations of the crane's
    hardest problems otherwise polish the cost's eighth digit; 1e-9 for the first-order
    methods, for which it is the stall test)."""
    time_budget: float | None = None
    """Wall-time budget per solve [s] (None: no budget); the best iterate is returned."""
    levenberg: float = 1e-9
    """Initial Levenberg damping of the Gauss-Newton Hessian (relative to its largest
    diagonal entry at the solve's first iterate)."""
    output_weight: tuple[float, ...] = ()
    """Q: weights of the tracked output error (diagonal)."""
    terminal_output_weight: tuple[float, ...] = ()
    """Q_N."""
    state_weight: tuple[float, ...] = ()
    """S: weights of the state error against the state reference (diagonal)."""
    terminal_state_weight: tuple[float, ...] = ()
    """S_N."""
    input_weight: tuple[float, ...] = ()
    """R: weights of the deviation from the initial approximation u_r (diagonal)."""
    penalty_weight: float = 0.0
    """Weight of the state-constraint penalty (0: off)."""
    penalty_limit: float = 0.0
    """Limit of the state-constraint penalty (plant-specific meaning)."""
    friction_compensation: bool = True
    """Use the controller's friction model in the prediction model."""
    disturbance_compensation: bool = True
    """Use the estimated input disturbance in the prediction model."""

    ny: int = 0
    nx: int = 0
    nu: int = 2

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "horizon", check_int("horizon", self.horizon, minimum=1))
        check_choice("method", self.method, sorted(METHODS))
        # a defaulted tolerance follows the method (see replace)
        set_(self, "_tol_cost_given", self.tol_cost is not None)
        if self.tol_cost is None:
            set_(self, "tol_cost", TOL_COST_DEFAULTS[self.method])
        set_(self, "max_iterations", check_int("max_iterations", self.max_iterations, minimum=1))
        for name in ("tol_grad", "tol_cost", "levenberg", "penalty_weight", "penalty_limit"):
            set_(self, name, check_number(name, getattr(self, name), minimum=0.0))
        if self.time_budget is not None:
            set_(self, "time_budget", check_number("time_budget", self.time_budget,
                                                   minimum=0.0, exclusive_minimum=True))
        for name in ("ny", "nx", "nu"):
            set_(self, name, check_int(name, getattr(self, name), minimum=0))
        for name in ("friction_compensation", "disturbance_compensation"):
            set_(self, name, check_bool(name, getattr(self, name)))
        sizes = {
            "output_weight": self.ny, "terminal_output_weight": self.ny,
            "state_weight": self.nx, "terminal_state_weight": self.nx,
            "input_weight": self.nu,
        }
        for name, n in sizes.items():
            object.__setattr__(self, name, _vec(name, getattr(self, name), n))

    def replace(self, **changes) -> NMPCSettings:
        """A copy with some fields changed (validated); unknown names raise TypeError."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise TypeError(f"unknown NMPC settings {unknown}; known: {sorted(names)}")
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        if "tol_cost" not in changes and not self._tol_cost_given:
            values["tol_cost"] = None  # still the (possibly new) method's default
        values.update(changes)
        return type(self)(**values)

    def arrays(self) -> dict[str, np.ndarray]:
        """Weights as float64 arrays for the solver."""
        return {
            "q": np.array(self.output_weight),
            "qN": np.array(self.terminal_output_weight),
            "s": np.array(self.state_weight),
            "sN": np.array(self.terminal_state_weight),
            "r": np.array(self.input_weight),
            "pen": np.array([self.penalty_weight, self.penalty_limit]),
        }

    def weights(self) -> OCPWeights:
        """The weights as the solver's record (:class:`~nmpc_gym.agents.records.OCPWeights`,
        the arrays of :meth:`arrays`)."""
        w = self.arrays()
        return OCPWeights(w["q"], w["s"], w["r"], w["qN"], w["sN"], w["pen"])

    def solver_options(self, max_iterations: int | None = None) -> SolverOptions:
        """The solver's options (:class:`~nmpc_gym.agents.records.SolverOptions`): the
        method, ``max_iterations`` (default: the settings'), the tolerances and the
        Levenberg damping."""
        n = self.max_iterations if max_iterations is None else max_iterations
        return SolverOptions(METHODS[self.method], int(n), float(self.tol_grad),
                             float(self.tol_cost), float(self.levenberg))


def settings_for(plant, **overrides) -> NMPCSettings:
    """The default settings of ``plant`` (a registered name or spec), with overrides: the
    ``nmpc`` of the tuning the plant declares (:class:`~nmpc_gym.agents.tuning.PlantTuning`
    in its ``tuning.py``, checked against its sizes when it is registered).

    The arm's defaults: the paper's N = 10 at T = 25 ms; joint angles weighted 1e4
    (rad^-2), joint velocity errors 1, torques 1e-4 (N*m)^-2 on ``|u|^2`` (eq. 1); joint
    speeds beyond 7 rad/s penalised (the env terminates at 8). The crane's, at the paper's
    T = 2 ms: N = 10 (20 ms) is enough because the flatness torques of the planned move
    carry the motion and the NMPC only corrects; load position weighted 1e6 (m^-2),
    planned rope lengths 1e5 and rates 1e3 (chosen by ``nmpc-gym tune --stage
    weights``), torque deviations from the flatness torques
    1e2 (N*m)^-2; the pushing-rope margin L1^2 + L2^2 < 0.98 l^2 penalised. The mobile
    robot's: N = 10 at T = 20 ms; position weighted 1e4 (m^-2), heading error 30
    (rad^-2), speed deviations from the reference robot's 1. The state weights of all
    three were chosen by ``nmpc-gym tune --stage weights`` (the paper's were
    "experimentally chosen").

    Raises
    ------
    ValueError
        For an unknown plant or one that declares no tuning.
    """
    from nmpc_gym.plants.registry import plant_info

    info = plant_info(plant)
    if info.tuning is None:
        raise ValueError(f"plant {info.name!r} declares no tuning (register_plant(..., "
                         "tuning=PlantTuning(...))); pass settings")
    base = info.tuning.nmpc
    return base.replace(**overrides) if overrides else base

"""Settings and assembly of the NMPC's optimal control problem for each plant.

The problem (solved by :mod:`nmpc_gym.agents.solver`) is eq. (1)-(4) of the paper in the
output-tracking form of Section 1::

    2 L_i = |g(x_i) - y_d,i|^2_Q + |x_i - x_d,i|^2_S + |u_i - u_r,i|^2_R + penalties
    2 Phi = |g(x_N) - y_d,N|^2_QN + |x_N - x_d,N|^2_SN + penalties

over ``N`` Euler steps of the sample time. The references come from the observation's
preview (``y_d``, ``x_d`` and, for the crane, the flatness torques). ``u_r`` is zero for
the arm (``R |u|^2`` as in eq. 1; the small torque weight barely biases the optimum) and
the plant's *initial approximation* (Sections 2-4) for the others: the flatness torques
plus friction compensation for the crane, the reference robot's ``(v_r, omega_r)`` with
friction compensation for the mobile robot, each minus the estimated disturbance. The
initial approximation also starts every solve's first horizon (the arm's: gravity and
friction compensation at the initial state).

One settings dataclass per plant (:class:`ArmNMPCSettings`, :class:`CraneNMPCSettings`,
:class:`MobileRobotNMPCSettings`) holds horizon, weights, penalties and solver options;
all are validated on construction.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from nmpc_gym.agents.solver import METHODS

__all__ = [
    "ArmNMPCSettings",
    "CraneNMPCSettings",
    "MobileRobotNMPCSettings",
    "NMPCSettings",
    "settings_for",
]


def _vec(name: str, value, n: int) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} needs {n} entries (or one for all), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {arr}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class NMPCSettings:
    """Common NMPC settings; use a plant's subclass for its documented defaults."""

    horizon: int = 10
    """N: number of prediction steps (the preview must hold N + 1 rows)."""
    method: str = "gauss-newton"
    """"gauss-newton" (default), "cg" (the paper's conjugate gradients) or "gradient"."""
    max_iterations: int = 20
    """Iteration cap per solve."""
    tol_grad: float = 1e-4
    """Stop when the projected gradient norm is below this."""
    tol_cost: float = 1e-9
    """Stop when an iteration decreases the cost by less than this, relatively."""
    time_budget: float | None = None
    """Wall-time budget per solve [s] (None: no budget); the best iterate is returned."""
    levenberg: float = 1e-9
    """Initial Levenberg damping of the Gauss-Newton Hessian (relative to its largest
    diagonal entry)."""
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
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)):
            raise TypeError(f"horizon must be an int, got {self.horizon!r}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {self.method!r}")
        if (
            isinstance(self.max_iterations, bool)
            or not isinstance(self.max_iterations, (int, np.integer))
            or self.max_iterations < 1
        ):
            raise ValueError(f"max_iterations must be an int >= 1, got {self.max_iterations!r}")
        for name in ("tol_grad", "tol_cost", "levenberg", "penalty_weight", "penalty_limit"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.time_budget is not None and not (
            np.isfinite(self.time_budget) and self.time_budget > 0
        ):
            raise ValueError(f"time_budget must be None or > 0 seconds, got {self.time_budget}")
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


@dataclass(frozen=True)
class ArmNMPCSettings(NMPCSettings):
    """Arm: the paper's N = 10 at T = 25 ms; joint angles weighted 1e4 (rad^-2), joint
    velocity errors 10, torques 1e-4 (N*m)^-2 on ``|u|^2`` (eq. 1); joint speeds beyond
    7 rad/s penalised (the env terminates at 8)."""

    horizon: int = 10
    output_weight: tuple[float, ...] = (1e4, 1e4)
    terminal_output_weight: tuple[float, ...] = (1e4, 1e4)
    state_weight: tuple[float, ...] = (0.0, 0.0, 10.0, 10.0)
    terminal_state_weight: tuple[float, ...] = (0.0, 0.0, 10.0, 10.0)
    input_weight: tuple[float, ...] = (1e-4, 1e-4)
    penalty_weight: float = 1e3
    penalty_limit: float = 7.0
    ny: int = 2
    nx: int = 4


@dataclass(frozen=True)
class CraneNMPCSettings(NMPCSettings):
    """Crane at the paper's T = 2 ms: N = 10 (20 ms) is enough because the flatness
    torques of the planned move carry the motion and the NMPC only corrects; load position
    weighted 1e6 (m^-2), planned rope lengths 1e4 and rates 1e2, torque deviations from
    the flatness torques 1e2 (N*m)^-2; the pushing-rope margin L1^2 + L2^2 < 0.98 l^2
    penalised."""

    horizon: int = 10
    output_weight: tuple[float, ...] = (1e6, 1e6)
    terminal_output_weight: tuple[float, ...] = (1e6, 1e6)
    state_weight: tuple[float, ...] = (1e4, 1e4, 1e4, 1e2, 1e2, 1e2)
    terminal_state_weight: tuple[float, ...] = (1e4, 1e4, 1e4, 1e2, 1e2, 1e2)
    input_weight: tuple[float, ...] = (1e2, 1e2)
    penalty_weight: float = 1e4
    penalty_limit: float = 0.98
    ny: int = 2
    nx: int = 6


@dataclass(frozen=True)
class MobileRobotNMPCSettings(NMPCSettings):
    """Mobile robot: the paper's N = 10 at T = 20 ms; position weighted 1e4 (m^-2),
    heading error 1e2 (rad^-2), speed deviations from the reference robot's 1."""

    horizon: int = 10
    output_weight: tuple[float, ...] = (1e4, 1e4)
    terminal_output_weight: tuple[float, ...] = (1e4, 1e4)
    state_weight: tuple[float, ...] = (0.0, 0.0, 1e2)
    terminal_state_weight: tuple[float, ...] = (0.0, 0.0, 1e2)
    input_weight: tuple[float, ...] = (1.0, 1.0)
    ny: int = 2
    nx: int = 3


_SETTINGS = {
    "arm": ArmNMPCSettings,
    "crane": CraneNMPCSettings,
    "mobile_robot": MobileRobotNMPCSettings,
}


def settings_for(plant: str, **overrides) -> NMPCSettings:
    """The default settings of ``plant`` ("arm", "crane", "mobile_robot") with overrides."""
    if plant not in _SETTINGS:
        raise ValueError(f"unknown plant {plant!r}; known: {sorted(_SETTINGS)}")
    base = _SETTINGS[plant]()
    return base.replace(**overrides) if overrides else base

"""The initial estimate of the EKF's augmented state ``z = (x, d, [r,] [theta])``
(:mod:`nmpc_gym.agents.augmented`) from a first measurement, and the views of that state:
the disturbance models' orders (0, 1, 2 blocks of ``nu`` disturbance states) and the
split of ``z`` into ``(x_hat, d_hat, d_rate_hat)``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from nmpc_gym.agents.estimator_settings import DISTURBANCE_MODELS, _spec
from nmpc_gym.plants.spec import PlantSpec

__all__ = ["initial_estimate", "split_estimate"]

_ORDER = {"none": 0, "constant": 1, "constant_plus_linear": 2}


def _split(z: np.ndarray, nx: int, nu: int, order: int):
    d = z[nx : nx + nu].copy() if order >= 1 else np.zeros(nu)
    r = z[nx + nu : nx + 2 * nu].copy() if order == 2 else np.zeros(nu)
    return z[:nx].copy(), d, r


def _measurement_vector(spec: PlantSpec, y: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(y, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"y must be array-like of numbers, got {y!r}") from None
    if arr.shape != (spec.ny,):
        raise ValueError(f"y for plant {spec.name!r} must have shape ({spec.ny},), got "
                         f"{arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"y must be finite to initialise the estimate, got {arr}")
    return arr


def _initial_plant_state(spec: PlantSpec, y: ArrayLike, params, x_guess) -> np.ndarray:
    y = _measurement_vector(spec, y)
    guess = None
    if x_guess is not None:
        guess = np.asarray(x_guess, dtype=np.float64)
        if guess.shape != (spec.nx,) or not np.all(np.isfinite(guess)):
            raise ValueError(
                f"x_guess for plant {spec.name!r} must be {spec.nx} finite numbers "
                f"{spec.state_names}, got {x_guess!r}"
            )
    x = np.asarray(spec.estimation.estimate_state(spec.check_params(params), y, guess),
                   dtype=np.float64)
    if x.shape != (spec.nx,):
        raise ValueError(f"{spec.name}: estimate_state returned shape {x.shape}")
    return x


def initial_estimate(
    plant,
    y: ArrayLike,
    params=None,
    disturbance_model: str = "constant",
    x_guess: ArrayLike | None = None,
) -> np.ndarray:
    """The augmented ``z0`` from a first measurement ``y``, disturbance states zero.

    The plant part is the spec's ``estimate_state``: for the arm ``q = y``, ``dq = 0``
    (or the rates of ``x_guess``); for the crane ``L1``, ``dL1`` from ``y`` and ``L2``,
    ``dL2`` (not measured separately) from ``x_guess`` (e.g. the reference's planned
    lengths) when given, else ``L2`` from the rest geometry
    (:func:`~nmpc_gym.plants.crane.kinematics.crane_rest_split`) and ``dL2 = 0``; for the mobile
    robot the pose ``y``.

    Raises
    ------
    ValueError
        For an unknown plant or disturbance model, a measurement or guess of the wrong
        shape or non-finite, or a crane measurement without a rest geometry.
    """
    spec = _spec(plant)
    if disturbance_model not in DISTURBANCE_MODELS:
        raise ValueError(
            f"disturbance_model must be one of {DISTURBANCE_MODELS}, got {disturbance_model!r}"
        )
    x0 = _initial_plant_state(spec, y, params, x_guess)
    z0 = np.zeros(spec.nx + spec.nu * _ORDER[disturbance_model])
    z0[: spec.nx] = x0
    return z0


def split_estimate(
    plant, z: ArrayLike, disturbance_model: str = "constant"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x_hat, d_hat, d_rate_hat)`` of the augmented vector ``z`` (zeros for absent
    parts).

    Raises
    ------
    ValueError
        For an unknown plant or disturbance model, or ``z`` of the wrong length.
    """
    spec = _spec(plant)
    if disturbance_model not in DISTURBANCE_MODELS:
        raise ValueError(
            f"disturbance_model must be one of {DISTURBANCE_MODELS}, got {disturbance_model!r}"
        )
    z = np.asarray(z, dtype=np.float64)
    order = _ORDER[disturbance_model]
    n = spec.nx + spec.nu * order
    if z.shape != (n,):
        raise ValueError(
            f"z for plant {spec.name!r} with disturbance model {disturbance_model!r} must have "
            f"shape ({n},), got {z.shape}"
        )
    return _split(z, spec.nx, spec.nu, order)

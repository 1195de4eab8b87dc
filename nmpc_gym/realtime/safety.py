"""What the plant applies when the controller falls silent (the "safe action").

The plant holds the last command for ``hold_timeout`` samples; after that it applies
:func:`safe_action` every sample until commands arrive again. The safe input is computed
by the plant from its own (true) state and params, like a drive-level safety function of a
real machine would from its encoders. ``safe_mode="hold"`` (default) is the plant
description's ``safe_input`` (:mod:`nmpc_gym.plants.spec`); for the paper's plants:

- arm: ``tau = g(q) - K_d dq``, gravity held and the joints braked to rest
  (``K_d`` = :data:`nmpc_gym.plants.arm.model.ARM_BRAKE_GAINS` N*m*s/rad), like a holding brake;
- crane: the winch torques of the static rope tensions of the current configuration plus
  PD feedback of the winch coordinates towards their values where the safe action began
  (``nmpc_gym.plants.crane.model.CRANE_HOLD_GAINS``), within the torque limits: the load is held
  against the input disturbance;
- mobile robot: ``v = 0, omega = 0`` (stop).

``safe_mode="zero"`` is zero input (drives off). Zero torque is *not* safe for the arm
and the crane: both carry a load against gravity, so ``"hold"`` is the default. The
physical input is mapped to the action with :func:`nmpc_gym.scaling.input_to_action` and
clipped to [-1, 1] (the input limits).
"""

from __future__ import annotations

import numpy as np

from nmpc_gym.scaling import input_to_action

__all__ = ["safe_action", "safe_input"]


def safe_input(env, state: np.ndarray, mode: str = "hold", hold_state=None) -> np.ndarray:
    """The safe physical input for the plant ``env`` in ``state`` (see the module docstring).

    Parameters
    ----------
    env : TrackingEnv
        The unwrapped env (``env.unwrapped``); its true params are used (the plant side).
    state : ndarray
        The plant's state.
    mode : {"hold", "zero"}
        Which safe action.
    hold_state : ndarray, optional
        The state where the safe action began (what ``"hold"`` holds); default ``state``.

    Returns
    -------
    ndarray
        The input in the env's physical units, shape ``(nu,)``.

    Raises
    ------
    ValueError
        If ``mode`` is unknown or the state has the wrong shape.
    TypeError
        If ``env`` is not a tracking env.
    """
    if mode not in ("hold", "zero"):
        raise ValueError(f"safe mode must be 'hold' or 'zero', got {mode!r}")
    spec = getattr(env, "plant_spec", None)
    if spec is None:
        raise TypeError(f"no safe action is defined for {type(env).__name__}")
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (spec.nx,):
        raise ValueError(f"state must have shape ({spec.nx},), got {x.shape}")
    if mode == "zero":
        return np.zeros(spec.nu)
    return np.asarray(spec.safety.safe_input(env.params, x, hold_state), dtype=np.float64)


def safe_action(env, state: np.ndarray, mode: str = "hold", hold_state=None) -> np.ndarray:
    """:func:`safe_input` as a normalised action in [-1, 1] (float64, shape ``(nu,)``)."""
    u = safe_input(env, state, mode, hold_state)
    return np.clip(input_to_action(u, env.u_low, env.u_high), -1.0, 1.0)

"""What the plant applies when the controller falls silent (the "safe action").

The plant holds the last command for ``hold_timeout`` samples; after that it applies
:func:`safe_action` every sample until commands arrive again. The safe input is computed
by the plant from its own (true) state, like a drive-level safety function of a real
machine would from its encoders. In physical units, per env and ``safe_mode``:

================  ===============================================  ======================
env               ``"hold"`` (default)                             ``"zero"``
================  ===============================================  ======================
arm               ``tau = g(q) - K_d dq``: gravity held, joints    ``tau = 0`` (drives
                  braked to rest (``K_d`` = :data:`ARM_BRAKE_GAINS`   off: the arm falls
                  N*m*s/rad), like a holding brake                 under gravity)
crane             ``u = static_input(x)``: the winch torques of    ``u = 0`` (the load
                  the static rope tensions of the current          drops and the ropes
                  configuration; the load is held, the winch       pay out)
                  friction stops the ropes
mobile robot      ``v = 0, omega = 0`` (stop)                      the same
================  ===============================================  ======================

Zero torque is *not* safe for the arm and the crane: both carry a load against gravity,
so ``"hold"`` is the default. The physical input is mapped to the action with
:func:`nmpc_gym.scaling.input_to_action` and clipped to [-1, 1] (the input limits).
"""

from __future__ import annotations

import numpy as np

from nmpc_gym.scaling import input_to_action

__all__ = ["ARM_BRAKE_GAINS", "safe_action", "safe_input"]

#: Joint damping of the arm's "hold" safe action [N*m*s/rad].
ARM_BRAKE_GAINS = np.array([30.0, 12.0])


def safe_input(env, state: np.ndarray, mode: str = "hold") -> np.ndarray:
    """The safe physical input for the plant ``env`` in ``state`` (see the module docstring).

    Parameters
    ----------
    env : TrackingEnv
        The unwrapped env (``env.unwrapped``).
    state : ndarray
        The plant's state.
    mode : {"hold", "zero"}
        Which safe action.

    Returns
    -------
    ndarray
        The input in the env's physical units, shape ``(nu,)``.

    Raises
    ------
    ValueError
        If ``mode`` is unknown or the state has the wrong shape.
    TypeError
        If ``env`` is not one of nmpc_gym's envs.
    """
    if mode not in ("hold", "zero"):
        raise ValueError(f"safe mode must be 'hold' or 'zero', got {mode!r}")
    name = type(env).__name__
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (env.model.nx,):
        raise ValueError(f"state must have shape ({env.model.nx},), got {x.shape}")
    if name == "MobileRobotEnv" or mode == "zero":
        return np.zeros(env.model.nu)
    if name == "ArmEnv":
        return env.model.gravity(x[:2]) - ARM_BRAKE_GAINS * x[2:]
    if name == "CraneEnv":
        return np.asarray(env.model.static_input(x), dtype=np.float64)
    raise TypeError(f"no safe action is defined for {name}")


def safe_action(env, state: np.ndarray, mode: str = "hold") -> np.ndarray:
    """:func:`safe_input` as a normalised action in [-1, 1] (float64, shape ``(nu,)``)."""
    u = safe_input(env, state, mode)
    return np.clip(input_to_action(u, env.u_low, env.u_high), -1.0, 1.0)

"""``nmpc_gym/Arm-v0``: the 2-DOF robot arm of Section 2 tracking a periodic joint path."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from nmpc_gym._numba import bind
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec
from nmpc_gym.plants.arm.features import arm_feature_names, arm_features
from nmpc_gym.plants.arm.model import ArmModel, _arm_safe_input_kernel
from nmpc_gym.plants.arm.reference import ArmPath

__all__ = ["ArmEnv"]

#: The start offsets' bounds: ``q0 = q_d(0) + U(-0.05, 0.05)`` [rad], as ``low`` and
#: ``high - low`` (numpy's uniform is ``low + (high - low) * u``).
_START_LOW = -0.05
_START_SPAN = 0.05 - (-0.05)


class ArmEnv(TrackingEnv):
    """Two-link planar arm, eq. (5)-(6), with joint friction (17)-(18), an input
    disturbance and encoder noise, tracking a periodic joint path.

    ## Dynamics
    ``H(q) ddq + h(q, dq) + h_f(dq) = tau + d`` with the paper's parameters
    (:class:`~nmpc_gym.plants.arm.model.ArmParams`), integrated by RK4 with ``substeps`` (default 5)
    steps per sample ``dt = 0.025`` s, torque held over the sample.

    ## Action
    ``action="residual"``: ``a`` is added (half the input range per unit) to the nominal
    model's feedforward (``feedforward_params``); ``control_steps`` holds an action for
    that many samples (see :mod:`nmpc_gym.envs.base`). Plain (default):
    ``Box(-1, 1, (2,), float32)`` mapped linearly (``nmpc_gym.scaling``) to the torques
    ``u_low = (-200, -100)`` .. ``u_high = (200, 100)`` N*m; actions outside [-1, 1] are clipped.

    ## Observation (float32)
    | index     | meaning                                                  |
    |-----------|----------------------------------------------------------|
    | 0, 1      | measured q1, q2 [rad] (noise std 5e-4 rad)               |
    | 2 ...     | preview: rows for steps k .. k+P-1 of (q1_d, q2_d, dq1_d, dq2_d, ddq1_d, ddq2_d) |
    | then      | features (``observation="relative"``, the default; ``feature_names``): errors to the preview, dq_d, ddq_d, a filtered velocity estimate, sin/cos q, the previous action |
    Velocities are not measured. ``P = preview_steps`` (default 11).

    ## Reward
    Dense and bounded (``reward="dense"``, see :mod:`nmpc_gym.envs.base`):
    ``0.5 max(0, 1 - |r| / 20) + 0.5 exp(-|r|^2) - 0.01 |a|^2 / 2`` with
    ``r = e / reward_scale`` (default the error scale 0.05 rad), ``e = q - q_d``; no
    termination penalty. ``reward="cost"``: the first release's ``-min(|s|^2 + 0.01 |a|^2,
    10)`` with ``s = e / 0.05 rad`` and ``-10 * 400`` on a termination.
    ``info["cost"]`` is ``|s|^2 + 0.01 |a|^2`` either way.

    ## Disturbance and friction
    ``d(t) = d0 + d1 t + w``: ``|d0| <= (5, 2)`` N*m, ``|d1| <= (0.5, 0.2)`` N*m/s,
    ``std(w) = (0.5, 0.2)`` N*m (times ``disturbance_scale``). Friction:
    :func:`~nmpc_gym.plants.arm.model.default_arm_friction`.

    ## Episode
    Starts near the path at rest (``q = q_d(0) + U(-0.05, 0.05)``, ``dq = 0``); the path
    is the default :class:`~nmpc_gym.plants.arm.reference.ArmPath` or, with
    ``reference_randomization=True`` (default), a random variant drawn from the seed.
    Terminates with ``info["termination"] = "joint_speed_limit"`` when ``|dq_j| > 8``
    rad/s (``speed_limit``). Registered with ``max_episode_steps=400`` (10 s).

    ## Arguments
    ``gym.make("nmpc_gym/Arm-v0", render_mode=None, params=None, friction=True,
    disturbance=True, measurement_noise=True, disturbance_scale=1.0, noise_scale=1.0,
    preview_steps=11, reference_randomization=True, substeps=None)``; ``params`` is the
    plant's :class:`ArmParams`; ``friction`` is ``True`` or ``DEFAULT`` (the plant's
    documented friction),
    ``False`` or ``None`` (none), or a friction model (``LinearFrictionParams``,
    ``TakagiSugenoFriction``) the plant then has. The numeric options are bounded
    (``disturbance_scale`` and ``noise_scale`` at most 1e6, ``preview_steps`` and
    ``control_steps`` at most the episode's samples, ...; see :mod:`nmpc_gym.envs.base`).

    ## Reset options
    ``state`` (x0 = (q1, q2, dq1, dq2)), ``reference`` (an ``ArmPath``), ``disturbance``
    (``{"offset": d0, "slope": d1}``).

    ## Version history
    v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 40}
    plant = "arm"
    # the reset draws from np_random only and an ArmPath never changes: replayed seeded
    # resets restore the first one's outcome (TrackingEnv.reset_cache)
    reset_cache = True
    feature_kernel = staticmethod(arm_features)
    feature_names_of = staticmethod(arm_feature_names)
    velocity_filter_tau = 0.05
    dt = 0.025
    default_episode_steps = 400
    default_substeps = 5
    measurement_std = np.array([5e-4, 5e-4])
    disturbance_spec = DisturbanceSpec((5.0, 2.0), (0.5, 0.2), (0.5, 0.2))
    error_scale = np.array([0.05, 0.05])
    speed_limit = 8.0

    def _make_model(self, params):
        return ArmModel(params)

    def _reference_class(self):
        return ArmPath

    def _new_reference(self, options):
        if "reference" in options:
            ref = options["reference"]
            if not isinstance(ref, ArmPath):
                raise ValueError(f"reset option 'reference' must be an ArmPath, got {ref!r}")
            return ref
        if self.reference_randomization:
            return ArmPath.random(self.np_random)
        return ArmPath()

    def _initial_state(self, reference, row0):
        # the draws and the arithmetic of np_random.uniform(-0.05, 0.05, size=2)
        x0 = np.zeros(4)
        x0[:2] = row0[:2] + (_START_LOW + _START_SPAN * self.np_random.random(2))
        return x0

    def _hold_input(self, x0, options):
        # the plant's safe input (_arm_safe_input) without its checks: x0 is finite,
        # drawn here or checked as the reset option 'state'
        fn = self._bound.get("safe_input")
        if fn is None:
            fn = self._bound["safe_input"] = bind(_arm_safe_input_kernel, x0, self._p,
                                                  label=self.plant_spec.name)
        return fn(x0, self._p)

    def _status_limits(self):
        return (self.speed_limit,)

    def _draw(self):
        from nmpc_gym.plants.arm.drawing import draw_arm

        reach = self.params.l1 + self.params.l2
        r = self._get_renderer((-1.1 * reach, 1.1 * reach, -1.1 * reach, 1.1 * reach), "Arm-v0")
        row = self._reference_rows(self._k, 1)[0]
        return draw_arm(
            r, self.state[:2], self.params.l1, self.params.l2, q_ref=row[:2], time=self.time
        )

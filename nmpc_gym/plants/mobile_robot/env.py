"""``nmpc_gym/MobileRobot-v0``: the wheeled mobile robot of Section 4 following a
reference robot."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from nmpc_gym._random import uniform
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec
from nmpc_gym.plants.mobile_robot.features import mobile_robot_feature_names, mobile_robot_features
from nmpc_gym.plants.mobile_robot.model import MobileRobotModel
from nmpc_gym.plants.mobile_robot.reference import ReferenceRobot

__all__ = ["MobileRobotEnv"]

#: Bounds (low, high) of the uniform offset of the initial pose from the reference's
#: (x, y, theta).
_START_OFFSET = ((-0.05, -0.05, -0.1), (0.05, 0.05, 0.1))


class MobileRobotEnv(TrackingEnv):
    """Unicycle kinematics ``f_c(x, u) = (u1 cos x3, u1 sin x3, u2)`` with input
    disturbance, drive friction and pose noise, following a reference robot.

    ## Dynamics
    With ``w = u + d`` the robot moves with ``w - clip(h_f(w), min(0, w), max(0, w))``
    (:func:`~nmpc_gym.plants.mobile_robot.model.robot_realised_input`), RK4 with ``substeps``
    (default 2) steps per sample ``dt = 0.02`` s.

    ## Action
    ``action="residual"``: ``a`` is added (half the input range per unit) to the nominal
    model's feedforward (``feedforward_params``); ``control_steps`` holds an action for
    that many samples (see :mod:`nmpc_gym.envs.base`). Plain (default):
    ``Box(-1, 1, (2,), float32)`` mapped to ``u_low = (-1, -2)`` .. ``u_high = (1, 2)``
    (v [m/s], omega [rad/s]).

    ## Observation (float32)
    | index  | meaning                                                            |
    |--------|--------------------------------------------------------------------|
    | 0..2   | measured pose x, y [m], theta [rad] (noise std 5 mm, 5 mm, 5 mrad)  |
    | 3 ...  | preview: rows for steps k .. k+P-1 of (x_r, y_r, theta_r, v_r, omega_r) |
    | then      | features (``observation="relative"``, the default; ``feature_names``): body-frame position and heading errors to the preview, (v_r, omega_r), a filtered body-frame velocity estimate, the previous action |
    Headings are not wrapped (the reference heading is continuous).

    ## Reward
    Dense and bounded (``reward="dense"``, see :mod:`nmpc_gym.envs.base`):
    ``0.5 max(0, 1 - |r| / 20) + 0.5 exp(-|r|^2) - 0.01 |a|^2 / 2`` with
    ``r = e / reward_scale`` (default the error scale 0.05 m), ``e = (x - x_r, y - y_r)``; no
    termination penalty. ``reward="cost"``: the first release's ``-min(|s|^2 + 0.01 |a|^2,
    10)`` with ``s = e / 0.05 m`` and ``-10 * 1000`` on a termination.
    ``info["cost"]`` is ``|s|^2 + 0.01 |a|^2`` either way.

    ## Disturbance and friction
    "Constant plus linear" input disturbance with white noise: ``|d0| <= (0.05, 0.1)``,
    ``|d1| <= (0.005, 0.01)`` per s, ``std(w) = (0.01, 0.02)`` (m/s, rad/s).
    Friction: :func:`~nmpc_gym.plants.mobile_robot.model.default_drive_friction`.

    ## Episode
    The reference robot (:class:`~nmpc_gym.plants.mobile_robot.reference.ReferenceRobot`, random
    profile with ``reference_randomization=True``) starts at the origin; the robot starts
    at rest near it (offsets ``U(-0.05, 0.05)`` m and ``U(-0.1, 0.1)`` rad).
    Terminates with ``"reference_lost"`` when the position error exceeds
    ``max_position_error = 1.0`` m. Registered with ``max_episode_steps=1000`` (20 s).

    ## Arguments and reset options
    As for every nmpc_gym env (see ``ArmEnv``); ``params`` is a ``MobileRobotParams``;
    the reset option ``reference`` takes a ``ReferenceRobot``.

    ## Version history
    v0: initial release.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    plant = "mobile_robot"
    feature_kernel = staticmethod(mobile_robot_features)
    feature_names_of = staticmethod(mobile_robot_feature_names)
    velocity_filter_tau = 0.1
    dt = 0.02
    default_episode_steps = 1000
    default_substeps = 2
    measurement_std = np.array([0.005, 0.005, 0.005])
    disturbance_spec = DisturbanceSpec((0.05, 0.1), (0.005, 0.01), (0.01, 0.02))
    error_scale = np.array([0.05, 0.05])
    max_position_error = 1.0
    max_tracking_error = max_position_error

    def _make_model(self, params):
        return MobileRobotModel(params)

    def _reference_class(self):
        return ReferenceRobot

    # The reference robot's positions are sums over quadrature panels kept as the table
    # grows, so rows computed in other chunks differ in the last bits: the table keeps the
    # first size and the growth it had before resets sampled fewer rows and tables grew in
    # 256-row steps (seeded episodes unchanged).
    reset_rows = 128

    def _table_growth(self, rows: int, needed: int) -> int:
        return max(rows, needed, 256)  # the table's size doubles, as it did (see above)

    def _new_reference(self, options):
        if "reference" in options:
            ref = options["reference"]
            if not isinstance(ref, ReferenceRobot):
                raise ValueError(f"reset option 'reference' must be a ReferenceRobot, got {ref!r}")
            return ref
        if self.reference_randomization:
            return ReferenceRobot.random(self.np_random)
        return ReferenceRobot()

    def _initial_state(self, reference, row0):
        return row0[:3] + uniform(self.np_random, *_START_OFFSET)

    def _draw(self):
        from nmpc_gym.plants.mobile_robot.drawing import draw_mobile_robot

        r = self._get_renderer((-2.0, 2.0, -2.0, 2.0), "MobileRobot-v0")
        r.set_view(self.state[:2], 2.0)
        k = self._k
        ref_trail = self._ref_table[: k + 1, :2]
        row = self._reference_rows(k, 1)[0]
        return draw_mobile_robot(
            r, self.state, ref_pose=row[:3], ref_trail=ref_trail, time=self.time
        )

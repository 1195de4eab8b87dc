"""``nmpc_gym/MobileRobot-v0``: the wheeled mobile robot of Section 4 following a
reference robot."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from numba import njit

from nmpc_gym.envs._kernels import all_finite, begin_step, finish_step, unpack
from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec
from nmpc_gym.models.mobile_robot import (
    MobileRobotModel,
    MobileRobotParams,
    default_drive_friction,
    robot_plant_step,
    robot_realised_input,
)
from nmpc_gym.references.mobile_robot import ReferenceRobot

__all__ = ["MobileRobotEnv"]


@njit(cache=True)
def robot_env_step(x, a, z_block, z_row, k, table, static, fp):
    """One env step in one compiled call (see ``nmpc_gym.envs._kernels``)."""
    z = z_block[z_row]
    cfg, dt, n_sub, preview, noise_std, limits, p = unpack(static, 3, 1)
    ac, u, d, ua = begin_step(a, z, k * dt, cfg)
    xn = robot_plant_step(x, ua, p, fp, dt, n_sub)
    code = 0
    if not all_finite(xn):
        code = 2
        xn = x.copy()
    else:
        ex = xn[0] - table[k + 1, 0]
        ey = xn[1] - table[k + 1, 1]
        if ex * ex + ey * ey > limits[0] * limits[0]:
            code = 1
    fr = ua - robot_realised_input(ua, fp)
    return finish_step(xn, u, d, fr, xn[:2], xn, code, ac, z, k, cfg, noise_std, table, preview)


class MobileRobotEnv(TrackingEnv):
    """Unicycle kinematics ``f_c(x, u) = (u1 cos x3, u1 sin x3, u2)`` with input
    disturbance, drive friction and pose noise, following a reference robot.

    ## Dynamics
    With ``w = u + d`` the robot moves with ``w - sat(h_f(w), |w|)``
    (:func:`~nmpc_gym.models.mobile_robot.robot_realised_input`), RK4 with ``substeps``
    (default 2) steps per sample ``dt = 0.02`` s.

    ## Action
    ``Box(-1, 1, (2,), float32)`` mapped to ``u_low = (-1, -2)`` .. ``u_high = (1, 2)``
    (v [m/s], omega [rad/s]).

    ## Observation (float32)
    | index  | meaning                                                            |
    |--------|--------------------------------------------------------------------|
    | 0..2   | measured pose x, y [m], theta [rad] (noise std 5 mm, 5 mm, 5 mrad)  |
    | 3 ...  | preview: rows for steps k .. k+P-1 of (x_r, y_r, theta_r, v_r, omega_r) |
    Headings are not wrapped (the reference heading is continuous).

    ## Reward
    ``-min(|e / 0.05 m|^2 + 0.01 |a|^2, 10)`` with ``e = (x - x_r, y - y_r)``; a termination
    adds ``-10 * 1000``.

    ## Disturbance and friction
    "Constant plus linear" input disturbance with white noise: ``|d0| <= (0.05, 0.1)``,
    ``|d1| <= (0.005, 0.01)`` per s, ``std(w) = (0.01, 0.02)`` (m/s, rad/s).
    Friction: :func:`~nmpc_gym.models.mobile_robot.default_drive_friction`.

    ## Episode
    The reference robot (:class:`~nmpc_gym.references.mobile_robot.ReferenceRobot`, random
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
    dt = 0.02
    default_episode_steps = 1000
    default_substeps = 2
    u_low = np.array([-1.0, -2.0])
    u_high = np.array([1.0, 2.0])
    measurement_std = np.array([0.005, 0.005, 0.005])
    disturbance_spec = DisturbanceSpec((0.05, 0.1), (0.005, 0.01), (0.01, 0.02))
    error_scale = np.array([0.05, 0.05])
    max_position_error = 1.0
    termination_reasons = ("reference_lost", "numerical_divergence")
    _step_kernel = staticmethod(robot_env_step)

    def _make_model(self, params):
        if params is not None and not isinstance(params, MobileRobotParams):
            raise TypeError(f"params must be a MobileRobotParams, got {type(params).__name__}")
        return MobileRobotModel(params)

    def _default_friction(self):
        return default_drive_friction()

    def _reference_class(self):
        return ReferenceRobot

    def _new_reference(self, options):
        if "reference" in options:
            ref = options["reference"]
            if not isinstance(ref, ReferenceRobot):
                raise ValueError(f"reset option 'reference' must be a ReferenceRobot, got {ref!r}")
            return ref
        if self.reference_randomization:
            return ReferenceRobot.random(self.np_random)
        return ReferenceRobot()

    def _initial_state(self, reference):
        start = reference.sample(0.0)[0, :3]
        off = self.np_random.uniform([-0.05, -0.05, -0.1], [0.05, 0.05, 0.1])
        return start + off

    def _kernel_limits(self):
        return (self.max_position_error,)

    def _friction_acting(self, x, u_applied):
        return u_applied - robot_realised_input(u_applied, self._fp)

    def _tracked(self, x):
        return x[:2]

    def _termination(self, x, u_applied, row):
        if np.hypot(x[0] - row[0], x[1] - row[1]) > self.max_position_error:
            return "reference_lost"
        return None

    def _draw(self):
        from nmpc_gym.envs.rendering import draw_mobile_robot

        r = self._get_renderer((-2.0, 2.0, -2.0, 2.0), "MobileRobot-v0")
        r.set_view(self.state[:2], 2.0)
        k = self._k
        ref_trail = self._ref_table[: k + 1, :2]
        row = self._reference_rows(k, 1)[0]
        return draw_mobile_robot(
            r, self.state, ref_pose=row[:3], ref_trail=ref_trail, time=self.time
        )

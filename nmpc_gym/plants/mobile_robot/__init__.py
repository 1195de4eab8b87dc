"""The paper's wheeled mobile robot (section 4.3): a differential drive with wheel-speed
friction, its pose measured, a reference robot to follow.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``. Importing this package registers the plant ``"mobile_robot"``.
"""

from nmpc_gym.plants.mobile_robot.model import (
    MOBILE_ROBOT_SPEC,
    MobileRobotModel,
    MobileRobotParams,
)
from nmpc_gym.plants.spec import register_plant

register_plant(MOBILE_ROBOT_SPEC)

__all__ = ["MOBILE_ROBOT_SPEC", "MobileRobotModel", "MobileRobotParams"]

"""Plant physics shared by the simulators and the controllers.

Each plant is described once by a :class:`~nmpc_gym.models.spec.PlantSpec` (params,
names, limits, compiled kernels with friction, defaults); importing this package
registers the paper's three plants as ``"arm"``, ``"crane"`` and ``"mobile_robot"``.
"""

from nmpc_gym.models.arm import ARM_SPEC, ArmModel, ArmParams
from nmpc_gym.models.crane import CRANE_SPEC, CraneModel, CraneParams
from nmpc_gym.models.friction import LinearFrictionParams, TakagiSugenoFriction
from nmpc_gym.models.mobile_robot import MOBILE_ROBOT_SPEC, MobileRobotModel, MobileRobotParams
from nmpc_gym.models.spec import PlantKernels, PlantSpec, get_plant, plant_names, register_plant

for _spec in (ARM_SPEC, CRANE_SPEC, MOBILE_ROBOT_SPEC):
    register_plant(_spec)

__all__ = [
    "ARM_SPEC",
    "CRANE_SPEC",
    "MOBILE_ROBOT_SPEC",
    "ArmModel",
    "ArmParams",
    "CraneModel",
    "CraneParams",
    "LinearFrictionParams",
    "MobileRobotModel",
    "MobileRobotParams",
    "PlantKernels",
    "PlantSpec",
    "TakagiSugenoFriction",
    "get_plant",
    "plant_names",
    "register_plant",
]

"""The paper's 2-DOF planar robot arm (section 4.1): two links driven by joint motors,
Coulomb + viscous joint friction, encoders on both joints, a periodic joint-space path.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``. Importing this package registers the plant ``"arm"``.
"""

from nmpc_gym.plants.arm.model import ARM_SPEC, ArmModel, ArmParams
from nmpc_gym.plants.spec import register_plant

register_plant(ARM_SPEC)

__all__ = ["ARM_SPEC", "ArmModel", "ArmParams"]

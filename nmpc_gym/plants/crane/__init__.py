"""The paper's small 2D cable crane (section 4.2): a load on three ropes, two winches,
winch friction, rope lengths and rates measured, flatness-based moves of the load.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``. Importing this package registers the plant ``"crane"``.
"""

from nmpc_gym.plants.crane.model import CRANE_SPEC, CraneModel, CraneParams
from nmpc_gym.plants.spec import register_plant

register_plant(CRANE_SPEC)

__all__ = ["CRANE_SPEC", "CraneModel", "CraneParams"]

"""The plants: one package per plant (``nmpc_gym.plants.<name>``), each registering its
description (:class:`~nmpc_gym.plants.spec.PlantSpec`) when imported.

The machinery (envs, controllers, estimator, evaluation) finds a plant by name with
:func:`get_plant`: a registered plant, else a subpackage of this package of that name,
imported on first use. A plant written outside the package registers itself the same way
(``examples/pendulum.py``).
"""

from nmpc_gym.plants.spec import (
    DEFAULT,
    PlantKernels,
    PlantSpec,
    get_plant,
    plant_names,
    register_plant,
)

__all__ = ["DEFAULT", "PlantKernels", "PlantSpec", "get_plant", "plant_names", "register_plant"]

"""The plants: one package per plant (``nmpc_gym.plants.<name>``), each declaring, once,
its description (:class:`~nmpc_gym.plants.spec.PlantSpec`) and what it offers (its
Gymnasium env, classical baseline, episode figure, mismatch scenario, robustness sweeps,
NMPC + EKF tuning and training estimates) with :func:`register_plant` when imported
(:mod:`nmpc_gym.plants.registry`).

The machinery (envs, controllers, estimator, evaluation) finds a plant by name with
:func:`get_plant` (its spec) and :func:`plant_info` (everything it declared): a
registered plant, else a subpackage of this package of that name, imported on first use.
A plant written outside the package declares itself the same way
(``examples/pendulum.py``); one installed as a separate distribution names its module
in the entry-point group ``nmpc_gym.plants``.

Importing this package is cheap: the spec's names (:class:`PlantSpec`, ...) and its
parts' (:class:`Signal`, ...) are imported from :mod:`nmpc_gym.plants.spec` and
:mod:`nmpc_gym.plants.parts` (numba) on first use.
"""

import importlib

from nmpc_gym.plants.offers import Baseline, Mismatch, PlantEnv, PlantInfo, Sweep, Training
from nmpc_gym.plants.registry import get_plant, plant_info, plant_names, register_plant

#: The lazily imported names, by the module that holds them.
_LAZY_NAMES = {
    "spec": ("DEFAULT", "PlantKernels", "PlantSpec"),
    "parts": ("Estimation", "Feedforward", "ReportMetric", "Safety", "Signal", "Signals"),
}

__all__ = ["DEFAULT", "Baseline", "Estimation", "Feedforward", "Mismatch", "PlantEnv",
           "PlantInfo", "PlantKernels", "PlantSpec", "ReportMetric", "Safety", "Signal",
           "Signals", "Sweep", "Training", "get_plant", "plant_info", "plant_names",
           "register_plant"]


def __getattr__(name: str):
    """The names of :mod:`nmpc_gym.plants.spec` and :mod:`nmpc_gym.plants.parts`,
    imported on first use."""
    for module, names in _LAZY_NAMES.items():
        if name in names:
            return getattr(importlib.import_module(f"nmpc_gym.plants.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

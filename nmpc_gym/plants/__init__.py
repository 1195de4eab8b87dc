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

Importing this package is cheap: the spec's names (:class:`PlantSpec`, ...) are
imported from :mod:`nmpc_gym.plants.spec` (numba) on first use.
"""

from nmpc_gym.plants.registry import (
    Baseline,
    Mismatch,
    PlantEnv,
    PlantInfo,
    Sweep,
    Training,
    get_plant,
    plant_info,
    plant_names,
    register_plant,
)

_SPEC_NAMES = ("DEFAULT", "Estimation", "Feedforward", "PlantKernels", "PlantSpec",
               "ReportMetric", "Safety", "Signal", "Signals")

__all__ = ["DEFAULT", "Baseline", "Estimation", "Feedforward", "Mismatch", "PlantEnv",
           "PlantInfo", "PlantKernels", "PlantSpec", "ReportMetric", "Safety", "Signal",
           "Signals", "Sweep", "Training", "get_plant", "plant_info", "plant_names",
           "register_plant"]


def __getattr__(name: str):
    """The names of :mod:`nmpc_gym.plants.spec`, imported on first use."""
    if name in _SPEC_NAMES:
        from nmpc_gym.plants import spec

        return getattr(spec, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""The paper's 2-DOF planar robot arm (section 4.1): two links driven by joint motors,
Coulomb + viscous joint friction, encoders on both joints, a periodic joint-space path.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``, ``plots`` (its episode figure), ``scenarios`` (its
mismatch, unmodelled effect and sweeps), ``tuning`` (its NMPC + EKF defaults). Importing
this package declares the plant ``"arm"``
(:func:`~nmpc_gym.plants.registry.register_plant`); the heavy parts are named lazily, so
the import is cheap (no numba).
"""

from nmpc_gym.plants.arm.scenarios import MISMATCH, SWEEPS, UNMODELLED
from nmpc_gym.plants.offers import Baseline, PlantEnv, Training
from nmpc_gym.plants.registry import register_plant

__all__ = ["ARM_SPEC", "ArmModel", "ArmParams"]

register_plant(
    "nmpc_gym.plants.arm.model:ARM_SPEC", name="arm",
    env=PlantEnv("nmpc_gym/Arm-v0", "nmpc_gym.plants.arm.env:ArmEnv", max_episode_steps=400),
    baseline=Baseline("computed-torque-pd",
                      "nmpc_gym.plants.arm.baseline:ComputedTorquePD.for_env"),
    plot="nmpc_gym.plants.arm.plots:plot_arm",
    mismatch=MISMATCH,
    sweeps=SWEEPS,
    unmodelled=UNMODELLED,
    tuning="nmpc_gym.plants.arm.tuning:TUNING",
    training=Training(episode_steps=400, steps_per_s={"ppo": 1400.0, "sac": 250.0, "td3": 400.0},
                      zoo=("ppo", "ppo-residual", "sac", "td3", "ppo-stack")),
)


def __getattr__(name: str):
    """The model's names, imported on first use:
    ``ARM_SPEC``, ``ArmModel``, ``ArmParams``."""
    if name in __all__:
        from nmpc_gym.plants.arm import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

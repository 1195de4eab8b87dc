"""The paper's wheeled mobile robot (section 4.3): a differential drive with wheel-speed
friction, its pose measured, a reference robot to follow.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``, ``plots`` (its episode figure), ``tuning`` (its NMPC +
EKF defaults), ``scenarios`` (its ``unmodelled`` effect). Importing this package declares
the plant ``"mobile_robot"`` (:func:`~nmpc_gym.plants.registry.register_plant`); the heavy
parts are named lazily, so the import is cheap (no numba). Its ``mismatch`` is the
friction alone (its params, axle length and wheel radius, do not enter its kinematics): it
declares no parameter change and no sweep of its own.
"""

from nmpc_gym.plants.mobile_robot.scenarios import UNMODELLED
from nmpc_gym.plants.offers import Baseline, PlantEnv, Training
from nmpc_gym.plants.registry import register_plant

__all__ = ["MOBILE_ROBOT_SPEC", "MobileRobotModel", "MobileRobotParams"]

register_plant(
    "nmpc_gym.plants.mobile_robot.model:MOBILE_ROBOT_SPEC", name="mobile_robot",
    env=PlantEnv("nmpc_gym/MobileRobot-v0",
                 "nmpc_gym.plants.mobile_robot.env:MobileRobotEnv", max_episode_steps=1000),
    baseline=Baseline("kanayama",
                      "nmpc_gym.plants.mobile_robot.baseline:ReferenceFeedforward.for_env"),
    plot="nmpc_gym.plants.mobile_robot.plots:plot_mobile_robot",
    tuning="nmpc_gym.plants.mobile_robot.tuning:TUNING",
    training=Training(episode_steps=1000,
                      steps_per_s={"ppo": 1200.0, "sac": 250.0, "td3": 400.0},
                      zoo=("ppo", "ppo-residual", "sac", "td3")),
    unmodelled=UNMODELLED,
)


def __getattr__(name: str):
    """The model's names, imported on first use:
    ``MOBILE_ROBOT_SPEC``, ``MobileRobotModel``, ``MobileRobotParams``."""
    if name in __all__:
        from nmpc_gym.plants.mobile_robot import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

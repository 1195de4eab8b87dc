"""Gymnasium environments: the shared :class:`TrackingEnv` machinery and the paper's three
plants (``ArmEnv``, ``CraneEnv``, ``MobileRobotEnv``). A new plant subclasses
:class:`TrackingEnv` with its registered plant description (see ``examples/pendulum.py``).
"""

from nmpc_gym.envs.base import TrackingEnv
from nmpc_gym.envs.disturbance import DisturbanceSpec, InputDisturbance

__all__ = ["DisturbanceSpec", "InputDisturbance", "TrackingEnv"]

"""Named evaluation scenarios: how the plant of each env differs from its defaults.

Every scenario is a set of ``gym.make`` keyword arguments per env. The controllers never
see them: NMPC + EKF and the classical baselines keep their nominal (the paper's) model
parameters and documented friction models, and the RL agents were trained on the default
plant, so every scenario except ``default`` tests robustness.

On top of the env defaults (friction, input disturbance and measurement noise on):

- ``default``: the registered env as it is;
- ``disturbance_x2``: ``disturbance_scale=2`` (offset, drift and noise of the input
  disturbance doubled); ``disturbance_x4``: ``disturbance_scale=4``;
- ``noise_x3``: ``noise_scale=3`` (measurement-noise std tripled);
- ``mismatch``: plant-parameter mismatch -- the plant's friction levels x1.5 on every
  env, and arm ``m2`` +20 % (6 kg instead of 5 kg), crane load mass ``m = 0.13`` kg
  (instead of 0.1 kg); the robot's ``MobileRobotParams`` (axle length, wheel radius) do
  not enter its kinematics, so its mismatch is the friction alone.

:func:`get_scenario` raises ``ValueError`` naming the known scenarios for a bad name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nmpc_gym.models.arm import ArmParams, default_arm_friction
from nmpc_gym.models.crane import CraneParams, default_winch_friction
from nmpc_gym.models.mobile_robot import default_drive_friction

__all__ = ["SCENARIOS", "Scenario", "get_scenario", "scenario_names"]

#: Friction factor of the ``mismatch`` scenario.
MISMATCH_FRICTION_FACTOR = 1.5


@dataclass(frozen=True)
class Scenario:
    """A named plant variation.

    :param name: the scenario's name (used on the command line and in the results).
    :param description: one line for the reports.
    :param env_kwargs: ``env_id -> gym.make keyword arguments`` (a function, so that the
        params instances are built where they are used, also in worker processes).
    """

    name: str
    description: str
    env_kwargs: Callable[[str], dict[str, Any]]

    def make_kwargs(self, env_id: str) -> dict[str, Any]:
        """The ``gym.make`` keyword arguments of this scenario for ``env_id``."""
        return dict(self.env_kwargs(env_id))


def _constant(**kwargs: Any) -> Callable[[str], dict[str, Any]]:
    return lambda env_id: dict(kwargs)


def _mismatch(env_id: str) -> dict[str, Any]:
    f = MISMATCH_FRICTION_FACTOR
    if env_id == "nmpc_gym/Arm-v0":
        return {"params": ArmParams(m2=1.2 * ArmParams().m2),
                "friction": default_arm_friction().scaled(f)}
    if env_id == "nmpc_gym/Crane-v0":
        return {"params": CraneParams(m=0.13), "friction": default_winch_friction().scaled(f)}
    if env_id == "nmpc_gym/MobileRobot-v0":
        return {"friction": default_drive_friction().scaled(f)}
    raise ValueError(f"scenario 'mismatch' has no plant variation for {env_id}")


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("default", "the registered env (friction, input disturbance, noise on)",
                 _constant()),
        Scenario("disturbance_x2", "input disturbance x2 (disturbance_scale=2)",
                 _constant(disturbance_scale=2.0)),
        Scenario("disturbance_x4", "input disturbance x4 (disturbance_scale=4)",
                 _constant(disturbance_scale=4.0)),
        Scenario("noise_x3", "measurement noise x3 (noise_scale=3)", _constant(noise_scale=3.0)),
        Scenario("mismatch",
                 "plant params differ from the controllers' nominal ones: friction x1.5; "
                 "arm m2 +20 %, crane load 0.13 kg",
                 _mismatch),
    )
}


def scenario_names() -> list[str]:
    """The known scenario names, in report order."""
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name``; ``ValueError`` listing the known ones otherwise."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}"
        ) from None

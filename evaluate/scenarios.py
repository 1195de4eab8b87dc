"""Named evaluation scenarios: how the plant of each env differs from its defaults.

Every scenario is a set of ``gym.make`` keyword arguments per env, built from the env's
plant description (``PlantSpec``). The controllers never
see them: NMPC + EKF and the classical baselines keep their nominal (the paper's) model
parameters and documented friction models, and the RL agents were trained on the default
plant, so every scenario except ``default`` tests robustness.

On top of the env defaults (friction, input disturbance and measurement noise on):

- ``default``: the registered env as it is;
- ``disturbance_x2``: ``disturbance_scale=2`` (offset, drift and noise of the input
  disturbance doubled); ``disturbance_x4``: ``disturbance_scale=4``;
- ``noise_x3``: ``noise_scale=3`` (measurement-noise std tripled);
- ``mismatch``: plant-parameter mismatch -- the plant's friction levels x1.5 on every
  env (``spec.plant_friction().scaled(1.5)``), and the parameter changes of
  :data:`MISMATCH_PARAMS` for the paper's plants: arm ``m2`` +20 % (6 kg instead of
  5 kg), crane load mass ``m = 0.13`` kg (instead of 0.1 kg); the robot's
  ``MobileRobotParams`` (axle length, wheel radius) do not enter its kinematics, so its
  mismatch is the friction alone. **Any other plant** (e.g. a user plant) gets only the
  friction change, or no change at all when its default plant friction is ``None`` or
  has no ``scaled()`` (a Takagi-Sugeno model); add an entry to :data:`MISMATCH_PARAMS`
  (keyed by the plant's registered name) to vary its parameters too.

:func:`get_scenario` raises ``ValueError`` naming the known scenarios for a bad name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from nmpc_gym.envs.registry import plant_of

__all__ = ["MISMATCH_PARAMS", "SCENARIOS", "Scenario", "get_scenario", "scenario_names"]

#: Friction factor of the ``mismatch`` scenario.
MISMATCH_FRICTION_FACTOR = 1.5

#: The ``mismatch`` scenario's changes of the plant params, by plant name: a function of
#: the default params (``spec.params_cls()``) giving the plant's. A plant without an
#: entry keeps its default params (its mismatch is the friction alone).
MISMATCH_PARAMS: dict[str, Callable[[Any], Any]] = {
    "arm": lambda p: replace(p, m2=1.2 * p.m2),  # 6 kg instead of 5 kg
    "crane": lambda p: replace(p, m=0.13),  # load 0.13 kg instead of 0.1 kg
}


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
    spec = plant_of(env_id)
    kwargs: dict[str, Any] = {}
    friction = spec.plant_friction()
    if friction is not None and callable(getattr(friction, "scaled", None)):
        kwargs["friction"] = friction.scaled(MISMATCH_FRICTION_FACTOR)
    change = MISMATCH_PARAMS.get(spec.name)
    if change is not None:
        kwargs["params"] = change(spec.params_cls())
    return kwargs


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

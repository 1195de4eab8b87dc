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

Robustness sweeps (:data:`SWEEPS`, run by :mod:`nmpc_gym.evaluation.robustness`): a scenario named
``<sweep>@<value>`` changes one thing by ``value`` on top of the env defaults:

- ``load@m``: the crane's load mass ``m`` [kg] (crane only; nominal 0.1);
- ``m2@f``: the arm's second-link mass times ``f`` (arm only; nominal 5 kg);
- ``friction@f``: the plant's friction levels times ``f`` (every env);
- ``noise@f``: the measurement-noise std times ``f`` (``noise_scale``; every env).

Any positive value is accepted (``load@0.3``); :data:`SWEEPS` holds the grids the
robustness report runs. A sweep that does not apply to an env's plant is a
``ValueError`` naming the plants it applies to (:func:`sweep_applies`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from nmpc_gym.envs.registry import plant_of

__all__ = ["MISMATCH_PARAMS", "SCENARIOS", "SWEEPS", "Scenario", "Sweep", "get_scenario",
           "scenario_names", "sweep_applies", "sweep_scenario"]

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


@dataclass(frozen=True)
class Sweep:
    """A one-parameter family of plant variations.

    :param name: the family's name (``<name>@<value>`` scenarios).
    :param label: the axis label of the reports.
    :param values: the grid the robustness report runs (the nominal value included).
    :param nominal: the value of the registered env.
    :param plants: the plant names it applies to (``None``: every plant).
    :param kwargs: ``(plant spec, value) -> gym.make keyword arguments``.
    """

    name: str
    label: str
    values: tuple[float, ...]
    nominal: float
    plants: tuple[str, ...] | None
    kwargs: Callable[[Any, float], dict[str, Any]]


def _scaled_friction(spec: Any, factor: float) -> dict[str, Any]:
    friction = spec.plant_friction()
    if friction is None or not callable(getattr(friction, "scaled", None)):
        raise ValueError(f"the plant {spec.name!r} has no friction that can be scaled")
    return {"friction": friction.scaled(factor)}


SWEEPS: dict[str, Sweep] = {
    w.name: w
    for w in (
        Sweep("load", "crane load mass [kg]", (0.05, 0.075, 0.1, 0.15, 0.2), 0.1, ("crane",),
              lambda spec, v: {"params": replace(spec.params_cls(), m=v)}),
        Sweep("m2", "arm m2 / nominal", (0.7, 0.85, 1.0, 1.25, 1.5), 1.0, ("arm",),
              lambda spec, v: {"params": replace(spec.params_cls(),
                                                 m2=v * spec.params_cls().m2)}),
        Sweep("friction", "plant friction / nominal", (0.5, 1.0, 1.5, 2.0), 1.0, None,
              _scaled_friction),
        Sweep("noise", "measurement noise / nominal", (1.0, 2.0, 3.0, 5.0), 1.0, None,
              lambda spec, v: {"noise_scale": v}),
    )
}


def sweep_applies(sweep: str, env_id: str) -> bool:
    """Whether the sweep ``sweep`` (a name of :data:`SWEEPS`) varies ``env_id``'s plant."""
    w = SWEEPS[sweep]
    return w.plants is None or plant_of(env_id).name in w.plants


def sweep_scenario(sweep: str, value: float) -> Scenario:
    """The scenario ``<sweep>@<value>``; ``ValueError`` for an unknown sweep or a value
    that is not a positive finite number."""
    if sweep not in SWEEPS:
        raise ValueError(f"unknown sweep {sweep!r}; known sweeps: {', '.join(SWEEPS)}")
    if (not isinstance(value, (int, float)) or isinstance(value, bool)
            or not math.isfinite(value) or value <= 0):
        raise ValueError(f"a {sweep} sweep value must be a positive number, got {value!r}")
    w = SWEEPS[sweep]
    value = float(value)

    def kwargs(env_id: str) -> dict[str, Any]:
        if not sweep_applies(sweep, env_id):
            raise ValueError(f"the {sweep} sweep applies to the plants {w.plants}, not to "
                             f"{env_id} ({plant_of(env_id).name})")
        return w.kwargs(plant_of(env_id), value)

    return Scenario(f"{sweep}@{value:g}", f"{w.label} = {value:g}", kwargs)


def scenario_names() -> list[str]:
    """The known scenario names, in report order."""
    return list(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (a named one or ``<sweep>@<value>``); ``ValueError``
    listing the known ones otherwise."""
    if isinstance(name, str) and "@" in name:
        sweep, _, text = name.partition("@")
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"scenario {name!r}: {text!r} is not a number "
                             f"(<sweep>@<value>, e.g. noise@3)") from None
        return sweep_scenario(sweep, value)
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; known scenarios: {', '.join(SCENARIOS)}, and "
            f"<sweep>@<value> for the sweeps {', '.join(SWEEPS)}"
        ) from None

"""Named evaluation scenarios: how the plant of each env differs from its defaults.

Every scenario is a set of ``gym.make`` keyword arguments per env, built from the env's
plant description (``PlantSpec``) and what the plant declares
(:func:`~nmpc_gym.plants.registry.plant_info`). The controllers never see them: NMPC +
EKF and the classical baselines keep their nominal (the paper's) model parameters and
documented friction models, and the RL agents were trained on the default plant, so
every scenario except ``default`` tests robustness.

On top of the env defaults (friction, input disturbance and measurement noise on):

- ``default``: the registered env as it is;
- ``disturbance_x2``: ``disturbance_scale=2`` (offset, drift and noise of the input
  disturbance doubled); ``disturbance_x4``: ``disturbance_scale=4``;
- ``noise_x3``: ``noise_scale=3`` (measurement-noise std tripled);
- ``mismatch``: plant-parameter mismatch -- the plant's friction levels x1.5 on every
  env (``spec.plant_friction().scaled(1.5)``), and the parameter change the plant
  declares (``mismatch=Mismatch(params, description)`` of
  :func:`~nmpc_gym.plants.registry.register_plant`; the paper's arm: ``m2`` +20 %, the
  crane: a load of 0.13 kg; the robot declares none, its params do not enter its
  kinematics). A plant that declares none gets only the friction change, or no change
  at all when its default plant friction is ``None`` or has no ``scaled()`` (a
  Takagi-Sugeno model). :func:`mismatch_description` says what it is for an env;
- ``unmodelled``: an effect the controllers' model does not have and whose parameters the
  adaptive EKF does not estimate, the one the plant declares
  (``unmodelled=Unmodelled(...)`` of ``register_plant``; the shipped plants: friction of
  another shape than eq. (17), an exponential Stribeck term and quadratic drag, see each
  plant's ``scenarios.py``) at its size 1; a plant that declares none runs as its
  registered env. :func:`unmodelled_description` says what it is for an env.

:func:`get_scenario` raises ``ValueError`` naming the known scenarios for a bad name.

Robustness sweeps (:func:`sweeps`, run by :mod:`nmpc_gym.evaluation.robustness`): a
scenario named ``<sweep>@<value>`` changes one thing by ``value`` on top of the env
defaults: the sweeps every plant gets
(:data:`~nmpc_gym.plants.offers.SHARED_SWEEPS`: ``friction@f``, the plant's friction
levels times ``f``; ``noise@f``, the measurement-noise std times ``f``) and those the
plants declare (``sweeps=`` of ``register_plant``; the paper's ``load@m``, the crane's
load mass [kg], and ``m2@f``, the arm's second-link mass times ``f``) and
``unmodelled@s``, the declared unmodelled effect times ``s`` (``unmodelled@1`` is the
``unmodelled`` scenario, the default plant its size 0).

Any positive value is accepted (``load@0.3``); each :class:`Sweep` holds the grid the
robustness report runs. A sweep that does not apply to an env's plant is a
``ValueError`` naming the plants it applies to (:func:`sweep_applies`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from nmpc_gym.envs.registry import plant_of
from nmpc_gym.plants.offers import SHARED_SWEEPS, Sweep
from nmpc_gym.plants.registry import declared_sweeps, plant_info

__all__ = ["SCENARIOS", "Scenario", "Sweep", "get_scenario", "mismatch_description",
           "plant_variant", "unmodelled_description",
           "mismatch_params", "scenario_names", "sweep", "sweep_applies", "sweep_scenario",
           "sweeps"]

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


def mismatch_params(spec: Any) -> Any:
    """The plant params of the ``mismatch`` scenario for the plant ``spec`` (a registered
    spec or name): its declared change of its default params, or the defaults."""
    info = plant_info(spec)
    default = info.spec.params_cls()
    return default if info.mismatch is None else info.mismatch.params(default)


def mismatch_description(env_id: str) -> str:
    """What the ``mismatch`` scenario changes in the env ``env_id``'s plant (reports)."""
    info = plant_info(plant_of(env_id))
    change = "" if info.mismatch is None else f"; {info.mismatch.description}"
    return f"friction x{MISMATCH_FRICTION_FACTOR:g}{change}"


def unmodelled_description(env_id: str) -> str:
    """What the ``unmodelled`` scenario adds to the env ``env_id``'s plant (reports)."""
    effect = plant_info(plant_of(env_id)).unmodelled
    return "none declared (the registered env)" if effect is None else effect.description


def _unmodelled(env_id: str) -> dict[str, Any]:
    spec = plant_of(env_id)
    effect = plant_info(spec).unmodelled
    return {} if effect is None else {"friction": effect.friction(spec, 1.0)}


def _mismatch(env_id: str) -> dict[str, Any]:
    spec = plant_of(env_id)
    kwargs: dict[str, Any] = {}
    friction = spec.plant_friction()
    if friction is not None and callable(getattr(friction, "scaled", None)):
        kwargs["friction"] = friction.scaled(MISMATCH_FRICTION_FACTOR)
    if plant_info(spec).mismatch is not None:
        kwargs["params"] = mismatch_params(spec)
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
                 "plant params differ from the controllers' nominal ones: friction x1.5 "
                 "and the parameter change each plant declares",
                 _mismatch),
        Scenario("unmodelled",
                 "an effect the controllers' model lacks (each plant's declared one: friction "
                 "of another shape for the shipped plants)", _unmodelled),
    )
}


def sweeps() -> dict[str, Sweep]:
    """Every sweep by name: those every plant gets (``SHARED_SWEEPS``), then those the
    registered plants declare (the shipped plants imported; a user plant once its module
    is imported)."""
    from nmpc_gym.plants.registry import plant_names

    plant_names()  # the shipped plants' declarations
    return {w.name: w for w in SHARED_SWEEPS + declared_sweeps()}


def sweep(name: str) -> Sweep:
    """The sweep called ``name``; ``ValueError`` naming the known ones otherwise."""
    known = sweeps()
    if name not in known:
        raise ValueError(f"unknown sweep {name!r}; known sweeps: {', '.join(known)}")
    return known[name]


def sweep_applies(name: str, env_id: str) -> bool:
    """Whether the sweep ``name`` (see :func:`sweeps`) varies ``env_id``'s plant."""
    return sweep(name).applies_to(plant_of(env_id).name)


def sweep_scenario(name: str, value: float) -> Scenario:
    """The scenario ``<name>@<value>``; ``ValueError`` for an unknown sweep or a value
    that is not a positive finite number."""
    w = sweep(name)
    if (not isinstance(value, (int, float)) or isinstance(value, bool)
            or not math.isfinite(value) or value <= 0):
        raise ValueError(f"a {name} sweep value must be a positive number, got {value!r}")
    value = float(value)

    def kwargs(env_id: str) -> dict[str, Any]:
        spec = plant_of(env_id)
        if not w.applies_to(spec.name):
            raise ValueError(f"the {name} sweep applies to the plants {w.plants}, not to "
                             f"{env_id} ({spec.name})")
        return w.kwargs(spec, value)

    return Scenario(f"{name}@{value:g}", f"{w.label} = {value:g}", kwargs)


#: Scenario keyword arguments that change only the disturbance and the noise, not the
#: plant's dynamics.
_SIGNAL_KWARGS = frozenset({"disturbance_scale", "noise_scale"})


def plant_variant(name: str, env_id: str) -> str:
    """Which plant the scenario ``name`` runs for ``env_id``, as a model learned from data
    of it is filed (``nmpc-learned``): ``"default"`` where the scenario changes only the
    disturbance or the noise (the plant's dynamics are the registered env's);
    ``"unmodelled"`` for every ``unmodelled@s`` (the sweep runs the model learned at size
    1 on plants whose effect is ``s`` times as large: a learned model when the plant
    drifts from its data); else the scenario's name."""
    scenario = get_scenario(name)
    if set(scenario.make_kwargs(env_id)) <= _SIGNAL_KWARGS:
        return "default"
    return "unmodelled" if scenario.name.startswith("unmodelled@") else scenario.name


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
            f"<sweep>@<value> for the sweeps {', '.join(sweeps())}"
        ) from None

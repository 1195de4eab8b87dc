"""What a plant declares beside its spec (:func:`~nmpc_gym.plants.registry.register_plant`),
each part checked when it is built: its Gymnasium env (:class:`PlantEnv`), its classical
controller (:class:`Baseline`), its ``mismatch`` scenario (:class:`Mismatch`), its
robustness sweeps (:class:`Sweep`; every plant gets :data:`SHARED_SWEEPS`), its training
estimates (:class:`Training`), and everything resolved (:class:`PlantInfo`, what
:func:`~nmpc_gym.plants.registry.plant_info` returns).

A heavy part may be named by a ``"module:attribute"`` string (:func:`load_target` imports
it) and is then checked when the plant is first looked up."""

from __future__ import annotations

import importlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from nmpc_gym.plants.spec import PlantSpec

__all__ = ["SHARED_SWEEPS", "Baseline", "Mismatch", "PlantEnv", "PlantInfo", "Sweep",
           "Training", "Unmodelled", "load_target", "shaped_friction"]


# ------------------------------------------------------------------------------ helpers
def _is_target(value: Any) -> bool:
    """Whether ``value`` is a ``"module:attribute"`` string."""
    if not isinstance(value, str):
        return False
    module, sep, attr = value.partition(":")
    return bool(sep and module and attr) and all(
        p.isidentifier() for p in module.split(".") + attr.split("."))


def load_target(target: str) -> Any:
    """The object a ``"module:attribute"`` string names (attributes may be dotted:
    ``"pkg.mod:Class.for_env"``)."""
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _lazy_or(owner: str, value: Any, what: str, check: Callable[[Any], bool]) -> Any:
    """``value`` if it is a ``"module:attribute"`` string or passes ``check``, else a
    TypeError saying what is allowed."""
    if value is None or _is_target(value) or check(value):
        return value
    raise TypeError(f"{owner} must be {what} or a 'module:attribute' string naming one, got "
                    f"{value!r}")


def _positive_number(owner: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and value > 0):
        raise ValueError(f"{owner} must be a positive finite number, got {value!r}")
    return float(value)


# ------------------------------------------------------------------------------ parts
@dataclass(frozen=True)
class PlantEnv:
    """A plant's Gymnasium env, registered by ``import nmpc_gym`` (or when a plant
    declared later is registered).

    :param id: the Gymnasium id, e.g. ``"nmpc_gym/Arm-v0"``.
    :param entry_point: the env class (a :class:`~nmpc_gym.envs.base.TrackingEnv`
        subclass) or the ``"module:Class"`` string naming it (imported by ``gym.make``).
    :param max_episode_steps: the episode length of the registered env [samples]
        (``None``: no time limit).
    :param vector: whether ``gym.make_vec(id, n, vectorization_mode="vector_entry_point")``
        makes the native vector env :class:`~nmpc_gym.envs.vector.TrackingVectorEnv`.
    """

    id: str
    entry_point: Any
    max_episode_steps: int | None = None
    vector: bool = True

    def __post_init__(self):
        if not isinstance(self.id, str) or not self.id or any(c.isspace() for c in self.id):
            raise ValueError(f"PlantEnv.id must be a Gymnasium id like 'ns/Name-v0', got "
                             f"{self.id!r}")
        if not (isinstance(self.entry_point, type) or _is_target(self.entry_point)):
            raise TypeError(f"PlantEnv.entry_point must be an env class or a 'module:Class' "
                            f"string, got {self.entry_point!r}")
        steps = self.max_episode_steps
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                                  or steps < 1):
            raise ValueError(f"PlantEnv.max_episode_steps must be a positive int or None, "
                             f"got {steps!r}")
        if not isinstance(self.vector, bool):
            raise TypeError(f"PlantEnv.vector must be a bool, got {self.vector!r}")


@dataclass(frozen=True)
class Baseline:
    """A plant's classical controller (the ``baseline`` policy kind).

    :param name: its name in the reports, e.g. ``"computed-torque-pd"``.
    :param factory: ``factory(env) -> policy`` (an object with an SB3-style
        ``predict``), or the ``"module:attribute"`` string naming it.
    """

    name: str
    factory: Any

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"Baseline.name must be a non-empty string, got {self.name!r}")
        _lazy_or("Baseline.factory", self.factory, "a callable factory(env) -> policy",
                 callable)
        if self.factory is None:
            raise TypeError("Baseline.factory must be given: factory(env) -> policy")


@dataclass(frozen=True)
class Mismatch:
    """The plant's parameter change in the evaluation's ``mismatch`` scenario (on top of
    its friction levels x1.5, which every plant gets).

    :param params: ``params(default) -> params``: the plant's params from its defaults
        (``spec.params_cls()``); it must return an instance of the params class.
    :param description: what changes, for the reports (e.g. ``"m2 +20 % (6 kg)"``).
    """

    params: Callable[[Any], Any]
    description: str

    def __post_init__(self):
        if not callable(self.params):
            raise TypeError(f"Mismatch.params must be a function params -> params, got "
                            f"{self.params!r}")
        if not isinstance(self.description, str) or not self.description.strip():
            raise ValueError("Mismatch.description must say what changes (a non-empty "
                             "string)")


def shaped_friction(exp_level, exp_velocity, quadratic) -> Callable[[Any, float], Any]:
    """``friction(spec, size)`` for :class:`Unmodelled`: the plant's default friction plus
    an exponential Stribeck term (levels ``exp_level``, velocity scales ``exp_velocity``)
    and quadratic drag (``quadratic``), both times ``size``
    (:meth:`nmpc_gym.models.friction.ResidualFriction.shaped`; one entry per input)."""
    def friction(spec: Any, size: float) -> Any:
        from nmpc_gym.models.friction import ResidualFriction

        return ResidualFriction.shaped(spec.plant_friction(), exp_level, exp_velocity,
                                       quadratic, size)
    return friction


@dataclass(frozen=True)
class Unmodelled:
    """The plant's ``unmodelled`` scenario: an effect the controllers' model does not have
    and whose parameters the adaptive EKF does not estimate, with a size (``1``: the
    scenario; the ``unmodelled@<size>`` sweep runs others; ``0`` is the registered plant),
    and how the plant's friction enters its dynamics (what a learned friction correction,
    the ``nmpc-learned`` agent, needs to turn closed-loop data into friction samples).

    :param friction: ``friction(spec, size) -> friction model``: the plant's friction with
        the effect times ``size`` (>= 0); ``size = 0`` must give the registered plant's
        friction torque.
    :param description: what the effect is and its size, for the reports.
    :param friction_velocity: ``friction_velocity(X, UD, params) -> V``: the velocity each
        friction row sees (shape ``(n, nu)``) at states ``X`` ``(n, nx)`` with inputs
        ``UD`` ``(n, nu)`` (disturbance included); numpy in, numpy out.
    :param friction_sign: per input, ``+1`` where the friction torque is added to the input
        (``u + d + h``) and ``-1`` where it is subtracted (``u + d - h``).
    """

    friction: Callable[[Any, float], Any]
    description: str
    friction_velocity: Callable[[Any, Any, Any], Any]
    friction_sign: tuple[float, ...]

    def __post_init__(self):
        for name in ("friction", "friction_velocity"):
            if not callable(getattr(self, name)):
                raise TypeError(f"Unmodelled.{name} must be a function, got "
                                f"{getattr(self, name)!r}")
        if not isinstance(self.description, str) or not self.description.strip():
            raise ValueError("Unmodelled.description must say what the effect is (a "
                             "non-empty string)")
        sign = tuple(self.friction_sign) if isinstance(self.friction_sign, Sequence) else None
        if not sign or any(v not in (1, -1) for v in sign):
            raise ValueError(f"Unmodelled.friction_sign must be a tuple of +1/-1 (one per "
                             f"input), got {self.friction_sign!r}")
        object.__setattr__(self, "friction_sign", tuple(float(v) for v in sign))


@dataclass(frozen=True)
class Sweep:
    """A one-parameter family of plant variations (the robustness sweeps): the scenario
    ``<name>@<value>`` changes one thing by ``value`` on top of the env defaults.

    :param name: the family's name (an identifier; ``<name>@<value>`` scenarios).
    :param label: the axis label of the reports, with its unit.
    :param values: the grid the robustness report runs (the nominal value included).
    :param nominal: the value of the registered env.
    :param kwargs: ``kwargs(plant spec, value) -> gym.make keyword arguments``.
    :param plants: the plant names it applies to (``None``: every plant). A sweep a
        plant declares applies to that plant (the registry fills it in).
    :param requires: the part of a plant's declaration the sweep needs (an attribute of
        :class:`PlantInfo`, e.g. ``"unmodelled"``): it applies only to plants that declare
        it (``None``: no such condition).
    """

    name: str
    label: str
    values: tuple[float, ...]
    nominal: float
    kwargs: Callable[[Any, float], dict[str, Any]]
    plants: tuple[str, ...] | None = None
    requires: str | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"Sweep.name must be an identifier, got {self.name!r}")
        if not isinstance(self.label, str) or not self.label.strip():
            raise ValueError(f"Sweep {self.name!r}: label must be a non-empty string")
        if isinstance(self.values, str) or not isinstance(self.values, Sequence) \
                or not self.values:
            raise TypeError(f"Sweep {self.name!r}: values must be a non-empty sequence of "
                            f"numbers, got {self.values!r}")
        values = tuple(_positive_number(f"Sweep {self.name!r} value", v) for v in self.values)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "nominal",
                           _positive_number(f"Sweep {self.name!r} nominal", self.nominal))
        if self.nominal not in values:
            raise ValueError(f"Sweep {self.name!r}: the grid {values} must hold the nominal "
                             f"value {self.nominal:g}")
        if not callable(self.kwargs):
            raise TypeError(f"Sweep {self.name!r}: kwargs must be a function (spec, value) "
                            f"-> gym.make keyword arguments, got {self.kwargs!r}")
        if self.plants is not None:
            if isinstance(self.plants, str) or not all(isinstance(p, str) for p in self.plants):
                raise TypeError(f"Sweep {self.name!r}: plants must be a tuple of plant names "
                                f"or None, got {self.plants!r}")
            object.__setattr__(self, "plants", tuple(self.plants))

    def applies_to(self, plant: str) -> bool:
        """Whether the sweep varies the plant named ``plant``."""
        if self.plants is not None and plant not in self.plants:
            return False
        if self.requires is None:
            return True
        from nmpc_gym.plants.registry import plant_info

        return getattr(plant_info(plant), self.requires, None) is not None


def _scaled_friction(spec: Any, factor: float) -> dict[str, Any]:
    friction = spec.plant_friction()
    if friction is None or not callable(getattr(friction, "scaled", None)):
        raise ValueError(f"the plant {spec.name!r} has no friction that can be scaled")
    return {"friction": friction.scaled(factor)}


def _unmodelled(spec: Any, size: float) -> dict[str, Any]:
    from nmpc_gym.plants.registry import plant_info

    effect = plant_info(spec).unmodelled
    if effect is None:
        raise ValueError(f"the plant {spec.name!r} declares no unmodelled effect "
                         f"(register_plant(..., unmodelled=Unmodelled(...)))")
    return {"friction": effect.friction(spec, size)}


#: The sweeps every plant gets (no plant declares these names): its friction levels and
#: its measurement noise times a factor.
SHARED_SWEEPS: tuple[Sweep, ...] = (
    Sweep("friction", "plant friction / nominal", (0.5, 1.0, 1.5, 2.0), 1.0, _scaled_friction),
    Sweep("noise", "measurement noise / nominal", (1.0, 2.0, 3.0, 5.0), 1.0,
          lambda spec, v: {"noise_scale": v}),
    Sweep("unmodelled", "unmodelled effect / the unmodelled scenario's (0: the default "
          "plant)", (0.5, 1.0, 2.0), 1.0, lambda spec, v: _unmodelled(spec, v),
          requires="unmodelled"),
)


@dataclass(frozen=True)
class Training:
    """What the RL training plan (``nmpc-gym train-sweep``) knows of a plant's env.

    :param episode_steps: the length of the training's evaluation episodes [samples]
        (estimates of a run's wall time).
    :param steps_per_s: env steps per second of one training job on one core, per
        algorithm (``{"ppo": 1400.0, ...}``), for estimates before any run of that kind
        is complete.
    :param zoo: the shipped agents trained on the plant's env (agent names of
        :mod:`nmpc_gym.agents.store`: ``"ppo"``, ``"ppo-residual"``, ...); only shipped
        plants have them.
    :param hyperparams: the plant's own RL hyperparameter files, per algorithm
        (``{"ppo": Path(__file__).with_name("ppo.yml")}``): rl-zoo YAML files with an
        entry for the plant's env id, the default of ``nmpc-gym train --algo ALGO`` on
        it (else the shipped ``nmpc_gym/training/hyperparams/<algo>.yml``, which covers
        the shipped envs; ``--hyperparams FILE`` overrides both).
    """

    episode_steps: int
    steps_per_s: Mapping[str, float] = field(default_factory=dict)
    zoo: tuple[str, ...] = ()
    hyperparams: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        steps = self.episode_steps
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"Training.episode_steps must be a positive int, got {steps!r}")
        if not isinstance(self.steps_per_s, Mapping):
            raise TypeError(f"Training.steps_per_s must be a mapping algo -> steps/s, got "
                            f"{self.steps_per_s!r}")
        rates = {}
        for algo, rate in self.steps_per_s.items():
            if not isinstance(algo, str):
                raise TypeError(f"Training.steps_per_s keys must be algorithm names, got "
                                f"{algo!r}")
            rates[algo] = _positive_number(f"Training.steps_per_s[{algo!r}]", rate)
        object.__setattr__(self, "steps_per_s", rates)
        if isinstance(self.zoo, str) or not all(isinstance(a, str) for a in self.zoo):
            raise TypeError(f"Training.zoo must be a tuple of agent names, got {self.zoo!r}")
        object.__setattr__(self, "zoo", tuple(self.zoo))
        if not isinstance(self.hyperparams, Mapping):
            raise TypeError(f"Training.hyperparams must be a mapping algo -> YAML file, got "
                            f"{self.hyperparams!r}")
        files = {}
        for algo, path in self.hyperparams.items():
            if not isinstance(algo, str) or not isinstance(path, (str, os.PathLike)):
                raise TypeError(f"Training.hyperparams maps algorithm names to file paths, "
                                f"got {algo!r}: {path!r}")
            path = Path(path)
            if path.suffix not in (".yml", ".yaml") or not path.is_file():
                raise ValueError(f"Training.hyperparams[{algo!r}] must be an existing .yml "
                                 f"file, got {str(path)!r}")
            files[algo] = path
        object.__setattr__(self, "hyperparams", files)

    def __hash__(self):
        return hash((self.episode_steps, tuple(sorted(self.steps_per_s.items())), self.zoo,
                     tuple(sorted((a, str(f)) for a, f in self.hyperparams.items()))))


@dataclass(frozen=True)
class PlantInfo:
    """What a plant offers, every part resolved and checked (:func:`plant_info`).

    :param name: the plant's registered name.
    :param spec: its description (:class:`~nmpc_gym.plants.spec.PlantSpec`).
    :param env: its Gymnasium env, or ``None``.
    :param baseline: its classical controller (``factory`` resolved to a callable), or
        ``None``.
    :param plot: its episode figure ``plot(time, states, references, inputs,
        tracking_error, reference_columns, title="", params=None) -> Figure``, or
        ``None`` (the evaluation draws the generic one).
    :param mismatch: its ``mismatch`` parameter change, or ``None`` (friction only).
    :param sweeps: its own robustness sweeps (each applying to it).
    :param tuning: its NMPC and EKF defaults (a
        :class:`~nmpc_gym.agents.tuning.PlantTuning`), or ``None``.
    :param training: its training-plan estimates, or ``None``.
    :param module: the module that declared it.
    :param unmodelled: its ``unmodelled`` scenario, or ``None``.
    """

    name: str
    spec: PlantSpec
    env: PlantEnv | None
    baseline: Baseline | None
    plot: Callable[..., Any] | None
    mismatch: Mismatch | None
    sweeps: tuple[Sweep, ...]
    tuning: Any
    training: Training | None
    module: str | None
    unmodelled: Unmodelled | None = None

"""The plant registry: one declaration per plant, read by everything that lists plants.

A plant says once, with :func:`register_plant`, what it offers::

    register_plant(
        "my_plants.boat.model:BOAT_SPEC", name="boat",     # or the PlantSpec itself
        env=PlantEnv("my_plants/Boat-v0", "my_plants.boat.env:BoatEnv",
                     max_episode_steps=500),                # its Gymnasium env
        baseline=Baseline("pd", "my_plants.boat.baseline:BoatPD.for_env"),
        plot="my_plants.boat.plots:plot_boat",              # its episode figure
        mismatch=Mismatch(lambda p: replace(p, m=1.2 * p.m), "m +20 %"),
        sweeps=(Sweep("mass", "boat mass / nominal", (0.8, 1.0, 1.5), 1.0,
                      lambda spec, v: {"params": replace(spec.params_cls(), m=v)}),),
        tuning="my_plants.boat.tuning:TUNING",              # NMPC + EKF defaults
        training=Training(episode_steps=500, steps_per_s={"ppo": 1000.0}),
    )

and the machinery reads the declaration by the plant's name (:func:`plant_info`,
:func:`get_plant`): ``import nmpc_gym`` registers the declared envs with Gymnasium (the
native vector env :class:`~nmpc_gym.envs.vector.TrackingVectorEnv` as their
``vector_entry_point``), the ``baseline`` policy kind, the evaluation's ``mismatch``
scenario, the robustness sweeps, the episode figures, the NMPC and EKF defaults
(:func:`~nmpc_gym.agents.ocp.settings_for`,
:func:`~nmpc_gym.agents.estimator_settings.default_settings`) and the training plan's
estimates all come from it. Nothing else lists plants.

**Where plants come from.**

- *Shipped plants*: the subpackages of :mod:`nmpc_gym.plants` (:func:`shipped_plants`);
  each declares itself in its ``__init__.py``; ``import nmpc_gym`` imports them, and
  their env ids are ``nmpc_gym.ENV_IDS``.
- *Plugins* installed as separate distributions: every entry point of the group
  ``nmpc_gym.plants`` (``importlib.metadata.entry_points(group="nmpc_gym.plants")``)
  names a module that declares a plant when imported; ``import nmpc_gym`` imports them
  (:func:`load_plugins`). In a plugin's ``pyproject.toml``::

      [project.entry-points."nmpc_gym.plants"]
      boat = "my_plants.boat"

- *Any other module* declares its plant when it is imported (``examples/pendulum.py``;
  the programs' ``--import MODULE``).

**Lazy parts.** ``import nmpc_gym`` stays light (no numba, no torch): a declaration may
name its heavy parts (the spec, the baseline's factory, the figure, the tuning) as
``"module:attribute"`` strings, like Gymnasium's entry points. A part given as an object
is checked when it is registered; a part named by a string is imported and checked with
the rest of the declaration the first time the plant is looked up (:func:`plant_info`;
the spec alone by :func:`get_plant`), before any of it is used. Every check raises
``TypeError`` (a part of the wrong type) or ``ValueError`` (a wrong value, e.g. a weight
of the wrong length) naming the plant and the part.

Registering the same declaration again is a no-op (so is registering a declared plant's
spec alone); a different declaration under a taken name, or an env id another plant
declared, is a ``ValueError``.
"""

from __future__ import annotations

import importlib
import math
import os
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from nmpc_gym.plants.spec import PlantSpec

__all__ = [
    "import_modules",
    "SHARED_SWEEPS",
    "Baseline",
    "Mismatch",
    "PlantEnv",
    "PlantInfo",
    "Sweep",
    "Training",
    "declared_envs",
    "get_plant",
    "load_plugins",
    "plant_info",
    "plant_names",
    "register_plant",
    "shipped_plants",
    "watch_envs",
]

#: The entry-point group of plugin plants (each entry names a module to import).
ENTRY_POINT_GROUP = "nmpc_gym.plants"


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
    """

    name: str
    label: str
    values: tuple[float, ...]
    nominal: float
    kwargs: Callable[[Any, float], dict[str, Any]]
    plants: tuple[str, ...] | None = None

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
        return self.plants is None or plant in self.plants


def _scaled_friction(spec: Any, factor: float) -> dict[str, Any]:
    friction = spec.plant_friction()
    if friction is None or not callable(getattr(friction, "scaled", None)):
        raise ValueError(f"the plant {spec.name!r} has no friction that can be scaled")
    return {"friction": friction.scaled(factor)}


#: The sweeps every plant gets (no plant declares these names): its friction levels and
#: its measurement noise times a factor.
SHARED_SWEEPS: tuple[Sweep, ...] = (
    Sweep("friction", "plant friction / nominal", (0.5, 1.0, 1.5, 2.0), 1.0, _scaled_friction),
    Sweep("noise", "measurement noise / nominal", (1.0, 2.0, 3.0, 5.0), 1.0,
          lambda spec, v: {"noise_scale": v}),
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


@dataclass(frozen=True)
class _Declaration:
    """A plant's declaration as given (lazy parts still strings)."""

    name: str
    spec: Any
    env: PlantEnv | None = None
    baseline: Baseline | None = None
    plot: Any = None
    mismatch: Mismatch | None = None
    sweeps: tuple[Sweep, ...] = ()
    tuning: Any = None
    training: Training | None = None
    module: str | None = None

    def offers(self) -> tuple:
        """Everything declared beside the spec (for comparing declarations)."""
        return (self.env, self.baseline, self.plot, self.mismatch, self.sweeps, self.tuning,
                self.training)


_DECLARATIONS: dict[str, _Declaration] = {}
#: The resolved specs by name (:mod:`nmpc_gym.plants.spec` reads the same dict: a spec
#: registered here pickles as its name).
_SPECS: dict[str, PlantSpec] = {}
_INFOS: dict[str, PlantInfo] = {}
_ENV_WATCHERS: list[Callable[[PlantEnv], None]] = []


def _spec_class() -> type:
    from nmpc_gym.plants.spec import PlantSpec

    return PlantSpec


def _caller_module() -> str | None:
    import sys

    frame = sys._getframe(2)
    return frame.f_globals.get("__name__")


# ------------------------------------------------------------------------------ register
def register_plant(
    spec: PlantSpec | str,
    *,
    name: str | None = None,
    env: PlantEnv | None = None,
    baseline: Baseline | None = None,
    plot: Callable[..., Any] | str | None = None,
    mismatch: Mismatch | None = None,
    sweeps: Sequence[Sweep] = (),
    tuning: Any = None,
    training: Training | None = None,
) -> PlantSpec | str:
    """Declare a plant: its description ``spec`` (a
    :class:`~nmpc_gym.plants.spec.PlantSpec`, or the ``"module:attribute"`` string naming
    it; ``name`` must then be given) and what it offers (each optional; see the module
    docstring and :class:`PlantInfo`). Returns ``spec``.

    Raises
    ------
    TypeError
        A part of the wrong type (the message names the part and what is allowed).
    ValueError
        A wrong value (sizes against the spec, a mismatch that returns no params, an
        env id or sweep name another plant declared), or a different declaration under
        a taken name.
    """
    is_spec = isinstance(spec, _spec_class()) if not isinstance(spec, str) else False
    if not (is_spec or _is_target(spec)):
        raise TypeError(f"register_plant needs a PlantSpec or a 'module:attribute' string "
                        f"naming one, got {spec!r}")
    if is_spec:
        if name is not None and name != spec.name:
            raise ValueError(f"register_plant: name {name!r} differs from the spec's name "
                             f"{spec.name!r}")
        name = spec.name
    elif not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"register_plant: a plant whose spec is named lazily ({spec!r}) "
                         f"needs name=<its registered name, an identifier>, got {name!r}")
    owner = f"plant {name!r}"
    for part, value, cls in (("env", env, PlantEnv), ("baseline", baseline, Baseline),
                             ("mismatch", mismatch, Mismatch), ("training", training, Training)):
        if value is not None and not isinstance(value, cls):
            raise TypeError(f"{owner}: {part} must be a {cls.__name__} or None, got "
                            f"{type(value).__name__}")
    _lazy_or(f"{owner}: plot", plot, "a figure function", callable)
    _lazy_or(f"{owner}: tuning", tuning, "a tuning object with check(spec) (a PlantTuning)",
             lambda t: callable(getattr(t, "check", None)))
    if isinstance(sweeps, (str, Sweep)) or not isinstance(sweeps, Sequence):
        raise TypeError(f"{owner}: sweeps must be a sequence of Sweep, got {sweeps!r}")
    own: list[Sweep] = []
    for w in sweeps:
        if not isinstance(w, Sweep):
            raise TypeError(f"{owner}: sweeps must hold Sweep objects, got {w!r}")
        if w.plants is not None and w.plants != (name,):
            raise ValueError(f"{owner}: its sweep {w.name!r} applies to it only (plants "
                             f"None or ({name!r},)), got plants={w.plants}")
        own.append(w if w.plants is not None else replace(w, plants=(name,)))
    names = [w.name for w in own]
    if len(set(names)) != len(names):
        raise ValueError(f"{owner}: sweep names must be unique, got {names}")
    decl = _Declaration(name, spec, env, baseline, plot, mismatch, tuple(own), tuning,
                        training, _caller_module())

    old = _DECLARATIONS.get(name)
    if old is not None:
        bare = decl.offers() == _Declaration(name, spec).offers()
        if old.spec is spec or (isinstance(spec, str) and old.spec == spec):
            same_spec = True
        else:
            same_spec = is_spec and get_plant(name) is spec
        if same_spec and (bare or decl.offers() == old.offers()):
            return spec
        raise ValueError(f"a different plant is already registered as {name!r} (by "
                         f"{old.module}); register it under another name")
    shared = {w.name for w in SHARED_SWEEPS}
    for other in _DECLARATIONS.values():
        if env is not None and other.env is not None and other.env.id == env.id:
            raise ValueError(f"{owner}: the env id {env.id!r} is declared by the plant "
                             f"{other.name!r}")
        taken = set(names) & {w.name for w in other.sweeps}
        if taken:
            raise ValueError(f"{owner}: the sweep names {sorted(taken)} are declared by the "
                             f"plant {other.name!r}; choose others")
    if set(names) & shared:
        raise ValueError(f"{owner}: the sweep names {sorted(set(names) & shared)} are shared "
                         f"by every plant (SHARED_SWEEPS); choose others")
    if is_spec:
        _check_parts(decl, spec, resolve=False)
    _DECLARATIONS[name] = decl
    if is_spec:
        _SPECS[name] = spec
    if env is not None:
        for watcher in _ENV_WATCHERS:
            watcher(env)
    return spec


def _check_parts(decl: _Declaration, spec: PlantSpec, resolve: bool) -> dict[str, Any]:
    """Check the declaration's parts against ``spec``; with ``resolve`` import its lazy
    parts first. Returns the parts (resolved where ``resolve``)."""
    owner = f"plant {decl.name!r}"
    parts: dict[str, Any] = {"plot": decl.plot, "tuning": decl.tuning,
                             "baseline": decl.baseline}
    if resolve:
        for part in ("plot", "tuning"):
            if _is_target(parts[part]):
                parts[part] = _load_part(owner, part, parts[part])
        if decl.baseline is not None and _is_target(decl.baseline.factory):
            factory = _load_part(owner, "baseline factory", decl.baseline.factory)
            parts["baseline"] = replace(decl.baseline, factory=factory)
        _lazy_or(f"{owner}: plot", parts["plot"], "a figure function", callable)
        _lazy_or(f"{owner}: baseline factory", parts["baseline"] and parts["baseline"].factory,
                 "a callable factory(env) -> policy", callable)
    tuning = parts["tuning"]
    if tuning is not None and not _is_target(tuning):
        if not callable(getattr(tuning, "check", None)):
            raise TypeError(f"{owner}: tuning must have a check(spec) method (a PlantTuning), "
                            f"got {type(tuning).__name__}")
        try:
            tuning.check(spec)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{owner}: {exc}") from None
    if decl.mismatch is not None:
        default = spec.params_cls()
        try:
            changed = decl.mismatch.params(default)
        except Exception as exc:
            raise ValueError(f"{owner}: its mismatch params function raised "
                             f"{type(exc).__name__}: {exc}") from None
        if not isinstance(changed, spec.params_cls):
            raise TypeError(f"{owner}: its mismatch params function must return a "
                            f"{spec.params_cls.__name__}, got {type(changed).__name__}")
    return parts


def _load_part(owner: str, part: str, target: str) -> Any:
    try:
        return load_target(target)
    except Exception as exc:
        raise ValueError(f"{owner}: its {part} {target!r} cannot be loaded: "
                         f"{type(exc).__name__}: {exc}") from None


def _resolve_spec(decl: _Declaration) -> PlantSpec:
    spec = decl.spec
    if not isinstance(spec, str):
        return spec
    owner = f"plant {decl.name!r}"
    obj = _load_part(owner, "spec", spec)
    if not isinstance(obj, _spec_class()):
        raise TypeError(f"{owner}: {spec!r} must name a PlantSpec, got {type(obj).__name__}")
    if obj.name != decl.name:
        raise ValueError(f"{owner}: {spec!r} names the spec of {obj.name!r}")
    return obj


# ------------------------------------------------------------------------------ look up
def shipped_plants() -> tuple[str, ...]:
    """Names of the plant packages shipped in :mod:`nmpc_gym.plants` (its subpackages,
    sorted)."""
    import pkgutil

    import nmpc_gym.plants as package

    return tuple(sorted(m.name for m in pkgutil.iter_modules(package.__path__) if m.ispkg))


def _import_shipped(name: str) -> None:
    if name in shipped_plants():
        importlib.import_module(f"nmpc_gym.plants.{name}")


_plugins_loaded = False


def load_plugins() -> tuple[str, ...]:
    """Import the modules of the entry-point group ``nmpc_gym.plants`` (plugin plants;
    once per process, ``import nmpc_gym`` does it). A plugin that fails to import is
    reported with a ``RuntimeWarning`` naming it and skipped. Returns the modules
    imported."""
    global _plugins_loaded
    if _plugins_loaded:
        return ()
    _plugins_loaded = True
    from importlib.metadata import entry_points

    done = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        module = ep.value.partition(":")[0].strip()
        try:
            importlib.import_module(module)
        except Exception as exc:  # a broken plugin must not break import nmpc_gym
            warnings.warn(f"the nmpc_gym plant plugin {ep.name!r} ({module}) cannot be "
                          f"imported: {type(exc).__name__}: {exc}", RuntimeWarning,
                          stacklevel=2)
            continue
        done.append(module)
    return tuple(done)


def _declaration(name: str) -> _Declaration:
    if not isinstance(name, str):
        raise TypeError(f"a plant is named by a string, got {name!r}")
    if name not in _DECLARATIONS:
        _import_shipped(name)
    try:
        return _DECLARATIONS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; registered: {sorted(plant_names())}") \
            from None


def get_plant(name: PlantSpec | str) -> PlantSpec:
    """The registered spec ``name`` (a spec is returned as it is); a plant shipped as
    ``nmpc_gym.plants.<name>`` is imported (and so registered) on first use."""
    if not isinstance(name, str) and isinstance(name, _spec_class()):
        return name
    decl = _declaration(name)
    spec = _SPECS.get(decl.name)
    if spec is None:
        spec = _resolve_spec(decl)
        _SPECS[decl.name] = spec
    return spec


def plant_info(plant: PlantSpec | str) -> PlantInfo:
    """Everything the plant ``plant`` (a name, or a registered spec) declared, its lazy
    parts imported and the whole declaration checked against its spec (once; cached).

    Raises
    ------
    ValueError
        For an unknown plant, an unregistered spec, or a part that fails its checks.
    TypeError
        For a part of the wrong type.
    """
    if not isinstance(plant, str) and isinstance(plant, _spec_class()):
        if _SPECS.get(plant.name) is not plant and (
                plant.name not in _DECLARATIONS or get_plant(plant.name) is not plant):
            raise ValueError(f"the spec {plant.name!r} is not the registered plant of that "
                             "name (register_plant it)")
        plant = plant.name
    info = _INFOS.get(plant)
    if info is not None:
        return info
    decl = _declaration(plant)
    spec = get_plant(plant)
    parts = _check_parts(decl, spec, resolve=True)
    info = PlantInfo(decl.name, spec, decl.env, parts["baseline"], parts["plot"],
                     decl.mismatch, decl.sweeps, parts["tuning"], decl.training, decl.module)
    _INFOS[plant] = info
    return info


def plant_names() -> tuple[str, ...]:
    """Names of the registered plants (the shipped ones imported), sorted."""
    for name in shipped_plants():
        _import_shipped(name)
    return tuple(sorted(_DECLARATIONS))


def declared_envs(shipped_only: bool = False) -> tuple[tuple[str, PlantEnv], ...]:
    """``(plant name, PlantEnv)`` of every declared env (nothing resolved: cheap), the
    shipped plants first in name order; ``shipped_only``: theirs alone."""
    shipped = shipped_plants()
    for name in shipped:
        _import_shipped(name)
    order = [n for n in shipped if n in _DECLARATIONS]
    if not shipped_only:
        order += [n for n in _DECLARATIONS if n not in shipped]
    return tuple((n, _DECLARATIONS[n].env) for n in order if _DECLARATIONS[n].env is not None)


def declared_sweeps() -> tuple[Sweep, ...]:
    """The sweeps the registered plants declared (nothing resolved)."""
    return tuple(w for d in _DECLARATIONS.values() for w in d.sweeps)


def declared_training(name: str) -> Training | None:
    """The training estimates plant ``name`` declared (nothing resolved)."""
    return _declaration(name).training


def watch_envs(watcher: Callable[[PlantEnv], None]) -> None:
    """Call ``watcher(env)`` for every env declared so far and every one declared later
    (how ``import nmpc_gym`` registers them with Gymnasium)."""
    _ENV_WATCHERS.append(watcher)
    for decl in list(_DECLARATIONS.values()):
        if decl.env is not None:
            watcher(decl.env)


def import_modules(modules: Iterable[str] | None) -> None:
    """Import each module of ``modules`` (e.g. a user plant that registers its env id).

    Raises
    ------
    ValueError
        If a module cannot be imported or raises while it is imported (the message
        names it and the cause).
    """
    for name in modules or ():
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"a module to import must be a non-empty name, got {name!r}")
        try:
            importlib.import_module(name.strip())
        except ImportError as exc:
            raise ValueError(f"cannot import the module {name!r}: {exc}") from None
        except Exception as exc:  # whatever the module raises while it is imported
            raise ValueError(f"cannot import the module {name!r}: importing it raised "
                             f"{type(exc).__name__}: {exc}") from None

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
        unmodelled=Unmodelled(...),                         # the `unmodelled` scenario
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

The part types (:class:`~nmpc_gym.plants.offers.PlantEnv`, ...) are in
:mod:`nmpc_gym.plants.offers`.

Registering the same declaration again is a no-op (so is registering a declared plant's
spec alone); a different declaration under a taken name, or an env id another plant
declared, is a ``ValueError``.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from nmpc_gym.plants.offers import (
    SHARED_SWEEPS,
    Baseline,
    Mismatch,
    PlantEnv,
    PlantInfo,
    Sweep,
    Training,
    Unmodelled,
    _is_target,
    _lazy_or,
    load_target,
)

if TYPE_CHECKING:
    from nmpc_gym.plants.spec import PlantSpec

__all__ = [
    "import_modules",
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
    unmodelled: Unmodelled | None = None

    def offers(self) -> tuple:
        """Everything declared beside the spec (for comparing declarations)."""
        return (self.env, self.baseline, self.plot, self.mismatch, self.sweeps, self.tuning,
                self.training, self.unmodelled)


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
    unmodelled: Unmodelled | None = None,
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
                             ("mismatch", mismatch, Mismatch), ("training", training, Training),
                             ("unmodelled", unmodelled, Unmodelled)):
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
                        training, _caller_module(), unmodelled)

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
    if decl.unmodelled is not None:
        if len(decl.unmodelled.friction_sign) != spec.nu:
            raise ValueError(f"{owner}: its unmodelled friction_sign needs one entry per input "
                             f"({spec.nu}), got {decl.unmodelled.friction_sign}")
        if resolve:
            from nmpc_gym.models.friction import check_friction_model

            try:
                model = decl.unmodelled.friction(spec, 1.0)
            except Exception as exc:
                raise ValueError(f"{owner}: its unmodelled friction function raised "
                                 f"{type(exc).__name__}: {exc}") from None
            check_friction_model(f"{owner}: its unmodelled friction", model, spec.nu)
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
                     decl.mismatch, decl.sweeps, parts["tuning"], decl.training, decl.module,
                     decl.unmodelled)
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

"""Env ids on the command lines: any registered tracking env, and short names of the declared ones.

Every program of the project that takes ``--env`` (``python -m nmpc_gym.realtime``,
``nmpc-gym evaluate``, ``nmpc-gym leaderboard``, ``nmpc-gym train``,
the benchmarks) resolves it with :func:`resolve_env_id`, which accepts

- any Gymnasium id whose env is an nmpc_gym :class:`~nmpc_gym.envs.base.TrackingEnv`,
  e.g. a user plant that registers its own id when its module is imported (the programs'
  ``--import MODULE`` option, :func:`import_modules`, imports it first), and
- for the envs the plants declare (:func:`nmpc_gym.plants.registry.declared_envs`: the
  shipped ones, ``nmpc_gym.ENV_IDS``, and any plant declared since) also their short
  names, derived from the declarations: the id without its namespace (``Arm-v0``), without
  its version (``Arm``) and the plant's name (``arm``, ``mobile_robot``), matched
  ignoring case and punctuation.

Everything plant-specific a program needs is then read from the env's plant description
(``env.unwrapped.plant_spec``, or :func:`plant_of` without making the env).
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import gymnasium as gym

import nmpc_gym
from nmpc_gym.plants.registry import import_modules

__all__ = ["env_slug", "import_modules", "plant_of", "resolve_env_id", "short_name",
           "tracking_env_class", "tracking_env_ids", "add_env_arguments"]


def _tracking_env_base() -> type:
    from nmpc_gym.envs.base import TrackingEnv

    return TrackingEnv


def tracking_env_class(env_id: str) -> type | None:
    """The :class:`TrackingEnv` subclass registered as ``env_id``; ``None`` when the id is
    registered but its env is not a tracking env. An entry point that is a factory, not a
    class, is made once to look at its unwrapped env.

    Raises
    ------
    ValueError
        If ``env_id`` is not registered, or its entry point cannot be loaded.
    """
    if env_id not in gym.registry:
        raise ValueError(f"no env {env_id!r} is registered with Gymnasium")
    base = _tracking_env_base()
    entry = gym.registry[env_id].entry_point
    try:
        creator = (gym.envs.registration.load_env_creator(entry) if isinstance(entry, str)
                   else entry)
    except (ImportError, AttributeError, ValueError) as exc:
        raise ValueError(f"cannot load the entry point {entry!r} of {env_id!r}: {exc}") from None
    if isinstance(creator, type):
        return creator if issubclass(creator, base) else None
    env = gym.make(env_id)
    try:
        cls = type(env.unwrapped)
    finally:
        env.close()
    return cls if issubclass(cls, base) else None


def _key(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def short_name(env_id: str) -> str:
    """``nmpc_gym/Arm-v0`` -> ``Arm-v0`` (the folder name of its agents and logs)."""
    return env_id.split("/")[-1]


def env_slug(env_id: str) -> str:
    """``nmpc_gym/MobileRobot-v0`` -> ``mobilerobot`` (for file names)."""
    return _key(short_name(env_id).split("-")[0]) or "env"


def _declared_aliases() -> dict[str, str]:
    """Short name -> env id of every env a plant declares
    (:func:`nmpc_gym.plants.registry.declared_envs`, the shipped plants first): the id
    without its namespace (``Arm-v0``), without its version (``Arm``) and the plant's
    name (``arm``), as :func:`_key` normalises them."""
    from nmpc_gym.plants.registry import declared_envs

    aliases: dict[str, str] = {}
    for plant, env in declared_envs():
        short = short_name(env.id)
        for n in (short, short.split("-")[0], plant):
            aliases.setdefault(_key(n), env.id)
    return aliases


def _short_names_text() -> str:
    """The declared short names, for messages and help texts."""
    from nmpc_gym.plants.registry import declared_envs

    envs = declared_envs()
    names = [plant for plant, _ in envs] + [short_name(env.id) for _, env in envs]
    return ", ".join(names) if names else "none declared"


def tracking_env_ids() -> tuple[str, ...]:
    """The env ids the plants declare (the shipped ones first) and every other registered
    id whose entry point is a tracking env class (or a ``"module:Class"`` string naming one
    outside Gymnasium), e.g. user plants already imported; for messages, so nothing is
    made here."""
    from nmpc_gym.plants.registry import declared_envs

    out = list(nmpc_gym.ENV_IDS) + [env.id for _, env in declared_envs()
                                     if env.id not in nmpc_gym.ENV_IDS]
    base = _tracking_env_base()
    for env_id, spec in gym.registry.items():
        entry = spec.entry_point
        if env_id in out or (isinstance(entry, str) and entry.startswith(
                ("gymnasium.", "ale_py", "shimmy"))):
            continue
        cls = entry
        if isinstance(entry, str):
            try:
                cls = gym.envs.registration.load_env_creator(entry)
            except Exception:  # an id whose module is broken is simply not listed
                continue
        if isinstance(cls, type) and issubclass(cls, base):
            out.append(env_id)
    return tuple(out)


def resolve_env_id(name: str, imports: Iterable[str] | None = None) -> str:
    """The registered id of a tracking env for ``name`` (see the module docstring),
    after importing the modules ``imports``.

    Raises
    ------
    ValueError
        If ``name`` is neither a registered id of a tracking env nor a short name of a
        shipped env (the message says what is known), or a module cannot be imported.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"an env is named by a non-empty string, got {name!r}")
    import_modules(imports)
    if name in gym.registry:
        if tracking_env_class(name) is None:
            raise ValueError(
                f"{name!r} is a Gymnasium env but not an nmpc_gym tracking env "
                "(nmpc_gym.envs.base.TrackingEnv)"
            )
        return name
    env_id = _declared_aliases().get(_key(name))
    if env_id is not None:
        return env_id
    raise ValueError(
        f"unknown env {name!r}; known: {list(tracking_env_ids())}, the short names "
        f"{_short_names_text()}, or any registered id of an nmpc_gym tracking env (a user "
        "plant registers its id when its module is imported: --import MODULE)"
    )


def plant_of(env_id: str):
    """The plant description (:class:`~nmpc_gym.plants.spec.PlantSpec`) of the tracking
    env registered as ``env_id``, without making the env.

    Raises
    ------
    ValueError
        If ``env_id`` is not a registered tracking env.
    """
    from nmpc_gym.plants.spec import get_plant

    cls = tracking_env_class(env_id)
    if cls is None:
        raise ValueError(f"{env_id!r} is not an nmpc_gym tracking env")
    return get_plant(cls.plant)


def add_env_arguments(parser, *, many: bool = True, required: bool = False,
                      default: str | None = None, everywhere: bool = True) -> None:
    """Add the command-line options ``--env`` and ``--import MODULE`` of every nmpc_gym
    program to an ``argparse`` parser (``args.env``; ``args.imports``, a list).

    :param many: ``--env`` may be repeated (``args.env`` a list, ``None`` if not given).
    :param required: ``--env`` must be given.
    :param default: the default of a single ``--env``.
    :param everywhere: the module is imported in every worker process too (help text).
    """
    what = ("env id (any registered nmpc_gym tracking env) or short name of a declared env "
            f"({_short_names_text()})")
    if many:
        parser.add_argument("--env", action="append", default=None, required=required,
                            help=what + "; repeatable, default: the shipped envs")
    else:
        parser.add_argument("--env", default=default, required=required,
                            help=what + (f" (default {default})" if default else ""))
    where = " here and in every worker process" if everywhere else ""
    parser.add_argument("--import", dest="imports", action="append", default=[],
                        metavar="MODULE",
                        help=f"import MODULE before resolving the env ids{where}, e.g. a "
                             "user plant that registers its env id (repeatable)")

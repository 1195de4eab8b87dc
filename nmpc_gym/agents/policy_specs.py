"""Policy specs and the registry of policy kinds: what ``--policy`` names.

:func:`parse_policy` parses a spec (see :mod:`nmpc_gym.agents.registry` for the kinds)
into a :class:`PolicySpec`; each named kind is a :class:`PolicyKind` of the registry
(:func:`policy_kinds`; the built-in ones, and those a user registers with
:func:`register_policy_kind`); :func:`policy_unavailable` says why a kind cannot control a
plant, and :func:`controller_fingerprint` / :func:`model_fingerprint` identify what an
episode's policy was built from. The built-in kinds' factories live in
:mod:`nmpc_gym.agents.registry` and :mod:`nmpc_gym.agents.learned` and are imported when a
policy is made.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "ADAPTIVE_NMPC",
    "FACTORY_KIND",
    "NMPC_KINDS",
    "PolicyKind",
    "PolicySpec",
    "algo_names",
    "controller_fingerprint",
    "mix_agents",
    "model_fingerprint",
    "parse_policy",
    "policy_kinds",
    "policy_kinds_help",
    "policy_unavailable",
    "register_policy_kind",
    "shipped_agents",
    "unregister_policy_kind",
    "variant_unavailable",
]

#: The :attr:`PolicySpec.kind` of a ``module:factory`` spec (no registered name has a
#: colon).
FACTORY_KIND = "module:factory"
#: The store's algorithms and variants of the shipped agents, where the store does not
#: name them itself.
_SHIPPED_ALGOS = ("ppo", "sac", "td3")
_SHIPPED_VARIANTS = ("", "residual", "stack")
#: rl_zoo3's algorithm names, for telling ``ALGO:PATH`` from ``module:factory`` where the
#: RL libraries are not installed (loading then says which extra to install).
_RL_ZOO_ALGOS = ("a2c", "ddpg", "dqn", "ppo", "sac", "td3", "ars", "crossq", "qrdqn", "tqc",
                 "trpo", "ppo_lstm")
_ALGO_LIST = f"{', '.join(_RL_ZOO_ALGOS)}, sbx_<name> (SBX, where installed)"


# ---------------------------------------------------------------------------- the store
def _store(part: str = "store") -> Any:
    """The store of trained agents, imported on first use: :mod:`nmpc_gym.agents.store`,
    or its ``part`` (``"zoo_layout"``, ``"agent_loading"``)."""
    return importlib.import_module(f"nmpc_gym.agents.{part}")


def algo_names() -> tuple[str, ...]:
    """The algorithms of ``ALGO:PATH`` (rl_zoo3's names; SBX's where installed)."""
    try:
        return tuple(_store().ALGO_NAMES)
    except ImportError:  # no rl extra: rl_zoo3's names all the same
        return _RL_ZOO_ALGOS


def shipped_agents() -> tuple[str, ...]:
    """The names of the shipped zoo agents: ``("ppo", "sac", "td3", "ppo-residual", ...)``."""
    names = getattr(_store(), "agent_names", None)
    if callable(names):
        return tuple(names())
    return tuple(f"{a}-{v}" if v else a for v in _SHIPPED_VARIANTS for a in _SHIPPED_ALGOS)


def mix_agents() -> tuple[str, ...]:
    """The store's agent names of the NMPC mixes (``("ppo-nmpc-residual-ocp",)``): the runs
    their policy kinds load (:data:`nmpc_gym.agents.store.NMPC_MIXES`)."""
    store = _store()
    return tuple(store.agent_name(*pair) for pair in getattr(store, "NMPC_MIXES", {}).values())


def _default_zoo() -> Path | None:
    root = _store("zoo_layout").default_zoo()
    return None if root is None else Path(root)


# ---------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` spec.

    :param spec: the spec as given (the ``agent`` name in the results).
    :param kind: the policy kind (``nmpc``, ``baseline``, a registered name, ...), the
        algorithm of a learned agent (``ppo``, ``a2c``, ``ppo_lstm``) or
        :data:`FACTORY_KIND`.
    :param path: the model of ``ALGO:PATH`` (``None``: a shipped agent), or the
        ``module:factory`` of a factory spec.
    :param variant: the zoo variant of a shipped agent (``""``, ``"residual"``, ...).
    """

    spec: str
    kind: str
    path: str | None = None
    variant: str = ""

    @property
    def is_rl(self) -> bool:
        """A learned agent: a shipped one (an NMPC mix's too) or ``ALGO:PATH``."""
        return self.kind != FACTORY_KIND and (self.path is not None or self.agent in
                                              shipped_agents() or self.agent in mix_agents())

    @property
    def mix(self) -> str | None:
        """The policy kind of a shipped NMPC mix (``"nmpc-residual"``: its store agent
        ``ppo-nmpc-residual-ocp`` runs on top of an NMPC), ``None`` for any other spec."""
        if self.path is not None or self.kind == FACTORY_KIND:
            return None
        return next((name for name, k in _KINDS.items() if k.agent == self.agent), None)

    @property
    def is_shipped(self) -> bool:
        """A shipped agent of the zoo (all its training seeds), not a user's model."""
        return self.is_rl and self.path is None

    @property
    def is_factory(self) -> bool:
        """A ``module:factory`` spec."""
        return self.kind == FACTORY_KIND

    @property
    def agent(self) -> str:
        """The zoo agent name (``ppo``, ``ppo-residual``) or the policy kind."""
        return f"{self.kind}-{self.variant}" if self.variant else self.kind

    def model_path(self) -> Path:
        """The model zip of ``ALGO:PATH``: ``PATH`` itself, or in a folder the model its
        ``config.json`` names, ``model.zip``, or a run folder's ``<EnvName>.zip``
        (rl-baselines3-zoo layout, ``<EnvName>_<exp id>/``)."""
        if not self.is_rl or self.path is None:
            raise ValueError(f"{self.spec!r} is not a user-trained RL agent (ALGO:PATH)")
        path = Path(self.path)
        if not path.is_dir():
            return path
        try:
            return _store("agent_loading").agent_info(path).model_file
        except (OSError, ValueError):  # no model, or a damaged record (reported at loading)
            return _store("zoo_layout").model_path(path) or path / "model.zip"

    def label(self, plant: str | None = None) -> str:
        """A readable name for the reports (``plant``: the env's plant name, which names
        its classical baseline)."""
        if self.is_factory:
            return str(self.path)
        if self.mix is not None:
            return str(_KINDS[self.mix].label)
        if self.is_rl:
            return (self.kind.upper() + (f" ({self.variant})" if self.variant else "")
                    + ("" if self.path is None else f" ({self.path})"))
        kind = _KINDS.get(self.kind)
        if kind is None:
            return self.kind
        return kind.label(plant) if callable(kind.label) else kind.label


@dataclass(frozen=True)
class PolicyKind:
    """One kind of policy of the registry.

    :param name: its ``--policy`` name.
    :param label: its name in the reports, or a function of the plant's name giving it.
    :param factory: ``factory(env, spec) -> policy`` (an object with ``predict()``).
    :param unavailable: ``unavailable(plant_spec) -> str | None``: why it cannot control
        a plant (``None``: it can; no function: every plant).
    :param learned: whether it is a shipped agent with trained runs (:func:`agent_runs`).
    :param builtin: whether it is one of this package's kinds (not registered by a user).
    :param agent: the store's agent whose runs a learned kind loads where it is not the
        kind's name (an NMPC mix: ``nmpc-residual`` loads ``ppo-nmpc-residual-ocp``,
        :data:`nmpc_gym.agents.store.NMPC_MIXES`); ``None``: the kind's name.
    :param variant_unavailable: ``variant_unavailable(env_id, plant_variant) -> str |
        None``: why the kind cannot run a plant variant of the env although it can
        control the plant (``nmpc-learned`` without a model learned on it); ``None``:
        every variant.
    :param zoo_files: whether the kind reads files of the agent zoo (a learned friction
        model, tuned settings): its ``factory``, ``unavailable`` and
        ``variant_unavailable`` then take the zoo as the keyword ``zoo`` (``None``: the
        default zoo). The built-in ones' files (``nmpc-learned``, ``nmpc-learned-nf``,
        ``nmpc-tuned``) are part of their controller fingerprint.
    """

    name: str
    label: str | Callable[[str | None], str]
    factory: Callable[..., Any]
    unavailable: Callable[[Any], str | None] | None = None
    learned: bool = False
    builtin: bool = True
    agent: str | None = None
    variant_unavailable: Callable[..., str | None] | None = None
    zoo_files: bool = False


# ---------------------------------------------------------------------------- built-ins
#: The adaptive NMPC variants: ``kind -> (label, estimate parameters, adapt R)``
#: (:func:`nmpc_gym.agents.estimator_settings.adaptive_settings`); ``nmpc-pe`` and
#: ``nmpc-ar`` are the ablations of ``nmpc-adaptive``.
ADAPTIVE_NMPC = {
    "nmpc-adaptive": ("NMPC+adaptive EKF (parameters + noise)", True, True),
    "nmpc-pe": ("NMPC+EKF (parameter estimation)", True, False),
    "nmpc-ar": ("NMPC+EKF (adaptive noise)", False, True),
}
#: The NMPC + EKF policy kinds (built by :class:`~nmpc_gym.agents.NMPCPolicy`).
#: The NMPC + adaptive EKF with a friction model learned from closed-loop data, by form
#: (:mod:`nmpc_gym.agents.learned_friction`: a residual network, a neuro-fuzzy model).
LEARNED_MODEL_KINDS = ("nmpc-learned", "nmpc-learned-nf")
NMPC_KINDS = ("nmpc", "nmpc-cg", "nmpc-nf", *ADAPTIVE_NMPC, *LEARNED_MODEL_KINDS,
              "nmpc-tuned")


def _info(plant: Any) -> Any:
    """What the plant ``plant`` (a name or spec) declares
    (:func:`nmpc_gym.plants.registry.plant_info`)."""
    from nmpc_gym.plants.registry import plant_info

    return plant_info(plant)


def _tuning(plant: Any) -> Any:
    """The plant's declared tuning (``None``: it declares none)."""
    return _info(plant).tuning


def _declaring(what: str, has: Callable[[Any], bool]) -> str:
    """The registered plants whose declaration has ``what`` (for messages)."""
    from nmpc_gym.plants.registry import plant_names

    names = []
    for name in plant_names():
        try:
            if has(_info(name)):
                names.append(name)
        except (TypeError, ValueError):  # a broken declaration is reported where it is used
            continue
    return f"plants declaring {what}: {names}"


def _no_baseline(plant: Any) -> str | None:
    if _info(plant).baseline is not None:
        return None
    return (f"the plant {plant.name!r} declares no classical baseline ("
            f"{_declaring('one', lambda i: i.baseline is not None)}; declare one with "
            "register_plant(..., baseline=Baseline(name, factory)))")


def _baseline_label(plant: str | None) -> str:
    if plant is None:
        return "baseline"
    try:
        entry = _info(plant).baseline
    except ValueError:  # not a registered plant
        return "baseline"
    return "baseline" if entry is None else entry.name


def _no_neuro_fuzzy(plant: Any) -> str | None:
    tuning = _tuning(plant)
    if tuning is not None and tuning.neuro_fuzzy is not None:
        return None
    return (f"nmpc-nf needs a neuro-fuzzy friction model identified on the plant (the "
            f"neuro_fuzzy of its tuning); the plant {plant.name!r} declares none ("
            f"{_declaring('one', lambda i: i.tuning is not None and i.tuning.neuro_fuzzy)})")


def _no_adaptive(kind: str) -> Callable[[Any], str | None]:
    def why(plant: Any) -> str | None:
        tuning = _tuning(plant)
        if tuning is not None and tuning.adaptive is not None:
            return None
        return (f"{kind} needs the plant's adaptive estimator (the adaptive of its tuning: "
                f"what its EKF estimates beside the disturbance); the plant {plant.name!r} "
                "declares none (use nmpc)")
    return why


def _factory(module: str, name: str) -> Callable[[Any, PolicySpec], Any]:
    """The built-in factory ``name`` of ``nmpc_gym.agents.<module>`` (the NMPC, baseline,
    zero and random policies of :mod:`nmpc_gym.agents.registry`, the shipped agents of
    :mod:`nmpc_gym.agents.learned`), imported when a policy is made: those modules stand
    on this one, and parsing a spec needs none of them."""

    def factory(env: Any, spec: PolicySpec, **kwargs: Any) -> Any:
        return getattr(importlib.import_module(f"nmpc_gym.agents.{module}"), name)(
            env, spec, **kwargs)

    factory.__name__ = factory.__qualname__ = name
    return factory


def _builtin_kinds() -> dict[str, PolicyKind]:
    nmpc = _factory("registry", "_nmpc")
    kinds = {
        "nmpc": PolicyKind("nmpc", "NMPC+EKF (Gauss-Newton)", nmpc),
        "nmpc-cg": PolicyKind("nmpc-cg", "NMPC+EKF (CG, paper)", nmpc),
        "nmpc-nf": PolicyKind("nmpc-nf", "NMPC+EKF (neuro-fuzzy friction)", nmpc,
                              _no_neuro_fuzzy),
    }
    for name, (label, _, _) in ADAPTIVE_NMPC.items():
        kinds[name] = PolicyKind(name, label, nmpc, _no_adaptive(name))
    kinds["baseline"] = PolicyKind("baseline", _baseline_label, _factory("registry", "_baseline"),
                                   _no_baseline)
    kinds["random"] = PolicyKind("random", "random", _factory("registry", "_random"))
    kinds["zero"] = PolicyKind("zero", "zero", _factory("registry", "_zero"))
    for name in shipped_agents():
        algo, _, variant = name.partition("-")
        label = algo.upper() + (f" ({variant})" if variant else "")
        kinds[name] = PolicyKind(name, label, _factory("learned", "_learned"), learned=True)
    # the NMPC mixes: a learned agent on top of NMPC + adaptive EKF (every shipped
    # training seed, as the agents above)
    for name, (algo, variant) in _store().NMPC_MIXES.items():
        standalone = name in _store().STANDALONE_MIXES
        kinds[name] = PolicyKind(name, _MIX_LABELS.get(name, name),
                                 _factory("learned", "_learned") if standalone else
                                 _factory("registry", "_nmpc_mix"),
                                 None if standalone else _no_adaptive(name),
                                 learned=True, agent=_store().agent_name(algo, variant))
    # a learned friction model inside NMPC + adaptive EKF, and NMPC + adaptive EKF tuned by
    # a black-box search: NMPC policies (batched in the evaluation)
    for name, label in zip(LEARNED_MODEL_KINDS, ("NMPC+adaptive EKF + learned friction",
                                                 "NMPC+adaptive EKF + learned neuro-fuzzy "
                                                 "friction")):
        kinds[name] = PolicyKind(name, label, _factory("learned_friction", "learned_kind"),
                                 _no_learned(name), variant_unavailable=_no_learned_variant(name),
                                 zoo_files=True)
    kinds["nmpc-tuned"] = PolicyKind(
        "nmpc-tuned", "NMPC+adaptive EKF (tuned)", _factory("tuned", "tuned_kind"),
        _no_tuned, zoo_files=True)
    return kinds


#: The report labels of the NMPC mixes.
_MIX_LABELS = {"nmpc-residual": "NMPC+adaptive EKF + PPO residual",
               "nmpc-distilled": "NMPC+adaptive EKF distilled (DAgger MLP)"}


def _no_learned(kind: str) -> Callable[[Any], str | None]:
    def why_not(plant: Any, zoo: str | Path | None = None) -> str | None:
        why = _no_adaptive(kind)(plant)
        if why is not None:
            return why
        if _info(plant).unmodelled is None:
            return (f"{kind} needs to know how the plant's friction enters (the "
                    f"friction_velocity and friction_sign of register_plant(..., unmodelled="
                    f"Unmodelled(...))); the plant {plant.name!r} declares none")
        from nmpc_gym.agents.learned_friction import learn_command, learned_files

        if not learned_files(plant, zoo, kind=kind):
            cmd = learn_command("ENV", "default", kind).replace(
                "--scenario default", "--scenario default --scenario unmodelled ...")
            return (f"no {kind} model learned on the plant {plant.name!r} in the agent zoo "
                    f"(make them with `{cmd}`, one per scenario that changes the plant)")
        return None

    return why_not


def _no_learned_variant(kind: str) -> Callable[[str, str], str | None]:
    def why_not(env_id: str, variant: str, zoo: str | Path | None = None) -> str | None:
        from nmpc_gym.agents.learned_friction import learn_command, learned_path

        path = learned_path(env_id, variant, zoo, kind=kind)
        if path.is_file():
            return None
        return (f"no {kind} model learned on its {variant!r} plant ({path} is missing: "
                f"`{learn_command(env_id, variant, kind)}`)")

    return why_not


def _no_tuned(plant: Any, zoo: str | Path | None = None) -> str | None:
    why = _no_adaptive("nmpc-tuned")(plant)
    if why is not None:
        return why
    from nmpc_gym.agents.tuned import unavailable_reason

    return unavailable_reason(plant, zoo)


_KINDS: dict[str, PolicyKind] = _builtin_kinds()


def policy_kinds() -> dict[str, PolicyKind]:
    """Every named kind, built-in ones first, then the registered ones (``ALGO:PATH`` and
    ``module:factory`` are not named kinds: :func:`policy_kinds_help` lists them)."""
    return dict(_KINDS)


def policy_kinds_help() -> str:
    """The ``--policy`` choices in words (for the programs' help texts)."""
    return (f"{', '.join(_KINDS)}, ALGO:PATH (a trained model; ALGO: "
            f"{_ALGO_LIST}), module:factory (factory(env) -> policy)")


def register_policy_kind(name: str, factory: Callable[..., Any], *, label: str | None = None,
                         unavailable: Callable[[Any], str | None] | None = None
                         ) -> PolicyKind:
    """Register a policy kind ``name``: ``--policy name`` then makes ``factory(env, spec)``.

    :param name: a new name (letters, digits, ``-``, ``_``, ``.``; no ``:``); a kind
        registered before under it is replaced.
    :param factory: called as ``factory(env, spec)`` (the env and the
        :class:`PolicySpec`); returns an object with ``predict()``.
    :param label: its name in the reports (default: ``name``).
    :param unavailable: ``unavailable(plant_spec) -> str | None``: why it cannot control
        a plant (``None`` when it can).
    :raises ValueError: for a name of a built-in kind, an algorithm or a bad name.
    :raises TypeError: when ``factory`` (or ``unavailable``) is not callable with those
        arguments, or ``label`` is not a string.
    """
    if not isinstance(name, str):
        raise TypeError(f"a policy kind is named by a string, got {name!r}")
    key = name.strip().lower()
    if not key or not all(c.isalnum() or c in "-_." for c in key):
        raise ValueError(f"a policy kind's name is letters, digits, '-', '_' and '.', got "
                         f"{name!r}")
    existing = _KINDS.get(key)
    if (existing is not None and existing.builtin) or _is_algo(key) or key.startswith("sbx_"):
        raise ValueError(f"{key!r} is a built-in policy kind or algorithm; pick another "
                         f"name (built-in: {', '.join(k for k, v in _KINDS.items() if v.builtin)}"
                         f"; algorithms: {_ALGO_LIST})")
    _check_callable("factory", factory, 2)
    if unavailable is not None:
        _check_callable("unavailable", unavailable, 1)
    if label is not None and not isinstance(label, str):
        raise TypeError(f"label must be a string, got {label!r}")
    kind = PolicyKind(key, label or key, factory, unavailable, builtin=False)
    _KINDS[key] = kind
    return kind


def unregister_policy_kind(name: str) -> None:
    """Remove a kind registered with :func:`register_policy_kind` (``ValueError`` for a
    built-in or unknown one)."""
    kind = _KINDS.get(str(name).strip().lower())
    if kind is None or kind.builtin:
        raise ValueError(f"{name!r} is not a registered policy kind (registered: "
                         f"{[k for k, v in _KINDS.items() if not v.builtin]})")
    del _KINDS[kind.name]


def _check_callable(what: str, fn: Any, n_args: int) -> None:
    if not callable(fn):
        raise TypeError(f"{what} must be callable, got {type(fn).__name__}")
    try:
        inspect.signature(fn).bind(*range(n_args))
    except TypeError:
        raise TypeError(f"{what} must take {n_args} positional argument(s) "
                        f"({'env, spec' if n_args == 2 else 'plant_spec'}), got "
                        f"{getattr(fn, '__name__', fn)}{inspect.signature(fn)}") from None
    except ValueError:  # a builtin without a signature: trusted
        pass


def _is_algo(name: str) -> bool:
    """Whether ``name`` is an algorithm of ``ALGO:PATH`` (rl_zoo3's names are known
    without importing the RL libraries; SBX's ``sbx_*`` ones are asked of the store)."""
    return name in _RL_ZOO_ALGOS or (name.startswith("sbx_") and name in algo_names())


def _known() -> str:
    return f"known: {policy_kinds_help()}"


def parse_policy(spec: str) -> PolicySpec:
    """Parse ``nmpc``, ``ppo``, ``a2c:path/model.zip``, ``mypkg.mod:make_policy``, ...;
    ``ValueError`` (listing the kinds) for anything else."""
    if not isinstance(spec, str):
        raise TypeError(f"a policy spec is a string, got {type(spec).__name__} {spec!r}; "
                        f"{_known()}")
    if not spec.strip():
        raise ValueError(f"empty policy spec {spec!r}; {_known()}")
    text = spec.strip()
    head, sep, tail = text.partition(":")
    name = head.strip().lower()
    if sep:
        if _is_algo(name):
            if not tail:
                raise ValueError(f"policy spec {text!r} needs a model path after ':'")
            return PolicySpec(text, name, tail)
        if name in _KINDS:
            raise ValueError(f"policy {name!r} takes no path (got {text!r}; a user's model "
                             f"is ALGO:PATH with ALGO one of {_ALGO_LIST})")
        parts = [*head.split("."), *tail.split(".")]
        if not all(p.isidentifier() for p in parts):
            raise ValueError(f"unknown policy {text!r}: neither ALGO:PATH (ALGO one of "
                             f"{_ALGO_LIST}) nor module:factory; {_known()}")
        return PolicySpec(text, FACTORY_KIND, text)
    if name not in _KINDS:
        hint = f" ({name} needs a model: {name}:PATH)" if _is_algo(name) else ""
        raise ValueError(f"unknown policy {text!r}{hint}; {_known()}")
    if _KINDS[name].learned:  # the store's agent: algo-variant
        algo, _, variant = (_KINDS[name].agent or name).partition("-")
        return PolicySpec(text, algo, None, variant)
    return PolicySpec(text, name)


def _as_spec(spec: str | PolicySpec) -> PolicySpec:
    if isinstance(spec, PolicySpec):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"a policy spec is a string or a PolicySpec, got {spec!r}")
    return parse_policy(spec)


def _zoo_kw(kind: PolicyKind, zoo: str | Path | None) -> dict[str, Any]:
    """``{"zoo": zoo}`` for a kind that reads the zoo's files, else nothing (a user's
    kind is called as registered)."""
    return {"zoo": zoo} if kind.zoo_files else {}


def variant_unavailable(spec: str | PolicySpec, env_id: str, variant: str,
                        zoo: str | Path | None = None) -> str | None:
    """Why the policy of ``spec`` cannot run the plant variant ``variant`` of ``env_id``
    (:attr:`PolicyKind.variant_unavailable`; ``zoo``: where a kind that reads the zoo's
    files looks, default the default zoo), or None."""
    spec = _as_spec(spec)
    kind = None if spec.is_rl or spec.is_factory else _KINDS.get(spec.kind)
    if kind is None or kind.variant_unavailable is None:
        return None
    return kind.variant_unavailable(env_id, variant, **_zoo_kw(kind, zoo))


def policy_unavailable(spec: str | PolicySpec, plant: Any, zoo: str | Path | None = None
                       ) -> str | None:
    """Why the policy of ``spec`` cannot control ``plant`` (a plant name or spec), or
    ``None`` when it can (learned models are checked when they are loaded; ``zoo``: where
    a kind that reads the zoo's files looks, default the default zoo)."""
    from nmpc_gym.plants.spec import get_plant

    spec = _as_spec(spec)
    if spec.mix is not None:
        kind = _KINDS[spec.mix]
    else:
        kind = None if spec.is_rl or spec.is_factory else _KINDS.get(spec.kind)
    if kind is None or kind.unavailable is None:
        return None
    return kind.unavailable(get_plant(plant), **_zoo_kw(kind, zoo))


def controller_fingerprint(spec: str | PolicySpec, plant: Any, zoo: str | Path | None = None
                           ) -> str | None:
    """``"settings-<16 hex digits>"``: a hash of what an NMPC variant of ``spec`` builds
    itself from (the policy kind, the plant's declared tuning: its NMPC and EKF settings,
    the adaptive EKF of the adaptive variants, and the nominal parameters), ``None`` for
    other policies. It is an episode's ``model`` (as a learned policy's model fingerprint
    is), so that retuned weights or covariances make
    the episodes run again instead of being reused from a results file; code changes are
    not tracked (start a new results file for those). The kinds that read the zoo's files
    (``zoo``, default the default zoo) hash those files too, so that a refit or another
    zoo reruns them."""
    spec = _as_spec(spec)
    if spec.kind not in NMPC_KINDS or spec.path is not None:
        return None
    import json

    from nmpc_gym.plants.spec import get_plant

    p = get_plant(plant)
    tuning = _tuning(p)
    settings = {} if tuning is None else tuning.fingerprint()
    if spec.kind not in (*ADAPTIVE_NMPC, *LEARNED_MODEL_KINDS, "nmpc-tuned"):
        settings.pop("adaptive", None)
    if spec.kind != "nmpc-nf":
        settings.pop("neuro_fuzzy", None)
    parts = {"kind": spec.kind, **settings, "params": repr(p.params_cls())}
    if spec.kind in (*LEARNED_MODEL_KINDS, "nmpc-tuned"):  # their files: a refit reruns
        from nmpc_gym.agents import learned_friction, tuned

        files = (learned_friction.learned_files(p, zoo, kind=spec.kind)
                 if spec.kind in LEARNED_MODEL_KINDS else tuned.tuned_files(p, zoo))
        parts["files"] = {f"{f.parent.name}/{f.name}": hashlib.sha256(f.read_bytes()).hexdigest()
                          for f in files}
    text = json.dumps(parts, sort_keys=True, default=repr)
    return "settings-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def model_fingerprint(path: str | Path) -> str:
    """The first 16 hex digits of the SHA-256 of a model file: part of an episode's
    identity, so that a retrained agent's episodes are run again, never reused."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]

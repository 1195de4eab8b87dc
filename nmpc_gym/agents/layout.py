"""The seam between an env and a policy: what a policy may know of an env, and the batch
convention of stable-baselines3's ``predict()``.

A policy reads nothing of an env but its public layout attributes (``plant``, ``dt``,
``u_low``, ``u_high``, ``measurement_slice``, ``preview_slice``, ``preview_shape``,
``reference_columns`` and the observation space): :class:`EnvLayout` collects them. It
never sees the env's true state or its params; a controller that needs a plant model
holds its own params instance (its nominal model) and looks up the plant's description
by the name in :attr:`EnvLayout.plant`.

What ``EnvLayout.from_env`` (and so every policy's ``for_env``) accepts
----------------------------------------------------------------------

- a single env, wrapped or not;
- a stable-baselines3 ``VecEnv`` (``DummyVecEnv``, ``SubprocVecEnv``, with ``VecEnvWrapper``
  layers such as ``VecMonitor``);
- a Gymnasium ``VectorEnv`` (``SyncVectorEnv``, ``AsyncVectorEnv``, the native
  :class:`~nmpc_gym.envs.vector.TrackingVectorEnv`, with ``VectorWrapper`` layers).

The layout of a vector env is that of its sub-envs, which must all have the same layout
(else ``ValueError`` naming the first difference). Sub-envs in this process
(``DummyVecEnv``, ``SyncVectorEnv``, the native vector env) are read directly; those of
another process (``SubprocVecEnv``, ``AsyncVectorEnv``) attribute by attribute through the
vector env's ``get_attr``, without sending the env itself.

A policy must see the env's own observations and send the env's own actions, so the
wrapper chain is walked once, outermost layer first, and each layer is judged by one rule
(one function, ``_changes``); the first layer that changes observations or actions is refused with
a ``ValueError`` naming it. A layer changes them if

1. it transforms every observation or action: a Gymnasium ``ObservationWrapper`` or
   ``ActionWrapper`` (``NormalizeObservation``, ``TransformObservation``,
   ``FlattenObservation``, ``RescaleAction``, ...) or their vector equivalents
   (``VectorObservationWrapper``, ``VectorActionWrapper``), stable-baselines3's
   ``VecNormalize`` with ``norm_obs=True``; except ``ClipAction`` on an action box of
   [-1, 1], which the env clips to anyway;
2. it changes which observations the policy sees or how long an action acts, while being
   a plain wrapper: ``FrameStackObservation``, ``MaxAndSkipObservation``,
   ``RepeatAction``, ``AtariPreprocessing``, ``VecFrameStack``, ``VecTransposeImage``,
   ``VecExtractDictObs``;
3. its observation or action space differs from that of the layer it wraps.

Every other layer is a pass-through and accepted: ``TimeLimit``, ``OrderEnforcing``,
``PassiveEnvChecker``, ``RecordEpisodeStatistics``, ``RecordVideo``, reward wrappers,
stable-baselines3's ``Monitor`` and ``VecMonitor``, a plain ``gym.Wrapper`` that leaves
the spaces alone (one that alters observations in ``step`` without declaring it cannot be
told apart). A sub-env of another process is judged by the wrappers its ``spec`` records
(``gym.make`` and every ``gym.Wrapper`` on top of it add theirs there) with rules 1 and 2;
one made without a spec shows no wrapper chain, and only its spaces' shapes are checked.
Build the policy from the raw env (or one wrapped only by pass-throughs) and add the
refused wrappers after building the policy, for the learner that needs them.

:func:`parse_batch` validates a ``predict()`` call's observations the way
``evaluate_policy`` sends them (``(n_envs, obs_dim)``, or one observation) together with
``episode_start``; :meth:`EnvLayout.parse` (what the shipped policies call) also refuses
non-finite entries, naming them.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import (
    VectorActionWrapper,
    VectorEnv,
    VectorObservationWrapper,
    VectorWrapper,
)

__all__ = ["EnvLayout", "parse_batch"]

_NEEDED = ("plant", "dt", "u_low", "u_high", "measurement_slice", "preview_slice",
           "preview_shape", "reference_columns", "observation_space")
#: Layout attributes with a default where an env lacks them
_OPTIONAL = {"action_mode": "plain", "control_steps": 1}
_TO_DO = "pass the raw env to for_env (or one wrapped only by pass-through wrappers) and " \
         "wrap it after building the policy"
#: Plain wrappers that change which observations a policy sees or how long an action acts
#: (rule 2 of the module docstring), by module and class name
_STREAM_WRAPPERS = (
    ("gymnasium.wrappers", "FrameStackObservation"),
    ("gymnasium.wrappers", "MaxAndSkipObservation"),
    ("gymnasium.wrappers", "RepeatAction"),
    ("gymnasium.wrappers", "AtariPreprocessing"),
    ("stable_baselines3.common.vec_env", "VecFrameStack"),
    ("stable_baselines3.common.vec_env", "VecTransposeImage"),
    ("stable_baselines3.common.vec_env", "VecExtractDictObs"),
)
_CLIP_ACTIONS = (("gymnasium.wrappers", "ClipAction"), ("gymnasium.wrappers.vector", "ClipAction"))


def _classes(names: tuple[tuple[str, str], ...]) -> tuple[type, ...]:
    """The classes of ``(module, name)`` pairs whose module is imported already (an object of
    a module never imported cannot exist)."""
    out = []
    for module, name in names:
        mod = sys.modules.get(module)
        try:  # gymnasium.wrappers imports its classes on first access
            cls = getattr(mod, name, None) if mod is not None else None
        except ImportError:
            cls = None
        if isinstance(cls, type):
            out.append(cls)
    return tuple(out)


def _sb3(name: str) -> type | None:
    """stable-baselines3's vec-env class ``name`` where stable-baselines3 is in use."""
    found = _classes([("stable_baselines3.common.vec_env", name)])
    return found[0] if found else None


def _unit_box(space: Any) -> bool:
    return (isinstance(space, spaces.Box) and bool(np.all(space.low == -1.0))
            and bool(np.all(space.high == 1.0)))


def _changes(layer: Any, spaces_pair: tuple | None = None) -> str | None:
    """Why the wrapper ``layer`` changes the observations or actions a policy sees or
    sends, or ``None`` where it passes them through: the one rule of the module docstring.

    :param layer: a wrapper instance, or a wrapper class (a sub-env of another process).
    :param spaces_pair: ``((observation space, inner's), (action space, inner's))`` of an
        instance and the layer it wraps, for rule 3; ``None`` (a class) skips that rule and
        takes a ``ClipAction`` as clipping to the env's own [-1, 1] box.
    """
    is_a = layer if isinstance(layer, type) else type(layer)
    if issubclass(is_a, _classes(_CLIP_ACTIONS)) and (
            spaces_pair is None or _unit_box(spaces_pair[1][1])):
        return None
    if issubclass(is_a, (gym.ObservationWrapper, VectorObservationWrapper)):
        return "it transforms every observation"
    if issubclass(is_a, (gym.ActionWrapper, VectorActionWrapper)):
        return "it transforms every action"
    normalize = _sb3("VecNormalize")
    if normalize is not None and issubclass(is_a, normalize) and getattr(layer, "norm_obs", True):
        return "it normalizes the observations (norm_obs=True)"
    if issubclass(is_a, _classes(_STREAM_WRAPPERS)):
        return "it changes which observations are seen or how long an action acts"
    if spaces_pair is not None:
        for what, (outer, inner) in zip(("observation", "action"), spaces_pair):
            if outer != inner:
                return f"its {what} space {outer} differs from the env's {inner}"
    return None


def _layer(env: Any) -> tuple[Any, tuple] | None:
    """``(inner, ((obs space, inner's), (action space, inner's)))`` of a wrapper layer, or
    ``None`` where ``env`` is no wrapper (a base env or a base vector env)."""
    vec_wrapper = _sb3("VecEnvWrapper")
    if vec_wrapper is not None and isinstance(env, vec_wrapper):
        inner = env.venv
        names = ("observation_space", "action_space")
    elif isinstance(env, VectorWrapper):
        inner = env.env
        names = ("single_observation_space", "single_action_space")
    elif isinstance(env, gym.Wrapper):
        inner = env.env
        names = ("observation_space", "action_space")
    else:
        return None
    return inner, tuple((getattr(env, n), getattr(inner, n)) for n in names)


def _peel(env: Any, where: str = "") -> Any:
    """The innermost env of ``env``'s wrapper chain, walked once; ``ValueError`` naming the
    first layer that changes observations or actions."""
    while (step := _layer(env)) is not None:
        inner, pair = step
        reason = _changes(env, pair)
        if reason is not None:
            _refuse(type(env).__name__, reason, where)
        env = inner
    return env


def _refuse(name: str, reason: str, where: str) -> None:
    raise ValueError(
        f"{name}{where} changes what a policy reads or sends ({reason}); a policy must see "
        f"the env's own observations and actions: {_TO_DO}"
    )


def _is_vector(env: Any) -> bool:
    vec = _sb3("VecEnv")
    return isinstance(env, VectorEnv) or (vec is not None and isinstance(env, vec))


_Reader = tuple[Callable[[str], Any], str]


def _readers(env: Any) -> list[_Reader]:
    """``(read, label)`` per sub-env of the (peeled) env ``env`` (the env itself where it is
    a single env): ``read(name)`` gives the sub-env's attribute ``name`` (``AttributeError``
    where it is missing), ``label`` names the sub-env in messages."""
    if not _is_vector(env):
        base = getattr(env, "unwrapped", env)
        return [(lambda name, b=base: getattr(b, name), type(base).__name__)]
    subs = getattr(env, "envs", None)
    if isinstance(subs, (list, tuple)) and subs and all(isinstance(e, gym.Env) for e in subs):
        readers = []
        for i, sub in enumerate(subs):
            base = _peel(sub, f" (sub-env {i})")
            readers.extend(_readers(getattr(base, "unwrapped", base)))
        return readers
    return _remote_readers(env)


def _remote_readers(venv: Any) -> list[_Reader]:
    """Readers of the sub-envs of another process, through ``venv.get_attr``; their
    wrappers are judged from their ``spec`` (rules 1 and 2 of the module docstring)."""
    cache: dict[str, list] = {}

    def present(name: str) -> bool:
        """Whether every sub-env has ``name`` (a worker ends on the error of a missing one)."""
        if isinstance(venv, VectorEnv):
            return all(venv.call("has_wrapper_attr", name))
        has = getattr(venv, "has_attr", None)
        return has is None or bool(has(name))

    def column(name: str) -> list:
        if name not in cache:
            if not present(name):
                raise AttributeError(name)
            cache[name] = list(venv.get_attr(name))
        return cache[name]

    try:
        specs = column("spec")
    except AttributeError:
        specs = []
    for i, spec in enumerate(specs):
        for wrapper in getattr(spec, "additional_wrappers", ()) if spec is not None else ():
            cls = _entry_class(wrapper.entry_point)
            if cls is not None and (reason := _changes(cls)) is not None:
                _refuse(cls.__name__, reason, f" (sub-env {i})")
    n = int(venv.num_envs)
    label = type(venv).__name__
    return [(lambda name, i=i: column(name)[i], f"sub-env {i} of the {label}")
            for i in range(n)]


def _entry_class(entry_point: Any) -> type | None:
    """The class of a wrapper spec's ``"module:Class"`` entry point, or ``None``."""
    if isinstance(entry_point, type):
        return entry_point
    if not isinstance(entry_point, str) or ":" not in entry_point:
        return None
    module, _, name = entry_point.partition(":")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None
    return cls if isinstance(cls, type) else None


@dataclass(frozen=True, eq=False)
class EnvLayout:
    """What a policy needs to know about an env, read from its public attributes.

    Two layouts are equal where every field is (:meth:`difference` names the first that
    is not)."""

    plant: str
    """Name of the plant's registered description (:func:`nmpc_gym.plants.get_plant`)."""
    dt: float
    u_low: np.ndarray
    u_high: np.ndarray
    measurement_slice: slice
    preview_slice: slice
    preview_shape: tuple[int, int]
    reference_columns: tuple[str, ...]
    obs_dim: int
    action_mode: str = "plain"
    """``"plain"`` (the action maps to the input range) or ``"residual"`` (added to the
    env's feedforward)."""
    control_steps: int = 1
    """Samples of ``dt`` one action is held for."""

    @classmethod
    def from_env(cls, env: Any) -> EnvLayout:
        """Read the layout from an env instance: a single env, wrapped or not, or a vector
        env (stable-baselines3 ``VecEnv``, Gymnasium ``VectorEnv``, the native
        :class:`~nmpc_gym.envs.vector.TrackingVectorEnv`), whose sub-envs must share one
        layout. The wrappers are judged as the module docstring says.

        Raises
        ------
        TypeError
            If ``env`` is not an env instance with the layout attributes (an env id is
            not accepted: make the env and pass it).
        ValueError
            If a wrapper changes the observations or actions (naming it), or the sub-envs
            of a vector env differ in their layout (naming the difference).
        """
        if isinstance(env, str):
            raise TypeError(
                f"pass an env instance, not the id {env!r} (e.g. gym.make({env!r}))"
            )
        readers = _readers(_peel(env))
        layouts = [cls._read(read, label) for read, label in readers]
        for i, other in enumerate(layouts[1:], start=1):
            diff = layouts[0].difference(other)
            if diff is not None:
                raise ValueError(
                    f"the sub-envs of a vector env must share one layout; sub-env {i} "
                    f"differs from sub-env 0 in {diff}"
                )
        return layouts[0]

    @classmethod
    def _read(cls, read: Callable[[str], Any], label: str) -> EnvLayout:
        """The layout of one (unwrapped) env ``label``, its attributes read by ``read``."""
        values: dict[str, Any] = {}
        missing = []
        for name in _NEEDED + ("action_space",) + tuple(_OPTIONAL):
            try:
                values[name] = read(name)
            except AttributeError:
                if name in _OPTIONAL:
                    values[name] = _OPTIONAL[name]
                else:
                    missing.append(name)
        if missing:
            raise TypeError(
                f"{label} is not an nmpc_gym tracking env (missing attributes {missing})"
            )
        obs_space, act_space = values["observation_space"], values["action_space"]
        u_low = np.asarray(values["u_low"], dtype=np.float64)
        if not (isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1):
            raise ValueError(
                f"the observation space of {label} is {obs_space}, not the 1-D Box of a "
                f"tracking env: {_TO_DO}"
            )
        if not (isinstance(act_space, spaces.Box) and act_space.shape == u_low.shape):
            raise ValueError(
                f"the action space of {label} is {act_space}, not a Box of one action per "
                f"input {u_low.shape}: {_TO_DO}"
            )
        return cls(
            plant=str(values["plant"]),
            dt=float(values["dt"]),
            u_low=u_low.copy(),
            u_high=np.asarray(values["u_high"], dtype=np.float64).copy(),
            measurement_slice=values["measurement_slice"],
            preview_slice=values["preview_slice"],
            preview_shape=tuple(values["preview_shape"]),
            reference_columns=tuple(values["reference_columns"]),
            obs_dim=int(obs_space.shape[0]),
            action_mode=str(values["action_mode"]),
            control_steps=int(values["control_steps"]),
        )

    def difference(self, other: EnvLayout) -> str | None:
        """``"field: mine vs other's"`` of the first field in which ``other`` differs, or
        ``None`` where the layouts are equal."""
        if not isinstance(other, EnvLayout):
            raise TypeError(f"other must be an EnvLayout, got {type(other).__name__}")
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            same = (np.array_equal(mine, theirs) if isinstance(mine, np.ndarray)
                    else mine == theirs)
            if not same:
                return f"{f.name}: {mine!r} vs {theirs!r}"
        return None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EnvLayout):
            return NotImplemented
        return self.difference(other) is None

    __hash__ = None  # type: ignore[assignment]  # holds arrays
    def require_plain(self, owner: str) -> None:
        """``ValueError`` unless actions map to inputs directly, one per sample (what a
        controller that computes its input itself needs)."""
        if self.action_mode != "plain" or self.control_steps != 1:
            raise ValueError(
                f"{owner} computes the input of every sample itself: make the env with "
                f"action='plain' and control_steps=1 (got action={self.action_mode!r}, "
                f"control_steps={self.control_steps})")

    @property
    def nu(self) -> int:
        return int(self.u_low.shape[0])

    def column(self, name: str) -> int:
        """Index of the reference column ``name`` (``ValueError`` naming the columns)."""
        try:
            return self.reference_columns.index(name)
        except ValueError:
            raise ValueError(
                f"the env's reference has no column {name!r}; it has {self.reference_columns}"
            ) from None

    def entry_name(self, j: int) -> str:
        """Observation entry ``j`` in words: ``"[j] (measurement k)"`` or
        ``"[j] (preview row r, column 'name')"``."""
        m0, m1, _ = self.measurement_slice.indices(self.obs_dim)
        p0, p1, _ = self.preview_slice.indices(self.obs_dim)
        if m0 <= j < m1:
            return f"[{j}] (measurement {j - m0})"
        if p0 <= j < p1:
            row, col = divmod(j - p0, self.preview_shape[1])
            return f"[{j}] (preview row {row}, column {self.reference_columns[col]!r})"
        return f"[{j}]"

    def parse(self, observation, episode_start) -> tuple[np.ndarray, bool, np.ndarray]:
        """:func:`parse_batch` for this layout's observations, which must also be finite:
        ``ValueError`` naming the entries that are not (a policy gives a finite action for
        every finite observation of the right shape; a non-finite one is a broken sensor
        or a bug upstream, which no action should hide)."""
        obs, single, starts = parse_batch(observation, episode_start, self.obs_dim)
        bad = ~np.isfinite(obs)
        if bad.any():
            envs, cols = np.nonzero(bad)
            shown = [f"env {i} {self.entry_name(int(j))} = {obs[i, j]}"
                     for i, j in zip(envs[:6].tolist(), cols[:6].tolist())]
            more = f" and {envs.shape[0] - 6} more" if envs.shape[0] > 6 else ""
            raise ValueError(
                f"observation entries are not finite: {', '.join(shown)}{more}; a policy "
                f"needs finite observations (a sensor that gives none must be handled "
                f"before predict)")
        return obs, single, starts

    def split(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(measurements (n, ny), preview (n, P, n_ref)) of a batch of observations."""
        y = obs[:, self.measurement_slice]
        preview = obs[:, self.preview_slice].reshape((obs.shape[0],) + self.preview_shape)
        return y, preview


def parse_batch(observation, episode_start, obs_dim: int) -> tuple[np.ndarray, bool, np.ndarray]:
    """``(observations (n, obs_dim) float64, single, episode starts (n,) bool)`` of a
    ``predict()`` call, validated; no ``episode_start`` means no env starts an episode.
    An observation that is not real numbers (strings, complex numbers) is a ``TypeError``."""
    if isinstance(observation, (str, bytes)) or np.iscomplexobj(observation):
        raise TypeError(f"observation must be an array of real numbers, got "
                        f"{repr(observation)[:60]}")
    try:
        obs = np.asarray(observation, dtype=np.float64)
    except (TypeError, ValueError) as exc:  # strings, ragged lists, exotic objects
        raise TypeError(f"observation must be an array of real numbers ({exc})") from None
    single = obs.ndim == 1
    if single:
        obs = obs[None, :]
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise ValueError(
            f"observation must have shape ({obs_dim},) or (n_envs, {obs_dim}), got {obs.shape}"
        )
    n = obs.shape[0]
    if episode_start is None:
        return obs, single, np.zeros(n, dtype=bool)
    starts = _episode_starts(episode_start).reshape(-1)
    if starts.shape[0] != n:
        raise ValueError(f"episode_start has {starts.shape[0]} entries for {n} envs")
    return obs, single, starts


def _episode_starts(episode_start) -> np.ndarray:
    """``episode_start`` as a bool array: booleans (Python's or numpy's) and the integers
    0 and 1, alone or in a sequence or array; anything else (a string, a float, NaN) is
    refused rather than read by its truth value."""
    allowed = ("episode_start must be True/False or 0/1 (a bool or int, or a sequence or "
               "array of them, one per env)")
    arr = None
    if not isinstance(episode_start, (str, bytes)):
        try:
            arr = np.asarray(episode_start)
        except (TypeError, ValueError):  # ragged or exotic
            arr = None
    if arr is None or not (arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer)):
        what = "" if arr is None else f" of dtype {arr.dtype}"
        raise TypeError(f"{allowed}, got {episode_start!r}{what}")
    if arr.dtype == np.bool_:
        return arr
    if not np.all((arr == 0) | (arr == 1)):
        raise ValueError(f"{allowed}, got {episode_start!r}")
    return arr != 0

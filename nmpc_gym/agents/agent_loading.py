"""Loading a trained agent of the zoo (:mod:`nmpc_gym.agents.store`) as ``rl_zoo3.enjoy``
runs it: :func:`load_agent` (a run folder, an older agent folder or a model zip) and
:func:`load_run` (a :class:`~nmpc_gym.agents.store.ZooRun`) give a :class:`LoadedAgent`,
the model behind SB3's ``predict`` with its observation statistics, frame stack and
recurrent state; :func:`agent_info` reads where an agent's files are and what it was
trained with, without loading it. An agent that does not fit the env it is loaded for is
refused naming the difference.

**Trust.** Model zips and ``vecnormalize.pkl`` are pickles: loading one runs the code it
names. Load agent folders only from sources you trust. The file names a ``config.json``
gives (``model``, ``vecnormalize``) are resolved inside the agent's folder only.

Loading needs the rl extra (``pip install 'nmpc_gym[rl]'``: torch, stable-baselines3,
sb3_contrib, rl_zoo3); importing this module needs numpy alone.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.agents.store import ZooRun, _algo_table, _known_algo, algo_class
from nmpc_gym.agents.zoo_layout import (
    _CHECKPOINT_RE,
    CONFIG_JSON,
    _check_frame_stack,
    _normalizes,
    _read_json,
    _read_mapping,
    frame_stack,
    model_path,
    saved_env_kwargs,
)

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize

__all__ = [
    "AgentInfo",
    "LoadedAgent",
    "agent_info",
    "load_agent",
    "load_run",
]

#: Env keyword argument -> the env attribute that holds it: what an agent's interface to
#: the env is made of (beyond the spaces), checked by :func:`load_agent`.
_ENV_MODES = {"observation": "observation_mode", "action": "action_mode",
              "control_steps": "control_steps", "preview_steps": "preview_steps"}


class LoadedAgent:
    """A trained agent with what ``rl_zoo3.enjoy`` wraps around it, behind SB3's
    ``predict``: the run's ``VecNormalize`` observation statistics, its frame stack and,
    for a recurrent policy (``ppo_lstm``), the LSTM state.

    :param model: the SB3 model.
    :param vecnormalize: the training ``VecNormalize`` (its observation statistics;
        ``None``: no normalisation).
    :param config: the agent's ``config.json`` (empty when there is none).
    :param frame_stack: observations the policy sees at once (the run's ``frame_stack``;
        1: none). The agent then keeps, per row of the batch it is given, the last
        ``frame_stack`` normalised observations as ``VecFrameStack`` does: oldest first,
        zeros before an episode's first observation.
    :param env_kwargs: the ``gym.make`` keyword arguments the agent was trained with.

    Mark each episode's first observation with ``episode_start`` (SB3's convention; what
    ``evaluate_policy`` and the evaluation's episode runner pass): it restarts that row's
    frame stack and LSTM state. The first call and a change of batch size start every
    row afresh, :meth:`reset` too. A recurrent agent called with ``state=None`` carries
    its LSTM state from call to call itself; a ``state`` given is used instead.
    """

    def __init__(self, model: BaseAlgorithm, vecnormalize: VecNormalize | None,
                 config: dict[str, Any], frame_stack: int = 1,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        self.model = model
        self.vecnormalize = vecnormalize
        self.config = config
        self.frame_stack = _check_frame_stack(frame_stack)
        self.env_kwargs: dict[str, Any] = dict(env_kwargs or {})
        #: Whether the policy is recurrent (sb3_contrib's LSTM policies).
        self.recurrent = hasattr(getattr(model, "policy", None), "lstm_hidden_state_shape")
        self._stack: np.ndarray | None = None
        self._state: Any = None

    def reset(self) -> None:
        """Forget the stacked observations and the LSTM state (new episodes next)."""
        self._stack = None
        self._state = None

    def _stacked(self, obs: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        dim = int(np.prod(self.model.observation_space.shape)) // self.frame_stack
        single = obs.ndim == 1
        rows = obs.reshape(1, -1) if single else obs.reshape(obs.shape[0], -1)
        if rows.shape[1] != dim:
            raise ValueError(f"the agent stacks {self.frame_stack} observations of {dim} "
                             f"values, got observations of {rows.shape[1]}")
        n = rows.shape[0]
        if self._stack is None or self._stack.shape[0] != n:
            self._stack = np.zeros((n, dim * self.frame_stack), dtype=np.float32)
        elif episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
            self._stack[starts] = 0.0
        self._stack[:, :-dim] = self._stack[:, dim:]
        self._stack[:, -dim:] = rows
        return self._stack[0].copy() if single else self._stack.copy()

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The action for ``observation`` (one or a batch), normalised and stacked as in
        training; for a recurrent policy also its next LSTM state (carried here too)."""
        obs = np.asarray(observation, dtype=np.float32)
        if self.vecnormalize is not None and self.vecnormalize.norm_obs:
            obs = self.vecnormalize.normalize_obs(obs).astype(np.float32)
        if self.frame_stack > 1:
            obs = self._stacked(obs, episode_start)
        if not self.recurrent:
            return self.model.predict(obs, state=state, episode_start=episode_start,
                                      deterministic=deterministic)
        if state is None:
            n = 1 if obs.ndim == len(self.model.observation_space.shape) else obs.shape[0]
            if self._state is not None and self._state[0].shape[1] != n:
                self._state = None  # another batch size: new episodes
            state = self._state
        if episode_start is None and state is None:
            episode_start = np.ones(1 if obs.ndim == 1 else obs.shape[0], dtype=bool)
        action, self._state = self.model.predict(obs, state=state, episode_start=episode_start,
                                                 deterministic=deterministic)
        return action, self._state


def _inside(folder: Path, name: object, what: str) -> Path:
    """``folder / name``, refused (``ValueError``) unless it lies inside ``folder``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{folder / CONFIG_JSON}: {what} must be a file name inside the "
                         f"agent folder, got {name!r}")
    path = (folder / name).resolve()
    if not path.is_relative_to(folder.resolve()):
        raise ValueError(f"{folder / CONFIG_JSON}: {what} {name!r} lies outside the agent "
                         f"folder {folder}; an agent folder's files must be inside it")
    return path


def _locate(path: Path) -> tuple[Path, Path, dict[str, Any]]:
    """``(model file, folder, config.json)`` of a run folder (rl_zoo3 layout), an older
    agent folder holding ``model.zip``, or a model zip."""
    if not path.is_dir():
        if not path.is_file():
            raise FileNotFoundError(f"no model file {path}")
        return path, path.parent, _read_json(path.parent / CONFIG_JSON)
    config = _read_json(path / CONFIG_JSON)
    if config.get("model"):
        model = _inside(path, config["model"], "the model")
        if not model.is_file():
            raise FileNotFoundError(f"{path / CONFIG_JSON} names the model {model.name}, "
                                    f"which is missing")
        return model, path, config
    model = model_path(path, config.get("env_id"))
    if model is None and (path / "model.zip").is_file():
        model = path / "model.zip"
    if model is None:
        raise FileNotFoundError(f"no model in {path} (rl_zoo3's <EnvName>.zip, "
                                f"best_model.zip, rl_model_<steps>_steps.zip, or model.zip)")
    return model, path, config


@dataclass(frozen=True)
class AgentInfo:
    """Where a trained agent's files are and what it was trained with, read without
    loading it (:func:`agent_info`)."""

    model_file: Path
    """The model zip (rl_zoo3's choice in a run folder: :func:`model_path`)."""
    folder: Path
    """The agent's folder (a run folder, or the folder holding the model zip)."""
    config: dict = field(default_factory=dict)
    """Its ``config.json`` record (``{}`` for a run of ``rl_zoo3.train`` or a bare zip)."""
    params: Path = Path()
    """The run's ``<EnvName>/`` folder of ``config.yml`` and ``args.yml``."""
    env_kwargs: dict = field(default_factory=dict)
    """The ``gym.make`` keyword arguments it was trained with, as ``rl_zoo3.enjoy`` reads
    them (:func:`saved_env_kwargs`; the record's ``env_kwargs`` for a folder without
    rl_zoo3's files)."""
    seed: int | None = None
    """Its training seed (the record's, else ``args.yml``'s; ``None`` when neither says)."""


def agent_info(path: str | Path) -> AgentInfo:
    """The files and training env kwargs of the agent at ``path`` (a run folder of the
    rl_zoo3 layout, of ``nmpc-gym train`` or ``rl_zoo3.train``, an older agent folder
    holding ``model.zip``, or a model zip); ``FileNotFoundError`` when it has no model,
    ``ValueError`` when its ``config.json`` names a file outside the folder."""
    model_file, folder, config = _locate(Path(path))
    params = _params_folder(model_file, folder)
    args = _read_mapping(params / "args.yml")
    if _read_mapping(params / "config.yml") or args:
        env_kwargs = saved_env_kwargs(params)
    else:
        env_kwargs = dict(config.get("env_kwargs") or {})
    seed = config.get("seed", args.get("seed"))
    seed = int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None
    return AgentInfo(model_file, folder, config, params, env_kwargs, seed)


def _params_folder(model: Path, folder: Path) -> Path:
    """The run's ``<EnvName>/`` folder of hyperparameters and arguments."""
    stem = model.stem if model.parent == folder else ""
    if stem and (folder / stem).is_dir() and stem not in ("best_model",) \
            and not _CHECKPOINT_RE.fullmatch(model.name):
        return folder / stem
    return folder / (folder.name.rsplit("_", 1)[0] if "_" in folder.name else stem)


def _vecnormalize_file(folder: Path, params: Path, config: dict[str, Any],
                       config_yml: dict[str, Any], model: Path) -> Path | None:
    """The statistics the agent was trained with (``ValueError`` when they are missing)."""
    if config.get("vecnormalize"):
        wanted = _inside(folder, config["vecnormalize"], "the vecnormalize statistics")
    elif config_yml:  # rl_zoo3.enjoy: <EnvName>/vecnormalize.pkl when config.yml normalises
        if not _normalizes(config_yml):
            return None
        wanted = params / "vecnormalize.pkl"
    else:  # a bare model: statistics beside it, if any
        found = [c for c in (params / "vecnormalize.pkl", folder / "vecnormalize.pkl")
                 if c.is_file()]
        return found[0] if found else None
    if not wanted.is_file():
        raise ValueError(f"{model} was trained with observation normalisation, but its "
                         f"statistics {wanted} are missing")
    return wanted


def _trained_modes(env_id: str | None, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The env interface (:data:`_ENV_MODES`, by env kwarg name) of
    ``gym.make(env_id, **env_kwargs)``, the env the agent was trained on (only its
    ``env_kwargs`` where that env cannot be made here)."""
    modes = {k: v for k, v in env_kwargs.items() if k in _ENV_MODES}
    if env_id is None:
        return modes
    import gymnasium as gym

    try:
        e = gym.make(env_id, **env_kwargs)
    except Exception:  # an id this process has not registered, or kwargs it refuses
        return modes
    try:
        for key, attr in _ENV_MODES.items():
            value = getattr(e.unwrapped, attr, None)
            if value is not None:
                modes[key] = value.item() if hasattr(value, "item") else value
    finally:
        e.close()
    return modes


def _check_env(model: BaseAlgorithm, trained_on: str | None, modes: dict[str, Any],
               env_kwargs: dict[str, Any], e: gym.Env, path: Path, n_stack: int) -> None:
    """``ValueError`` naming the first difference between the env the agent was trained on
    and ``e``: env id, observation and action spaces, observation/action mode, control
    period, preview."""
    env_id = e.spec.id if e.spec is not None else None
    make = f"make it with gym.make({trained_on or env_id!r}, **{env_kwargs})"
    if trained_on is not None and env_id is not None and trained_on != env_id:
        raise ValueError(f"{path} was trained on {trained_on}, not {env_id}")
    base = e.unwrapped
    for key, attr in _ENV_MODES.items():
        value = getattr(base, attr, None)
        if key in modes and value is not None and value != modes[key]:
            raise ValueError(f"{path} was trained with {key}={modes[key]!r}, the env has "
                             f"{attr}={value!r} ({make})")
    shape = e.observation_space.shape
    stacked = shape[:-1] + (shape[-1] * n_stack,) if shape else shape
    if model.observation_space.shape != stacked:
        raise ValueError(
            f"{path} expects observations of shape {model.observation_space.shape}"
            f"{f' ({n_stack} stacked)' if n_stack > 1 else ''}, {env_id} gives {shape} "
            f"({make})")
    if type(model.action_space) is not type(e.action_space) \
            or model.action_space.shape != e.action_space.shape:
        raise ValueError(f"{path} gives actions {model.action_space}, {env_id} takes "
                         f"{e.action_space} ({make})")


def _algo_of(algo: str | None, config: dict[str, Any], args: dict[str, Any],
             folder: Path, model: Path) -> str:
    name = algo or config.get("algorithm") or args.get("algo")
    if not name and _known_algo(folder.parent.name):  # <root>/<algo>/<EnvName>_<id>/
        name = folder.parent.name
    if not name:
        raise ValueError(f"which algorithm made {model} is not recorded; give algo= (one "
                         f"of {sorted(_algo_table())})")
    return str(name).lower()


def _check_vecnormalize(vecnorm: Any, vn_file: Path, model: Any, n_stack: int | None) -> None:
    """``ValueError`` when the observation statistics ``vecnorm`` are not of the model's
    observations (before frame stacking): e.g. a ``vecnormalize.pkl`` of another env."""
    mean = getattr(getattr(vecnorm, "obs_rms", None), "mean", None)
    shape = tuple(getattr(model.observation_space, "shape", None) or ())
    if not isinstance(mean, np.ndarray) or not shape:  # dict observations: not checked
        return
    want = shape[:-1] + (shape[-1] // max(int(n_stack or 1), 1),)
    if mean.shape != want:
        raise ValueError(f"{vn_file} holds statistics of observations of shape {mean.shape}, "
                         f"but the model's observations have shape {want}: it belongs to "
                         "another agent or env; restore the agent's own vecnormalize.pkl")


def load_agent(path: str | Path, algo: str | None = None, env: gym.Env | str | None = None,
               device: str = "cpu") -> LoadedAgent:
    """Load a trained agent as ``rl_zoo3.enjoy`` runs it: ``path`` is a run folder of the
    rl_zoo3 layout (of ``nmpc-gym train`` or ``rl_zoo3.train``), an older agent folder
    holding ``model.zip``, or a model zip; any algorithm of :data:`ALGO_NAMES`.

    :param algo: the rl_zoo3 algorithm name (default: the run's record, ``args.yml``'s
        ``algo`` or the ``<algo>/`` folder the run lies in).
    :param env: an env or env id the agent must fit: the env id it was trained on, the
        observation and action spaces, and the observation/action mode, control period
        (``control_steps``) and preview of its training env; a mismatch raises
        ``ValueError`` naming it. An env id is made with the agent's env kwargs.
    :param device: torch device.
    """
    info = agent_info(path)
    model_file, folder, config, params = info.model_file, info.folder, info.config, info.params
    config_yml = _read_mapping(params / "config.yml")
    args = _read_mapping(params / "args.yml")
    env_kwargs = dict(info.env_kwargs)
    cls = algo_class(_algo_of(algo, config, args, folder, model_file))
    kwargs: dict[str, Any] = {}
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    if issubclass(cls, OffPolicyAlgorithm):  # as rl_zoo3.enjoy: no replay buffer to fill
        kwargs["buffer_size"] = 1
    try:
        model = cls.load(str(model_file), device=device, **kwargs)
    except (TypeError, AttributeError, KeyError) as exc:  # e.g. a TD3 zip loaded as PPO
        raise ValueError(f"{model_file} cannot be loaded as a {cls.__name__} model "
                         f"({type(exc).__name__}: {exc}); was it trained with another "
                         f"algorithm? Name the one it was trained with (ALGO:PATH, "
                         f"algo=...)") from None
    n_stack = frame_stack(config) if "frame_stack" in config else frame_stack(config_yml)
    if env is not None:
        import gymnasium as gym

        trained_on = config.get("env_id") or args.get("env")
        made = isinstance(env, str)
        if made:  # a user plant's module registers its id
            from nmpc_gym.plants.registry import import_modules

            import_modules(config.get("imports") or ())
        e = gym.make(env, **env_kwargs) if made else env
        modes = dict(config.get("env_modes") or {})
        if not modes:
            modes = _trained_modes(trained_on, env_kwargs)
        else:  # the record's attribute names -> env kwarg names
            inverse = {attr: key for key, attr in _ENV_MODES.items()}
            modes = {inverse.get(k, k): v for k, v in modes.items()}
        try:
            _check_env(model, trained_on, modes, env_kwargs, e, model_file, n_stack)
        finally:
            if made:
                e.close()
    vecnorm = None
    vn_file = _vecnormalize_file(folder, params, config, config_yml, model_file)
    if vn_file is not None:
        with open(vn_file, "rb") as f:
            vecnorm = pickle.load(f)  # noqa: S301 - agent folders are trusted (see above)
        _check_vecnormalize(vecnorm, vn_file, model, n_stack)
        vecnorm.training = False
        vecnorm.norm_reward = False
    return LoadedAgent(model, vecnorm, config, n_stack, env_kwargs)


def load_run(run: ZooRun, env: gym.Env | str | None = None, device: str = "cpu"
             ) -> LoadedAgent:
    """The trained agent of ``run`` (:func:`load_agent` of its folder and algorithm)."""
    return load_agent(run.folder, algo=run.algo, env=env, device=device)

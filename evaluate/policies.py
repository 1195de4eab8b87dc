"""The policies ``python -m evaluate.run`` evaluates: their ``--policy`` specs and factories.

A spec (see :mod:`evaluate.run` for the list) is parsed by :func:`parse_policy_spec`
into a :class:`PolicySpec`; :func:`policy_unavailable` says whether it can control a
plant and :func:`build_policy` makes the policy for an env (NMPC + EKF, the plant's
classical baseline, a trained SB3 agent, :class:`RandomPolicy` or :class:`ZeroPolicy`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.envs.registry import short_name

__all__ = [
    "AGENTS_ZOO",
    "NEURO_FUZZY_PLANT",
    "POLICY_KINDS",
    "RL_ALGOS",
    "PolicySpec",
    "RandomPolicy",
    "ZeroPolicy",
    "build_policy",
    "parse_policy_spec",
    "policy_unavailable",
]

#: The shipped trained agents: ``agents_zoo/<algo>/<env>/model.zip``.
AGENTS_ZOO = Path(__file__).resolve().parents[1] / "agents_zoo"
RL_ALGOS = ("ppo", "sac", "td3")
#: The plant the shipped neuro-fuzzy friction model of ``nmpc-nf`` was identified on.
NEURO_FUZZY_PLANT = "arm"


class ZeroPolicy:
    """Always action 0 (the middle of each input range)."""

    def __init__(self, action_dim: int) -> None:
        self.action_dim = action_dim

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Zeros of the action's shape (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return np.zeros(shape, dtype=np.float32), state


class RandomPolicy:
    """Uniform random actions in [-1, 1], reseeded with each episode's seed."""

    def __init__(self, action_dim: int, seed: int = 0) -> None:
        self.action_dim = action_dim
        self.rng = np.random.default_rng(seed)

    def seed(self, seed: int) -> None:
        """Restart the random stream (called by :func:`run_episode` at each reset)."""
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: np.ndarray, state: Any = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Uniform random actions (batched like ``observation``)."""
        obs = np.asarray(observation)
        shape = (obs.shape[0], self.action_dim) if obs.ndim == 2 else (self.action_dim,)
        return self.rng.uniform(-1.0, 1.0, size=shape).astype(np.float32), state


@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` spec.

    :param spec: the spec as given (the ``agent`` name in the results).
    :param kind: nmpc, nmpc-cg, nmpc-nf, baseline, random, zero, ppo, sac or td3.
    :param path: the model of a user-trained agent (``None``: the shipped one).
    """

    spec: str
    kind: str
    path: str | None = None

    @property
    def is_rl(self) -> bool:
        return self.kind in RL_ALGOS

    def model_path(self, env_id: str) -> Path:
        """The model zip of an RL spec for ``env_id``."""
        if not self.is_rl:
            raise ValueError(f"{self.spec!r} is not an RL agent")
        if self.path is not None:
            path = Path(self.path)
            return path / "model.zip" if path.is_dir() else path
        return AGENTS_ZOO / self.kind / short_name(env_id) / "model.zip"

    def label(self, plant: str | None = None) -> str:
        """A readable name for the reports (``plant``: the env's plant name, which names
        its classical baseline)."""
        if self.kind == "nmpc":
            return "NMPC+EKF (Gauss-Newton)"
        if self.kind == "nmpc-cg":
            return "NMPC+EKF (CG, paper)"
        if self.kind == "nmpc-nf":
            return "NMPC+EKF (neuro-fuzzy friction)"
        if self.kind == "baseline":
            from nmpc_gym.agents.baselines import baseline_for

            entry = baseline_for(plant) if plant is not None else None
            return "baseline" if entry is None else entry[0]
        if self.is_rl:
            return self.kind.upper() + ("" if self.path is None else f" ({self.path})")
        return self.kind


POLICY_KINDS = ("nmpc", "nmpc-cg", "nmpc-nf", "baseline", "random", "zero", *RL_ALGOS)


def parse_policy_spec(spec: str) -> PolicySpec:
    """Parse ``nmpc``, ``ppo``, ``sac:path/model.zip``, ...; ``ValueError`` otherwise."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"empty policy spec {spec!r}")
    kind, sep, path = spec.strip().partition(":")
    kind = kind.lower()
    if kind not in POLICY_KINDS:
        raise ValueError(
            f"unknown policy {spec!r}; known: {', '.join(POLICY_KINDS)} "
            f"(and ppo:PATH, sac:PATH, td3:PATH for a trained model)"
        )
    if sep:
        if kind not in RL_ALGOS:
            raise ValueError(f"policy {kind!r} takes no path (got {spec!r})")
        if not path:
            raise ValueError(f"policy spec {spec!r} needs a model path after ':'")
        return PolicySpec(spec.strip(), kind, path)
    return PolicySpec(spec.strip(), kind)


def policy_unavailable(spec: PolicySpec, plant: Any) -> str | None:
    """Why the policy of ``spec`` cannot control ``plant`` (a plant name or spec), or
    ``None`` when it can (RL models are checked when they are loaded)."""
    from nmpc_gym.agents.baselines import BASELINES, baseline_for
    from nmpc_gym.models.spec import get_plant

    name = get_plant(plant).name
    if spec.kind == "baseline" and baseline_for(name) is None:
        return (f"the plant {name!r} has no classical baseline (plants with one: "
                f"{sorted(BASELINES)}; add one with "
                "nmpc_gym.agents.baselines.register_baseline)")
    if spec.kind == "nmpc-nf" and name != NEURO_FUZZY_PLANT:
        return (f"nmpc-nf uses the shipped neuro-fuzzy friction model of the "
                f"{NEURO_FUZZY_PLANT!r} plant, not of {name!r}")
    return None


def _load_rl_agent(path: Path, algo: str, env: gym.Env) -> Any:
    """The trained agent of ``path``. A damaged or incomplete agent folder (a truncated or
    corrupted ``model.zip``, ``config.json`` or ``vecnormalize.pkl``, or a missing
    ``vecnormalize.pkl`` the agent was trained with) gives a ``ValueError`` naming the
    file, what is wrong and how to recover."""
    import json
    import pickle
    import zipfile

    try:
        from train.rl import load_agent
    except ImportError as exc:
        msg = str(exc)
        raise RuntimeError(msg if "nmpc_gym[rl]" in msg else
                           f"the RL agents need the rl extra: pip install 'nmpc_gym[rl]' "
                           f"({msg})") from None
    path = Path(path)
    if path.is_dir():
        path = path / "model.zip"
    if not path.is_file():
        raise FileNotFoundError(f"no agent model {path}")
    env_id = env.spec.id if getattr(env, "spec", None) is not None else None
    retrain = (f"retrain it with `python -m train.rl --algo {algo}"
               f"{f' --env {env_id}' if env_id else ''}` (or restore the agent's folder)")
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()  # reads every entry and checks its CRC
            names = archive.namelist()
    except Exception as exc:  # BadZipFile, zlib.error, EOFError, ... of a damaged zip
        raise ValueError(f"agent model {path} is not a readable zip archive (truncated or "
                         f"corrupted: {type(exc).__name__}: {exc}); {retrain}") from None
    if bad is not None:
        raise ValueError(f"agent model {path} is corrupted (entry {bad!r} fails its CRC "
                         f"check); {retrain}")
    missing = [n for n in ("data", "policy.pth") if n not in names]
    if missing:  # a truncated model.zip can open as the last .pth archive it holds
        raise ValueError(f"agent model {path} is truncated or corrupted, or not a "
                         f"stable-baselines3 model: it has no {' or '.join(missing)} entry "
                         f"({len(names)} other entries); {retrain}")
    config_file = path.parent / "config.json"
    config: Any = {}
    if config_file.is_file():
        try:
            config = json.loads(config_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"agent config {config_file} is not readable JSON (truncated "
                             f"or corrupted: {exc}); {retrain}") from None
        if not isinstance(config, dict):
            raise ValueError(f"agent config {config_file} must be a JSON object; {retrain}")
    named = config.get("vecnormalize")
    vn_file = path.parent / (named if isinstance(named, str) and named else "vecnormalize.pkl")
    if named and not vn_file.is_file():
        raise ValueError(f"agent {path} was trained with observation normalisation, but its "
                         f"statistics {vn_file} are missing (without them the agent would see "
                         f"unnormalised observations); {retrain}")
    if vn_file.is_file():
        try:
            with open(vn_file, "rb") as fh:
                vecnorm = pickle.load(fh)
        except Exception as exc:  # UnpicklingError, EOFError, ... of a damaged pickle
            raise ValueError(f"observation normalisation {vn_file} is not readable "
                             f"(truncated or corrupted: {type(exc).__name__}: {exc}); "
                             f"{retrain}") from None
        if not hasattr(vecnorm, "normalize_obs"):
            raise ValueError(f"{vn_file} does not hold a VecNormalize (got "
                             f"{type(vecnorm).__name__}); {retrain}")
    try:
        return load_agent(path, algo=algo, env=env)
    except (FileNotFoundError, ValueError, RuntimeError):
        raise
    except Exception as exc:  # e.g. AssertionError("No data found") of a damaged model
        raise ValueError(f"agent model {path} could not be loaded ({type(exc).__name__}: "
                         f"{exc}); {retrain}") from None


def build_policy(spec: PolicySpec, env: gym.Env, env_id: str) -> tuple[Any, int | None]:
    """The policy of ``spec`` for ``env`` and its training seed (RL agents; else None).

    Raises ``ValueError`` for a policy the env's plant has none of (``baseline``,
    ``nmpc-nf``) and for a model trained on another env or with other spaces,
    ``FileNotFoundError`` for a missing model and ``RuntimeError`` when the RL extra is
    not installed."""
    plant = env.unwrapped.plant_spec
    why = policy_unavailable(spec, plant)
    if why is not None:
        raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
    nu = int(env.action_space.shape[0])
    if spec.kind in ("nmpc", "nmpc-cg", "nmpc-nf"):
        from nmpc_gym.agents import NMPCPolicy

        if spec.kind == "nmpc":
            return NMPCPolicy.for_env(env), None
        if spec.kind == "nmpc-cg":
            return NMPCPolicy.for_env(env, method="cg"), None
        from nmpc_gym.models.friction import load_shipped_neuro_fuzzy_friction
        from nmpc_gym.models.spec import get_plant

        eps = get_plant(NEURO_FUZZY_PLANT).controller_friction().smoothing_velocity
        return NMPCPolicy.for_env(env, friction=load_shipped_neuro_fuzzy_friction(eps)), None
    if spec.kind == "baseline":
        from nmpc_gym.agents.baselines import baseline_for

        return baseline_for(plant.name)[1](env), None
    if spec.kind == "random":
        return RandomPolicy(nu), None
    if spec.kind == "zero":
        return ZeroPolicy(nu), None
    path = spec.model_path(env_id)
    if not path.exists():
        hint = (f"; train it with `python -m train.rl --algo {spec.kind} --env {env_id}`"
                if spec.path is None else "")
        raise FileNotFoundError(f"policy {spec.spec!r}: no model {path}{hint}")
    agent = _load_rl_agent(path, spec.kind, env)
    return agent, agent.config.get("seed")

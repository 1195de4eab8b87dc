"""The ``nmpc-learned`` agent: NMPC + adaptive EKF whose friction model is the nominal one
plus a residual learned from closed-loop data of the plant
(:mod:`nmpc_gym.training.learned_model`, ``nmpc-gym learn``).

A learned model belongs to the plant its data came from. The file of env ``env_id`` and
plant variant ``variant`` is ``<zoo>/nmpc-learned/<EnvName>/<variant>.json``
(:func:`learned_path`; JSON, no pickle). The policy reads the variant from the env's
public attribute ``plant_variant`` (``env.unwrapped.plant_variant``), which the evaluation
sets to the scenario's name where the scenario changes the plant's dynamics (``mismatch``,
``unmodelled``, ``unmodelled@s``) and to ``"default"`` where it changes only disturbance
or noise; an env without it is the default plant. It never reads the plant's parameters
or friction: the model is what was learned from the data.

The model enters the NMPC's prediction **and** the EKF (the same friction model, with its
exact derivative, :class:`~nmpc_gym.models.friction.ResidualFriction`); the adaptive EKF
on top estimates what it estimates for the plain ``nmpc-adaptive``.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.agents.zoo_layout import default_zoo, env_name
from nmpc_gym.models.friction import LinearFrictionParams, ResidualFriction

__all__ = ["LEARNED_FOLDER", "learned_files", "learned_kind", "learned_path", "load_learned",
           "make_learned_policy", "model_from_record", "model_to_record", "plant_variant"]

#: The zoo's folder of learned models.
LEARNED_FOLDER = "nmpc-learned"
_ARRAYS = ("exp_level", "exp_velocity", "quadratic", "weights", "offsets", "amplitudes",
           "bias")
_RANGE = ("velocity_low", "velocity_high")


def learned_path(env_id: str, variant: str, zoo: str | Path | None = None) -> Path:
    """``<zoo>/nmpc-learned/<EnvName>/<variant>.json`` (``@`` of a sweep kept)."""
    if not isinstance(variant, str) or not variant or "/" in variant:
        raise ValueError(f"a plant variant is a scenario name, got {variant!r}")
    root = Path(zoo) if zoo is not None else default_zoo()
    if root is None:
        raise FileNotFoundError("no agent zoo: give zoo= (or set NMPC_GYM_ZOO); an installed "
                                "package ships no learned models")
    return root / LEARNED_FOLDER / env_name(env_id) / f"{variant}.json"


def model_to_record(model: ResidualFriction) -> dict[str, Any]:
    """A :class:`ResidualFriction` as JSON-ready lists."""
    if not isinstance(model, ResidualFriction):
        raise TypeError(f"model must be ResidualFriction, got {type(model).__name__}")
    out = {"type": "ResidualFriction", "base": asdict(model.base),
           **{k: np.asarray(getattr(model, k)).tolist() for k in _ARRAYS}}
    for k in _RANGE:  # JSON has no infinity: an open end is null
        out[k] = [None if not np.isfinite(x) else float(x) for x in getattr(model, k)]
    return out


def model_from_record(record: dict[str, Any]) -> ResidualFriction:
    """The model of :func:`model_to_record`'s record (ValueError for another record)."""
    if not isinstance(record, dict) or record.get("type") != "ResidualFriction":
        raise ValueError("not a ResidualFriction record (a 'model' entry of an nmpc-learned "
                         "file)")
    try:
        base = LinearFrictionParams(**record["base"])
        ends = {k: [(-np.inf if k == "velocity_low" else np.inf) if x is None else x
                    for x in record.get(k, [None] * base.n_joints)] for k in _RANGE}
        return ResidualFriction(base, **{k: np.asarray(record[k], dtype=np.float64)
                                         for k in _ARRAYS}, **ends)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"a damaged ResidualFriction record: {exc}") from None


def load_learned(env_id: str, variant: str = "default", zoo: str | Path | None = None,
                 round: int | None = None) -> tuple[ResidualFriction, dict[str, Any]]:
    """``(model, record)`` of the learned file of ``env_id`` and ``variant``; ``round``:
    that round's model (0-based; default the last)."""
    path = learned_path(env_id, variant, zoo)
    if not path.is_file():
        raise FileNotFoundError(
            f"no model learned on the {variant!r} plant of {env_id}: {path} is missing "
            f"(make it with `nmpc-gym learn --env {env_id} --scenario {variant}`)")
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a readable nmpc-learned file: {exc}") from None
    if record.get("kind") != "nmpc-learned" or record.get("env_id") != env_id:
        raise ValueError(f"{path} is not the nmpc-learned file of {env_id}")
    if round is None:
        return model_from_record(record["model"]), record
    rounds = record.get("rounds") or []
    if not isinstance(round, int) or not 0 <= round < len(rounds):
        raise ValueError(f"round must be 0..{len(rounds) - 1} for {path}, got {round!r}")
    return model_from_record(rounds[round]["model"]), record


def plant_variant(env: Any) -> str:
    """The plant variant of ``env`` (its public ``plant_variant``; ``"default"``)."""
    value = getattr(getattr(env, "unwrapped", env), "plant_variant", None)
    return value if isinstance(value, str) and value else "default"


def make_learned_policy(env: Any, zoo: str | Path | None = None, round: int | None = None):
    """NMPC + adaptive EKF with the friction model learned on ``env``'s plant variant."""
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.agents.nmpc import NMPCPolicy

    env_id = env.unwrapped.spec.id if getattr(env.unwrapped, "spec", None) else None
    if env_id is None:
        raise ValueError("nmpc-learned needs an env made with gym.make (its id names the "
                         "learned model)")
    model, _ = load_learned(env_id, plant_variant(env), zoo, round)
    spec = env.unwrapped.plant_spec
    est = adaptive_settings(spec, parameters=True, noise=True)
    return NMPCPolicy.for_env(env, estimator=est, friction=model)


def learned_files(plant: Any, zoo: str | Path | None = None) -> list[Path]:
    """The learned-model files of the plant's env in the zoo (sorted; [] where none)."""
    from nmpc_gym.plants.registry import plant_info

    info = plant_info(plant)
    root = Path(zoo) if zoo is not None else default_zoo()
    if info.env is None or root is None:
        return []
    return sorted((root / LEARNED_FOLDER / env_name(info.env.id)).glob("*.json"))


def learned_kind(env: Any, spec: Any) -> Any:
    """``factory(env, spec)`` of the policy kind ``nmpc-learned``."""
    return make_learned_policy(env)

"""The ``nmpc-learned`` agents: NMPC + adaptive EKF whose friction model is learned from
closed-loop data of the plant (:mod:`nmpc_gym.training.learned_model`, ``nmpc-gym learn``),
in one of two forms (:data:`LEARNED_KINDS`):

- ``nmpc-learned``: the nominal model plus a residual network
  (:class:`~nmpc_gym.models.friction.ResidualFriction`, ``--model mlp``);
- ``nmpc-learned-nf``: a neuro-fuzzy (Takagi-Sugeno) model of the whole friction, the
  paper's section-6 proposal, fitted to the same kind of data
  (:class:`~nmpc_gym.models.friction.TakagiSugenoFriction`, ``--model neuro-fuzzy``).

A learned model belongs to the plant its data came from. The file of kind ``kind``, env
``env_id`` and plant variant ``variant`` is ``<zoo>/<kind>/<EnvName>/<variant>.json``
(:func:`learned_path`; JSON, no pickle). The policy reads the variant from the env's
public attribute ``plant_variant`` (``env.unwrapped.plant_variant``), which the evaluation
sets to the scenario's name where the scenario changes the plant's dynamics (``mismatch``,
``unmodelled``, ``unmodelled@s``) and to ``"default"`` where it changes only disturbance
or noise; an env without it is the default plant. It never reads the plant's parameters
or friction: the model is what was learned from the data.

The model enters the NMPC's prediction **and** the EKF (the same friction model, with its
exact derivative, compiled); the adaptive EKF
on top estimates what it estimates for the plain ``nmpc-adaptive``.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.agents.zoo_layout import default_zoo, env_name
from nmpc_gym.models.friction import LinearFrictionParams, ResidualFriction, TakagiSugenoFriction

__all__ = ["LEARNED_FOLDER", "LEARNED_KINDS", "learned_files", "learned_kind", "learned_path",
           "learn_command", "load_learned", "make_learned_policy", "model_from_record",
           "model_to_record", "plant_variant"]

#: The learned-model kinds by model form (``nmpc-gym learn --model``); each kind's files
#: are in the zoo's folder of its name.
LEARNED_KINDS = {"mlp": "nmpc-learned", "neuro-fuzzy": "nmpc-learned-nf"}
#: The zoo's folder of the residual-network models (``nmpc-learned``).
LEARNED_FOLDER = LEARNED_KINDS["mlp"]
_TS_ARRAYS = ("centres", "widths", "consequents")
_ARRAYS = ("exp_level", "exp_velocity", "quadratic", "weights", "offsets", "amplitudes",
           "bias")
_RANGE = ("velocity_low", "velocity_high")


def _check_kind(kind: str) -> str:
    if kind not in LEARNED_KINDS.values():
        raise ValueError(f"kind must be one of {sorted(LEARNED_KINDS.values())}, got {kind!r}")
    return kind


def learned_path(env_id: str, variant: str, zoo: str | Path | None = None,
                 kind: str = LEARNED_FOLDER) -> Path:
    """``<zoo>/<kind>/<EnvName>/<variant>.json`` (``@`` of a sweep kept)."""
    if not isinstance(variant, str) or not variant or "/" in variant:
        raise ValueError(f"a plant variant is a scenario name, got {variant!r}")
    _check_kind(kind)
    root = Path(zoo) if zoo is not None else default_zoo()
    if root is None:
        raise FileNotFoundError("no agent zoo: give zoo= (or set NMPC_GYM_ZOO); an installed "
                                "package ships no learned models")
    return root / kind / env_name(env_id) / f"{variant}.json"


def model_to_record(model: ResidualFriction | TakagiSugenoFriction) -> dict[str, Any]:
    """A learned friction model as JSON-ready lists."""
    if isinstance(model, TakagiSugenoFriction):
        return {"type": "TakagiSugenoFriction", "tanh_velocity": float(model.tanh_velocity),
                **{k: np.asarray(getattr(model, k)).tolist() for k in _TS_ARRAYS}}
    if not isinstance(model, ResidualFriction):
        raise TypeError(f"model must be ResidualFriction or TakagiSugenoFriction, got "
                        f"{type(model).__name__}")
    out = {"type": "ResidualFriction", "base": asdict(model.base),
           **{k: np.asarray(getattr(model, k)).tolist() for k in _ARRAYS}}
    for k in _RANGE:  # JSON has no infinity: an open end is null
        out[k] = [None if not np.isfinite(x) else float(x) for x in getattr(model, k)]
    return out


def model_from_record(record: dict[str, Any]) -> ResidualFriction | TakagiSugenoFriction:
    """The model of :func:`model_to_record`'s record (ValueError for another record)."""
    kind = record.get("type") if isinstance(record, dict) else None
    if kind == "TakagiSugenoFriction":
        try:
            return TakagiSugenoFriction(
                **{k: np.asarray(record[k], dtype=np.float64) for k in _TS_ARRAYS},
                tanh_velocity=record["tanh_velocity"])
        except (KeyError, TypeError) as exc:
            raise ValueError(f"a damaged TakagiSugenoFriction record: {exc}") from None
    if kind != "ResidualFriction":
        raise ValueError("not a ResidualFriction or TakagiSugenoFriction record (a 'model' "
                         "entry of an nmpc-learned file)")
    try:
        base = LinearFrictionParams(**record["base"])
        ends = {k: [(-np.inf if k == "velocity_low" else np.inf) if x is None else x
                    for x in record.get(k, [None] * base.n_joints)] for k in _RANGE}
        return ResidualFriction(base, **{k: np.asarray(record[k], dtype=np.float64)
                                         for k in _ARRAYS}, **ends)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"a damaged ResidualFriction record: {exc}") from None


def learn_command(env_id: str, variant: str, kind: str = LEARNED_FOLDER) -> str:
    """The command that makes the file of ``kind``, ``env_id`` and ``variant``."""
    form = {v: k for k, v in LEARNED_KINDS.items()}[_check_kind(kind)]
    return (f"nmpc-gym learn --env {env_id} --scenario {variant}"
            + ("" if form == "mlp" else f" --model {form}"))


def load_learned(env_id: str, variant: str = "default", zoo: str | Path | None = None,
                 round: int | None = None, kind: str = LEARNED_FOLDER
                 ) -> tuple[ResidualFriction | TakagiSugenoFriction, dict[str, Any]]:
    """``(model, record)`` of the learned file of ``kind``, ``env_id`` and ``variant``;
    ``round``: that round's model (0-based; default the last)."""
    path = learned_path(env_id, variant, zoo, kind)
    if not path.is_file():
        raise FileNotFoundError(
            f"no {kind} model learned on the {variant!r} plant of {env_id}: {path} is "
            f"missing (make it with `{learn_command(env_id, variant, kind)}`)")
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a readable {kind} file: {exc}") from None
    if record.get("kind") != kind or record.get("env_id") != env_id:
        raise ValueError(f"{path} is not the {kind} file of {env_id}")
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


def make_learned_policy(env: Any, zoo: str | Path | None = None, round: int | None = None,
                        kind: str = LEARNED_FOLDER):
    """NMPC + adaptive EKF with the friction model of ``kind`` learned on ``env``'s plant
    variant."""
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.agents.nmpc import NMPCPolicy

    env_id = env.unwrapped.spec.id if getattr(env.unwrapped, "spec", None) else None
    if env_id is None:
        raise ValueError("nmpc-learned needs an env made with gym.make (its id names the "
                         "learned model)")
    model, _ = load_learned(env_id, plant_variant(env), zoo, round, kind)
    spec = env.unwrapped.plant_spec
    est = adaptive_settings(spec, parameters=True, noise=True)
    return NMPCPolicy.for_env(env, estimator=est, friction=model)


def learned_files(plant: Any, zoo: str | Path | None = None,
                  kind: str = LEARNED_FOLDER) -> list[Path]:
    """The ``kind`` files of the plant's env in the zoo (sorted; [] where none)."""
    from nmpc_gym.plants.registry import plant_info

    info = plant_info(plant)
    root = Path(zoo) if zoo is not None else default_zoo()
    if info.env is None or root is None:
        return []
    return sorted((root / _check_kind(kind) / env_name(info.env.id)).glob("*.json"))


def learned_kind(env: Any, spec: Any, zoo: str | Path | None = None) -> Any:
    """``factory(env, spec, zoo=...)`` of the policy kinds of :data:`LEARNED_KINDS`."""
    return make_learned_policy(env, zoo, kind=spec.kind)

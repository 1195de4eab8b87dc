"""The tuned NMPC (``nmpc-tuned``): NMPC + adaptive EKF with the weights and covariances
a black-box search chose on training episodes.

The search (``nmpc-gym tune --stage optuna``, :mod:`nmpc_gym.evaluation.tune_optuna`)
multiplies the plant's declared settings (its ``tuning.py``: the NMPC settings and the
adaptive EKF of ``nmpc-adaptive``) by positive, dimensionless *factors*
(:data:`NMPC_FACTORS`, :data:`EKF_FACTORS`; :func:`apply_factors` says which field each
scales) and writes the best trial's factors to ``<zoo>/nmpc-tuned/<EnvName>/tuned.json``
(:func:`tuned_path`; ``<EnvName>`` is the env id with ``/`` as ``-``, rl_zoo3's folder
name). :func:`make_tuned_policy` reads that file (:func:`load_tuned`, validated) and
returns the :class:`~nmpc_gym.agents.nmpc.NMPCPolicy` with the tuned settings: the
factors times the plant's declared defaults of today (a default changed since the search
changes the policy too; the file's ``settings`` record what the search ran).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

__all__ = ["EKF_FACTORS", "FORMAT", "NMPC_FACTORS", "TUNE_COMMAND", "TUNED_DIR",
           "TUNED_FILE", "apply_factors", "factor_names", "load_tuned", "make_tuned_policy",
           "settings_record", "tuned_files", "tuned_path", "tuned_settings",
           "tuned_kind", "unavailable_reason"]

#: The ``format`` of a tuned file.
FORMAT = "nmpc-tuned/1"
#: The subfolder of the agent zoo holding the tuned files, and a file's name.
TUNED_DIR = "nmpc-tuned"
TUNED_FILE = "tuned.json"
#: The command that writes an env's tuned file (``{env}``: the env id).
TUNE_COMMAND = "nmpc-gym tune --stage optuna --env {env}"

#: NMPC factors -> what each multiplies (:class:`~nmpc_gym.agents.ocp.NMPCSettings`):
#: ``state_weight`` S and S_N, ``terminal_weight`` the terminal weights Q_N and S_N
#: (on top of ``state_weight`` for S_N), ``input_weight`` R. The output weight Q is the
#: cost's scale and stays the plant's (scaling every weight alike changes nothing).
NMPC_FACTORS = {
    "state_weight": ("state_weight", "terminal_state_weight"),
    "terminal_weight": ("terminal_output_weight", "terminal_state_weight"),
    "input_weight": ("input_weight",),
}
#: EKF factors -> the :class:`~nmpc_gym.agents.estimator_settings.EstimatorSettings`
#: fields each multiplies (all of them standard deviations or densities): the process
#: noise of the states, of the disturbance (and its rate), of the estimated parameters,
#: the measurement noise ``r`` and every initial std.
EKF_FACTORS = {
    "q_state": ("q_state",),
    "q_disturbance": ("q_disturbance", "q_disturbance_rate"),
    "q_params": ("q_params",),
    "r": ("r",),
    "p0": ("p0_state", "p0_disturbance", "p0_disturbance_rate", "p0_params"),
}


def _defaults(plant: Any) -> tuple[Any, Any]:
    """The plant's declared NMPC settings and adaptive EKF (``nmpc-adaptive``'s)."""
    from nmpc_gym.agents.estimator_settings import adaptive_settings
    from nmpc_gym.agents.ocp import settings_for

    return settings_for(plant), adaptive_settings(plant, parameters=True, noise=True)


def factor_names(plant: Any) -> tuple[str, ...]:
    """The factors searched for ``plant`` (a registered name or spec): every NMPC factor
    and every EKF factor, ``q_params`` only where the adaptive EKF estimates parameters."""
    _, est = _defaults(plant)
    ekf = [k for k in EKF_FACTORS if k != "q_params" or est.estimated_params]
    return (*NMPC_FACTORS, *ekf)


def _check_factors(plant: Any, factors: Any) -> dict[str, float]:
    names = factor_names(plant)
    if not isinstance(factors, Mapping):
        raise TypeError(f"factors must be a mapping of factor name -> positive number, got "
                        f"{type(factors).__name__}")
    unknown = sorted(set(factors) - set(names))
    missing = [k for k in names if k not in factors]
    if unknown or missing:
        raise ValueError(f"factors need exactly {list(names)} for this plant; unknown "
                         f"{unknown}, missing {missing}")
    out = {}
    for k in names:
        v = factors[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and v > 0):
            raise ValueError(f"factor {k!r} must be a finite number > 0, got {v!r}")
        out[k] = float(v)
    return out


def _scaled(values: tuple, factor: float) -> tuple:
    return tuple(factor * float(v) for v in values)


def apply_factors(plant: Any, factors: Mapping[str, float]) -> tuple[Any, Any]:
    """``(NMPCSettings, EstimatorSettings)``: the plant's declared NMPC settings and
    adaptive EKF with each field multiplied by the product of the factors that scale it
    (:data:`NMPC_FACTORS`, :data:`EKF_FACTORS`; all factors 1: the declared settings).

    :raises ValueError: unless ``factors`` has exactly :func:`factor_names` of the plant,
        each a finite number > 0.
    :raises TypeError: if ``factors`` is not a mapping.
    """
    factors = _check_factors(plant, factors)
    nmpc, est = _defaults(plant)
    gains: dict[str, float] = {}
    for table in (NMPC_FACTORS, EKF_FACTORS):
        for k, targets in table.items():
            for field in targets:
                gains[field] = gains.get(field, 1.0) * factors.get(k, 1.0)
    nmpc = nmpc.replace(**{f: _scaled(getattr(nmpc, f), g) for f, g in gains.items()
                           if hasattr(nmpc, f) and f in _nmpc_fields()})
    est = replace(est, **{f: _scaled(getattr(est, f), g) for f, g in gains.items()
                          if f in _ekf_fields()})
    return nmpc, est


def _nmpc_fields() -> set[str]:
    return {f for targets in NMPC_FACTORS.values() for f in targets}


def _ekf_fields() -> set[str]:
    return {f for targets in EKF_FACTORS.values() for f in targets}


def settings_record(nmpc: Any, est: Any) -> dict[str, Any]:
    """The settings as JSON-ready dicts (``{"nmpc": ..., "estimator": ...}``)."""
    return json.loads(json.dumps({"nmpc": asdict(nmpc), "estimator": asdict(est)}))


def tuned_path(env_id: str, zoo: str | Path | None = None) -> Path:
    """The tuned file of ``env_id``: ``<zoo>/nmpc-tuned/<EnvName>/tuned.json`` (``zoo``
    default: the agent zoo, :func:`nmpc_gym.agents.zoo_layout.default_zoo`).

    :raises ValueError: without a zoo (none given and none found).
    """
    from nmpc_gym.agents.zoo_layout import default_zoo, env_name

    root = default_zoo() if zoo is None else Path(zoo)
    if root is None:
        raise ValueError(f"no agent zoo to read {TUNED_DIR}/ from: pass zoo=DIR (or set "
                         "NMPC_GYM_ZOO); a checkout's is agents_zoo/")
    return Path(root) / TUNED_DIR / env_name(env_id) / TUNED_FILE


def _damaged(path: Path, env_id: str, why: str) -> ValueError:
    return ValueError(f"the tuned file {path} is damaged ({why}); rerun "
                      f"`{TUNE_COMMAND.format(env=env_id)}` to write it again")


def load_tuned(env_id: str, zoo: str | Path | None = None) -> dict[str, Any]:
    """The validated tuned record of ``env_id`` (the JSON of :func:`tuned_path`).

    :raises ValueError: for a missing file or a damaged one (not JSON, another format,
        another env, factors that are not the plant's or not positive), naming the file
        and the command that writes it.
    """
    from nmpc_gym.plants.spec import get_plant

    path = tuned_path(env_id, zoo)
    if not path.is_file():
        raise ValueError(f"no tuned NMPC for {env_id}: {path} does not exist; run "
                         f"`{TUNE_COMMAND.format(env=env_id)}` to make it")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _damaged(path, env_id, f"{type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise _damaged(path, env_id, f"a JSON {type(data).__name__}, not an object")
    if data.get("format") != FORMAT:
        raise _damaged(path, env_id, f"format {data.get('format')!r}, expected {FORMAT!r}")
    if data.get("env_id") != env_id:
        raise _damaged(path, env_id, f"it is the file of env {data.get('env_id')!r}")
    try:
        plant = get_plant(str(data.get("plant")))
        _check_factors(plant, data.get("factors"))
    except (TypeError, ValueError) as exc:
        raise _damaged(path, env_id, str(exc)) from None
    return data


def tuned_settings(env_id: str, plant: Any, zoo: str | Path | None = None
                   ) -> tuple[Any, Any]:
    """``(NMPCSettings, EstimatorSettings)`` of the tuned NMPC of ``env_id``: the tuned
    file's factors times ``plant``'s declared defaults (:func:`apply_factors`).

    :raises ValueError: as :func:`load_tuned`, or when the file is another plant's.
    """
    data = load_tuned(env_id, zoo)
    name = getattr(plant, "name", plant)
    if data["plant"] != name:
        raise ValueError(f"the tuned file of {env_id} is for plant {data['plant']!r}, the "
                         f"env's plant is {name!r}")
    return apply_factors(plant, data["factors"])


def tuned_files(plant: Any, zoo: str | Path | None = None) -> list[Path]:
    """The tuned files of the zoo whose ``plant`` is ``plant`` (a name or spec; any env
    of it), sorted; unreadable files are left out (:func:`load_tuned` says what is wrong
    with one)."""
    from nmpc_gym.agents.zoo_layout import default_zoo

    name = getattr(plant, "name", plant)
    root = default_zoo() if zoo is None else Path(zoo)
    if root is None:
        return []
    found = []
    for path in sorted((Path(root) / TUNED_DIR).glob(f"*/{TUNED_FILE}")):
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        if isinstance(data, dict) and data.get("plant") == name:
            found.append(path)
    return found


def unavailable_reason(plant: Any, zoo: str | Path | None = None) -> str | None:
    """Why ``nmpc-tuned`` cannot control ``plant`` (no tuned file of it in the zoo,
    naming the command that makes one), or ``None`` when it can: the ``unavailable`` of
    the policy kind."""
    if tuned_files(plant, zoo):
        return None
    name = getattr(plant, "name", plant)
    return (f"no tuned NMPC of plant {name!r} in the agent zoo ({TUNED_DIR}/<EnvName>/"
            f"{TUNED_FILE}); run `{TUNE_COMMAND.format(env='ENV_ID')}` for its env")


def _env_id(env: Any) -> str:
    for obj in (env, getattr(env, "unwrapped", None)):
        spec = getattr(obj, "spec", None)
        if getattr(spec, "id", None):
            return str(spec.id)
    raise ValueError(f"cannot tell the env id of {type(env).__name__} (it has no "
                     "spec.id: make it with gym.make); pass env_id=")


def make_tuned_policy(env: Any, zoo: str | Path | None = None, *,
                      env_id: str | None = None) -> Any:
    """The tuned NMPC (``nmpc-tuned``) for ``env``: an
    :class:`~nmpc_gym.agents.nmpc.NMPCPolicy` with the settings of
    :func:`tuned_settings` (its ``settings`` and ``estimator_settings``).

    :param env: a Gymnasium env (made with ``gym.make``) or vector env of a tracking env.
    :param zoo: the agent zoo (default: :func:`~nmpc_gym.agents.zoo_layout.default_zoo`).
    :param env_id: the env id whose tuned file is used (default: ``env.spec.id``).
    :raises ValueError: for a missing or damaged tuned file (naming the command that
        writes it) or an env whose id cannot be told.
    """
    from nmpc_gym.agents.layout import EnvLayout
    from nmpc_gym.agents.nmpc import NMPCPolicy

    env_id = _env_id(env) if env_id is None else str(env_id)
    plant = EnvLayout.from_env(env).plant
    nmpc, est = tuned_settings(env_id, plant, zoo)
    return NMPCPolicy.for_env(env, settings=nmpc, estimator=est)


def tuned_kind(env: Any, spec: Any, zoo: str | Path | None = None) -> Any:
    """``factory(env, spec, zoo=...)`` of the policy kind ``nmpc-tuned``."""
    return make_tuned_policy(env, zoo)

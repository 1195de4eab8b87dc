"""A plant's documented NMPC + EKF defaults, as typed settings declared beside the plant.

Each plant declares a :class:`PlantTuning` in its ``tuning.py`` (``tuning=`` of
:func:`~nmpc_gym.plants.registry.register_plant`): the NMPC's settings
(:class:`~nmpc_gym.agents.ocp.NMPCSettings`, sized for the plant with ``ny``, ``nx``,
``nu``), the EKF's (:class:`~nmpc_gym.agents.estimator_settings.EstimatorSettings`) and
the adaptive NMPC's EKF (the same settings with the parameter estimation and the noise
adaptation on). The registry checks it against the plant's spec when the plant is
registered (:meth:`PlantTuning.check`); :func:`~nmpc_gym.agents.ocp.settings_for`,
:func:`~nmpc_gym.agents.estimator_settings.default_settings` and
:func:`~nmpc_gym.agents.estimator_settings.adaptive_settings` read it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

from nmpc_gym.agents.estimator_settings import (
    ADAPTIVE_NOISE_FIELDS,
    ADAPTIVE_PARAM_FIELDS,
    EstimatorSettings,
)
from nmpc_gym.agents.ocp import NMPCSettings

__all__ = ["PlantTuning"]

#: Pseudo-parameters an estimator may estimate beside the params dataclass's fields
#: (:data:`nmpc_gym.agents.augmented.FRICTION_SCALE`).
_PSEUDO_PARAMS = ("friction_scale",)


@dataclass(frozen=True)
class PlantTuning:
    """The NMPC + EKF defaults of one plant.

    :param nmpc: the NMPC's settings; ``ny``, ``nx``, ``nu`` must be the plant's numbers
        of tracked outputs, states and inputs (the weights are sized by them).
    :param estimator: the EKF's settings (noise densities [unit / sqrt(s)], initial
        stds, measurement noise stds [output unit], disturbance model), or ``None``:
        the plant has no estimator defaults (an NMPC of it needs explicit settings).
    :param adaptive: the adaptive NMPC's EKF (``nmpc-adaptive``): ``estimator`` with the
        uncertain parameters it estimates (``estimated_params``, ``q_params``,
        ``p0_params``, ``param_bounds``) and/or the measurement-noise adaptation
        (``adaptive_noise``, ``noise_bounds``, ``initial_noise_scale``) set, every other
        field as in ``estimator``; ``None``: no adaptive variant.
    :param neuro_fuzzy: ``neuro_fuzzy() -> friction model``: the neuro-fuzzy friction
        model identified on the plant, for the controllers of ``nmpc-nf``; ``None``: the
        plant has none (``nmpc-nf`` is unavailable).
    """

    nmpc: NMPCSettings
    estimator: EstimatorSettings | None = None
    adaptive: EstimatorSettings | None = None
    neuro_fuzzy: Callable[[], Any] | None = None

    def __post_init__(self):
        if not isinstance(self.nmpc, NMPCSettings):
            raise TypeError(f"PlantTuning.nmpc must be an NMPCSettings, got "
                            f"{type(self.nmpc).__name__}")
        for name in ("estimator", "adaptive"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, EstimatorSettings):
                raise TypeError(f"PlantTuning.{name} must be an EstimatorSettings or None, "
                                f"got {type(value).__name__}")
        if self.neuro_fuzzy is not None and not callable(self.neuro_fuzzy):
            raise TypeError(f"PlantTuning.neuro_fuzzy must be a function () -> friction "
                            f"model or None, got {self.neuro_fuzzy!r}")
        if self.adaptive is None:
            return
        if self.estimator is None:
            raise ValueError("PlantTuning.adaptive extends the estimator: give estimator too")
        extension = set(ADAPTIVE_PARAM_FIELDS + ADAPTIVE_NOISE_FIELDS)
        differ = [f.name for f in fields(EstimatorSettings) if f.name not in extension
                  and getattr(self.adaptive, f.name) != getattr(self.estimator, f.name)]
        if differ:
            raise ValueError(f"PlantTuning.adaptive may change only the adaptive fields "
                             f"{sorted(extension)} of the estimator; it changes {differ}")
        if all(getattr(self.adaptive, n) == getattr(self.estimator, n) for n in extension):
            raise ValueError("PlantTuning.adaptive is the estimator itself: set what it "
                             f"estimates or adapts ({sorted(extension)}), or give None")

    def check(self, spec: Any) -> None:
        """Check the sizes against the plant ``spec`` (a
        :class:`~nmpc_gym.plants.spec.PlantSpec`): a ``ValueError`` naming the field and
        the size it needs."""
        n = self.nmpc
        sizes = (("ny", spec.n_tracked, "tracked outputs",
                  "output_weight, terminal_output_weight"),
                 ("nx", spec.nx, "states", "state_weight, terminal_state_weight"),
                 ("nu", spec.nu, "inputs", "input_weight"))
        for name, want, what, weights in sizes:
            if getattr(n, name) != want:
                raise ValueError(
                    f"tuning.nmpc.{name} is {getattr(n, name)} but the plant has {want} {what} "
                    f"({weights} need {want} entries)")
        for part in ("estimator", "adaptive"):
            est = getattr(self, part)
            if est is not None:
                _check_estimator(f"tuning.{part}", est, spec)

    def fingerprint(self) -> dict[str, Any]:
        """The settings as plain data (for hashing what a controller is built from)."""
        from dataclasses import asdict

        return {"nmpc": asdict(self.nmpc),
                "estimator": None if self.estimator is None else asdict(self.estimator),
                "adaptive": None if self.adaptive is None else asdict(self.adaptive),
                "neuro_fuzzy": None if self.neuro_fuzzy is None else repr(self.neuro_fuzzy)}


def _check_estimator(owner: str, est: EstimatorSettings, spec: Any) -> None:
    sizes = {"q_state": (spec.nx, "states"), "p0_state": (spec.nx, "states"),
             "q_disturbance": (spec.nu, "inputs"), "q_disturbance_rate": (spec.nu, "inputs"),
             "p0_disturbance": (spec.nu, "inputs"), "p0_disturbance_rate": (spec.nu, "inputs"),
             "r": (spec.ny, "measured outputs")}
    for name, (want, what) in sizes.items():
        got = len(getattr(est, name))
        if got != want:
            raise ValueError(f"{owner}.{name} has {got} entries; the plant has {want} {what} "
                             f"(one entry each)")
    known = tuple(f.name for f in fields(spec.params_cls)) + _PSEUDO_PARAMS
    unknown = [p for p in est.estimated_params if p not in known]
    if unknown:
        raise ValueError(f"{owner}.estimated_params {unknown} are no parameters of "
                         f"{spec.params_cls.__name__} (known: {list(known)})")

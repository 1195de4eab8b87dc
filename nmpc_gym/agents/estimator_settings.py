"""Settings of the augmented-state EKF (:mod:`nmpc_gym.agents.estimation`): noise model,
initial covariance, discretisation and disturbance model, and each plant's documented
defaults (the ``estimator`` and ``adaptive`` of the tuning it declares,
:class:`~nmpc_gym.agents.tuning.PlantTuning`, in its ``tuning.py``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from nmpc_gym.plants.registry import plant_info
from nmpc_gym.plants.spec import PlantSpec, get_plant
from nmpc_gym.validation import check_choice, check_int, check_number, check_numbers

__all__ = ["ADAPTIVE_NOISE_FIELDS", "ADAPTIVE_PARAM_FIELDS", "DISTURBANCE_MODELS",
           "EstimatorSettings", "adaptive_settings", "default_settings"]

#: Disturbance models (see :mod:`nmpc_gym.agents.estimation`).
DISTURBANCE_MODELS = ("constant", "constant_plus_linear", "none")
#: The fields of the adaptive EKF's parameter estimation (``nmpc-pe``).
ADAPTIVE_PARAM_FIELDS = ("estimated_params", "q_params", "p0_params", "param_bounds")
#: The fields of its measurement-noise adaptation (``nmpc-ar``).
ADAPTIVE_NOISE_FIELDS = ("adaptive_noise", "noise_bounds", "initial_noise_scale")


# --------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------
def _float_tuple(name: str, value: object, positive: bool) -> tuple[float, ...]:
    out = check_numbers(f"EstimatorSettings.{name}", value, minimum=0.0,
                        exclusive_minimum=positive)
    if not out:
        raise ValueError(f"EstimatorSettings.{name} must not be empty")
    return out


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise model and discretisation of an augmented-state EKF (SI units).

    All noise values are standard deviations. The process noise is a white-noise density
    (per square-root second): ``Q = T diag(q^2)`` for the sample time ``T``, with
    ``q = (q_state, q_disturbance, q_disturbance_rate)`` as far as the disturbance model
    has those states. ``R = diag(r^2)``, ``P0 = diag(p0^2)``.

    :func:`default_settings` gives the documented defaults of each plant; change single
    fields with :func:`dataclasses.replace`. Lengths are checked against the plant by
    :func:`make_estimator`.
    """

    q_state: tuple[float, ...]
    """Process noise density of the plant states [state unit / sqrt(s)], one per state."""
    q_disturbance: tuple[float, ...]
    """Density of the disturbance random walk [input unit / sqrt(s)], one per input."""
    q_disturbance_rate: tuple[float, ...]
    """Density of the disturbance-rate random walk [input unit / s / sqrt(s)] (used by
    ``"constant_plus_linear"`` only)."""
    r: tuple[float, ...]
    """Measurement noise std per output [output unit] (> 0)."""
    p0_state: tuple[float, ...]
    """Initial std of the plant states."""
    p0_disturbance: tuple[float, ...]
    """Initial std of the disturbance [input unit]."""
    p0_disturbance_rate: tuple[float, ...]
    """Initial std of the disturbance rate [input unit / s]."""
    n_sub: int = 1
    """Explicit Euler substeps per sample (>= 1)."""
    gate_probability: float | None = 0.9999
    """Probability of the chi-square innovation gate, or None for no gate."""
    max_rejections: int = 10
    """Consecutive outliers after which the next one is accepted (see the EKF)."""
    disturbance_model: str = "constant"
    """``"constant"``, ``"constant_plus_linear"`` or ``"none"``."""
    estimated_params: tuple[str, ...] = ()
    """Plant parameters estimated as states beside the disturbance (fields of the plant's
    params dataclass, e.g. the crane's load mass ``("m",)``); empty: none (the paper)."""
    q_params: tuple[float, ...] = ()
    """Random-walk density of each estimated parameter [unit / sqrt(s)]."""
    p0_params: tuple[float, ...] = ()
    """Initial std of each estimated parameter (its initial value is the nominal one)."""
    param_bounds: tuple[tuple[float, float], ...] = ()
    """``(lo, hi)`` of each estimated parameter: the estimate is projected onto it."""
    adaptive_noise: float | None = None
    """Forgetting factor ``beta`` in (0, 1) of the residual-based adaptation of ``R``
    (:class:`~nmpc_gym.agents.ekf.ExtendedKalmanFilter`); None: ``R = diag(r^2)`` fixed."""
    noise_bounds: tuple[float, float] = (0.5, 10.0)
    """Range of the adapted measurement-noise stds as multiples of ``r``."""
    initial_noise_scale: float = 1.0
    """The filter starts from ``R = diag((initial_noise_scale r)^2)`` (within
    ``noise_bounds``). With ``adaptive_noise`` a start above the documented noise is a
    cautious one: the filter does not lock onto noise larger than ``r`` says before ``R``
    has adapted (the slow states, disturbance and the crane's rope split, would keep the
    error for seconds); ``R`` then adapts to the residuals. Without adaptation it scales
    the fixed ``R``."""

    def __post_init__(self):
        for fld in fields(self):
            if fld.name in ("n_sub", "gate_probability", "max_rejections", "disturbance_model",
                            *_OPTIONAL_FIELDS):
                continue
            object.__setattr__(
                self, fld.name, _float_tuple(fld.name, getattr(self, fld.name), fld.name == "r")
            )
        for name in ("n_sub", "max_rejections"):
            object.__setattr__(self, name, check_int(
                f"EstimatorSettings.{name}", getattr(self, name),
                minimum=1 if name == "n_sub" else 0))
        g = self.gate_probability
        if g is not None:
            object.__setattr__(self, "gate_probability", check_number(
                "EstimatorSettings.gate_probability", g, minimum=0.0, exclusive_minimum=True,
                maximum=math.nextafter(1.0, 0.0)))
        check_choice("EstimatorSettings.disturbance_model", self.disturbance_model,
                     DISTURBANCE_MODELS)
        nd = {len(getattr(self, n)) for n in ("q_disturbance", "q_disturbance_rate",
                                              "p0_disturbance", "p0_disturbance_rate")}
        if len(nd) != 1:
            raise ValueError(
                "EstimatorSettings.q_disturbance, q_disturbance_rate, p0_disturbance and "
                "p0_disturbance_rate need one entry per input each (the same length)"
            )
        self._check_estimation()
        if len(self.q_state) != len(self.p0_state):
            raise ValueError(
                f"EstimatorSettings.q_state and p0_state need one entry per state, got "
                f"{len(self.q_state)} and {len(self.p0_state)}"
            )


    def _check_estimation(self) -> None:
        names = self.estimated_params
        if isinstance(names, str) or not isinstance(names, (tuple, list)) or not all(
                isinstance(n, str) for n in names):
            raise TypeError(f"EstimatorSettings.estimated_params must be a tuple of "
                            f"parameter names, got {names!r}")
        object.__setattr__(self, "estimated_params", tuple(names))
        k = len(names)
        for name in ("q_params", "p0_params"):
            value = tuple(getattr(self, name))
            out = check_numbers(f"EstimatorSettings.{name}", value, minimum=0.0) if value else ()
            if len(out) != k:
                raise ValueError(f"EstimatorSettings.{name} needs one entry per estimated "
                                 f"parameter ({k}), got {len(out)}")
            object.__setattr__(self, name, out)
        bounds = []
        for b in tuple(self.param_bounds):
            lo, hi = check_numbers("EstimatorSettings.param_bounds entry", b, 2)
            if not lo < hi:
                raise ValueError(f"EstimatorSettings.param_bounds entries need lo < hi, got "
                                 f"{(lo, hi)}")
            bounds.append((lo, hi))
        if len(bounds) != k:
            raise ValueError(f"EstimatorSettings.param_bounds needs one (lo, hi) per "
                             f"estimated parameter ({k}), got {len(bounds)}")
        object.__setattr__(self, "param_bounds", tuple(bounds))
        if self.adaptive_noise is not None:
            object.__setattr__(self, "adaptive_noise", check_number(
                "EstimatorSettings.adaptive_noise", self.adaptive_noise, minimum=0.0,
                exclusive_minimum=True, maximum=math.nextafter(1.0, 0.0)))
        nb = check_numbers("EstimatorSettings.noise_bounds", self.noise_bounds, 2)
        if not (0.0 < nb[0] <= 1.0 <= nb[1]):
            raise ValueError(f"EstimatorSettings.noise_bounds must be (lo, hi) with "
                             f"0 < lo <= 1 <= hi, got {nb}")
        object.__setattr__(self, "noise_bounds", nb)
        k = check_number("EstimatorSettings.initial_noise_scale", self.initial_noise_scale,
                         minimum=0.0, exclusive_minimum=True)
        if self.adaptive_noise is not None and not nb[0] <= k <= nb[1]:
            raise ValueError(f"EstimatorSettings.initial_noise_scale must lie within "
                             f"noise_bounds {nb}, got {k}")
        object.__setattr__(self, "initial_noise_scale", k)


#: Fields checked by :meth:`EstimatorSettings._check_estimation` (may be empty).
_OPTIONAL_FIELDS = ("estimated_params", "q_params", "p0_params", "param_bounds",
                    "adaptive_noise", "noise_bounds", "initial_noise_scale")


def _spec(plant) -> PlantSpec:
    """The plant description of ``plant`` (a registered name or a spec)."""
    if not isinstance(plant, (str, PlantSpec)):
        raise TypeError(f"plant must be a plant name or a PlantSpec, got {plant!r}")
    return get_plant(plant)


def _tuning(plant):
    """The declared tuning of ``plant`` (a registered name or spec) and its spec."""
    if not isinstance(plant, (str, PlantSpec)):
        raise TypeError(f"plant must be a plant name or a PlantSpec, got {plant!r}")
    info = plant_info(plant)
    return info.spec, info.tuning


def default_settings(plant) -> EstimatorSettings:
    """The documented default settings of ``plant`` (a registered name or spec): the
    ``estimator`` of the tuning it declares (its ``tuning.py``).

    ``r`` is the env's measurement noise std and ``p0_disturbance`` /
    ``p0_disturbance_rate`` the env's bounds of the constant part and the slope. For the
    paper's plants the densities were tuned on the envs under their classical baselines
    (everything on): small disturbance densities give the best estimates; a constant
    disturbance is still picked up from the initial covariance within about 0.3-0.8 s (to
    20 %), with an estimate noise of 2-4 % of the env's disturbance range. The state
    densities cover the white part of the env's disturbance (it acts like velocity noise)
    and the Euler discretisation error. Euler's error shows up as a bias of the
    disturbance estimate during fast motion: on the arm about 3 % of d0 with
    ``n_sub = 5``, under 2 % with 10 (the default) and under 1 % with 20; ``n_sub = 1``
    is clearly worse. The values are in each plant's ``tuning.py``
    (``nmpc_gym.plants.arm.tuning``, ...).

    Raises
    ------
    ValueError
        For an unknown plant or one that declares no estimator defaults.
    """
    spec, tuning = _tuning(plant)
    if tuning is None or tuning.estimator is None:
        raise ValueError(f"plant {spec.name!r} declares no estimator defaults (tuning="
                         "PlantTuning(..., estimator=...)); pass settings")
    return tuning.estimator


def adaptive_settings(plant, parameters: bool = True, noise: bool = True) -> EstimatorSettings:
    """The default settings of ``plant`` with its declared adaptive extension (the
    ``adaptive`` of its tuning): the uncertain parameters estimated beside the
    disturbance (``parameters``) and the residual-based adaptation of ``R`` with its
    cautious start (``noise``); switch either off for an ablation (those fields are then
    the plain estimator's).

    Raises
    ------
    ValueError
        For an unknown plant or one without estimator defaults.
    """
    spec, tuning = _tuning(plant)
    base = default_settings(spec)
    adaptive = base if tuning.adaptive is None else tuning.adaptive
    keep = (ADAPTIVE_PARAM_FIELDS if parameters else ()) + (ADAPTIVE_NOISE_FIELDS if noise
                                                          else ())
    return replace(base, **{name: getattr(adaptive, name) for name in keep})

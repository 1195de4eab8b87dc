"""Classical controllers with the stable-baselines3 ``predict()`` interface.

They read nothing but the observation and the env's public layout
(:class:`~nmpc_gym.agents.layout.EnvLayout`), and they hold their own nominal model
parameters and friction models, so a plant-model mismatch is simply a different params
instance in the env: the crane's feedforward torques, for one, are computed from the
controller's own load mass and winch inertias.

:class:`BaselinePolicy` is their common base. Each plant declares its own (``baseline=``
of :func:`~nmpc_gym.plants.registry.register_plant`, the class in the plant package's
``baseline.py``) and :func:`baseline_for` reads the declaration; the paper's plants':

- ``ComputedTorquePD`` for the arm: inverse dynamics plus PD on the joint errors,
  velocities estimated from the measured angles.
- ``FlatnessFeedforward`` for the crane: the flatness torques of the planned move
  (from its own params),
  optional friction feedforward and PD feedback on the measured rope lengths
  (``kp = kd = 0`` and ``friction_compensation=False``: the paper's pure open loop).
- ``ReferenceFeedforward`` for the mobile robot: the reference robot's (v_r, omega_r),
  optionally corrected by Kanayama's tracking law (``feedback=False``: pure feedforward).

Batched observations ``(n_envs, obs_dim)`` are handled as ``evaluate_policy`` sends them;
per-env memory is reset where ``episode_start`` is true. A non-finite observation raises a
``ValueError`` naming its entries (:meth:`EnvLayout.parse
<nmpc_gym.agents.layout.EnvLayout.parse>`). For a finite one whose control law gives no
finite input (a crane reference without a rope geometry, an overflow) the plant's safe
input is applied (:func:`~nmpc_gym.agents.fallback.safe_fallback`) and ``last_fallback``
says why.
"""

from __future__ import annotations

import numpy as np

from nmpc_gym.agents.fallback import (
    NUMERICAL_ERRORS,
    RAISE,
    planned_state,
    safe_fallback,
    state_from_measurement,
)
from nmpc_gym.agents.layout import EnvLayout
from nmpc_gym.plants.registry import plant_info
from nmpc_gym.plants.spec import get_plant
from nmpc_gym.scaling import input_to_action

__all__ = ["BaselinePolicy", "baseline_for"]


class BaselinePolicy:
    """Common batching and per-env memory for the classical policies: a subclass sets
    ``plant`` (the plant's registered name) and ``required_columns`` (the reference columns
    it reads) and implements ``_control(i, y, preview, memory) -> u`` (physical units)."""

    plant: str = ""
    required_columns: tuple[str, ...] = ()

    def __init__(self, layout: EnvLayout):
        if not isinstance(layout, EnvLayout):
            raise TypeError(f"layout must be an EnvLayout, got {type(layout).__name__}")
        if self.plant and layout.plant != self.plant:
            raise ValueError(
                f"{type(self).__name__} controls the {self.plant} plant, not {layout.plant!r}"
            )
        layout.require_plain(type(self).__name__)
        missing = [c for c in self.required_columns if c not in layout.reference_columns]
        if missing:
            raise ValueError(f"the env's reference lacks the columns {missing}")
        self.layout = layout
        self._memory: dict[int, dict] = {}
        #: After each call, one entry per env of the batch: ``None`` where the control law's
        #: input was applied, else ``"<what was applied>: <why>"`` (see
        #: :mod:`nmpc_gym.agents.fallback`).
        self.last_fallback: list[str | None] = []

    @classmethod
    def for_env(cls, env, **options):
        """A policy for the env instance ``env`` (a single env, wrapped or not, or a vector
        env, read as :meth:`EnvLayout.from_env
        <nmpc_gym.agents.layout.EnvLayout.from_env>` says); options as keywords."""
        return cls(EnvLayout.from_env(env), **options)

    def reset(self) -> None:
        """Forget every env's memory (the next call starts new episodes)."""
        self._memory.clear()

    def _control(self, i: int, y: np.ndarray, preview: np.ndarray, memory: dict) -> np.ndarray:
        raise NotImplementedError

    def _fallback(self, y: np.ndarray, preview: np.ndarray, why: str) -> tuple[np.ndarray, str]:
        """The plant's safe input at the state of the measurement (else at the reference's
        planned state), and the reason to record."""
        spec = get_plant(self.layout.plant)
        params = spec.check_params(getattr(self, "params", None))
        cols = self.layout.reference_columns
        states = (state_from_measurement(spec, params, cols, y, preview[0]),
                  planned_state(spec, cols, preview[0]))
        u, what = safe_fallback(spec, params, states, self.layout.u_low, self.layout.u_high)
        return u, f"{what}: {why}"

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style ``predict``: returns (actions in [-1, 1], state) for the batch;
        ``ValueError`` for observations of another shape or with non-finite entries."""
        obs, single, starts = self.layout.parse(observation, episode_start)
        n = obs.shape[0]
        for i in np.flatnonzero(starts):
            self._memory.pop(int(i), None)
        y, preview = self.layout.split(obs)
        actions = np.empty((n, self.layout.u_low.shape[0]), dtype=np.float32)
        fallbacks: list[str | None] = []
        for i in range(n):
            memory = self._memory.setdefault(i, {})
            why = None
            try:
                with np.errstate(**RAISE):
                    u = np.asarray(self._control(i, y[i], preview[i], memory), dtype=np.float64)
                if not np.isfinite(u).all():
                    why = "the control law gave a non-finite input"
            except NUMERICAL_ERRORS as err:
                why = f"the control law raised {type(err).__name__} ({err})"
            if why is not None:
                u, why = self._fallback(y[i], preview[i], why)
            with np.errstate(over="ignore"):  # a huge input is clipped to the limit
                a = input_to_action(u, self.layout.u_low, self.layout.u_high)
            actions[i] = np.clip(a, -1.0, 1.0)
            fallbacks.append(why)
        self.last_fallback = fallbacks
        return (actions[0] if single else actions), state


def baseline_for(plant) -> tuple[str, object] | None:
    """``(name, factory)`` of the classical baseline the plant ``plant`` (a registered
    name or spec) declares (``baseline=`` of
    :func:`~nmpc_gym.plants.registry.register_plant`; ``factory(env) -> policy``), or
    ``None`` when it declares none."""
    entry = plant_info(plant).baseline
    return None if entry is None else (entry.name, entry.factory)

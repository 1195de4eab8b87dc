"""The seam between an env and a policy: what a policy may know of an env, and the batch
convention of stable-baselines3's ``predict()``.

A policy reads nothing of an env but its public layout attributes (``plant``, ``dt``,
``u_low``, ``u_high``, ``measurement_slice``, ``preview_slice``, ``preview_shape``,
``reference_columns`` and the observation space): :class:`EnvLayout` collects them. It
never sees the env's true state or its params; a controller that needs a plant model
holds its own params instance (its nominal model) and looks up the plant's description
by the name in :attr:`EnvLayout.plant`.

:func:`parse_batch` validates a ``predict()`` call's observations the way
``evaluate_policy`` sends them (``(n_envs, obs_dim)``, or one observation) together with
``episode_start``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EnvLayout", "parse_batch"]

_NEEDED = ("plant", "dt", "u_low", "u_high", "measurement_slice", "preview_slice",
           "preview_shape", "reference_columns", "observation_space")


@dataclass(frozen=True)
class EnvLayout:
    """What a policy needs to know about an env, read from its public attributes."""

    plant: str
    """Name of the plant's registered description (:func:`nmpc_gym.models.get_plant`)."""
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
    def from_env(cls, env) -> EnvLayout:
        """Read the layout from an env instance, wrapped or not.

        Raises
        ------
        TypeError
            If ``env`` is not an env instance with the layout attributes (an env id is
            not accepted: make the env and pass it).
        """
        if isinstance(env, str):
            raise TypeError(
                f"pass an env instance, not the id {env!r} (e.g. gym.make({env!r}))"
            )
        base = getattr(env, "unwrapped", env)
        missing = [n for n in _NEEDED if not hasattr(base, n)]
        if missing:
            raise TypeError(
                f"{type(base).__name__} is not an nmpc_gym tracking env (missing attributes "
                f"{missing})"
            )
        return cls(
            plant=str(base.plant),
            dt=float(base.dt),
            u_low=np.asarray(base.u_low, dtype=np.float64).copy(),
            u_high=np.asarray(base.u_high, dtype=np.float64).copy(),
            measurement_slice=base.measurement_slice,
            preview_slice=base.preview_slice,
            preview_shape=tuple(base.preview_shape),
            reference_columns=tuple(base.reference_columns),
            obs_dim=int(base.observation_space.shape[0]),
            action_mode=str(getattr(base, "action_mode", "plain")),
            control_steps=int(getattr(base, "control_steps", 1)),
        )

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

    def split(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(measurements (n, ny), preview (n, P, n_ref)) of a batch of observations."""
        y = obs[:, self.measurement_slice]
        preview = obs[:, self.preview_slice].reshape((obs.shape[0],) + self.preview_shape)
        return y, preview


def parse_batch(observation, episode_start, obs_dim: int) -> tuple[np.ndarray, bool, np.ndarray]:
    """``(observations (n, obs_dim) float64, single, episode starts (n,) bool)`` of a
    ``predict()`` call, validated; no ``episode_start`` means no env starts an episode."""
    obs = np.asarray(observation, dtype=np.float64)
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
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.shape[0] != n:
        raise ValueError(f"episode_start has {starts.shape[0]} entries for {n} envs")
    return obs, single, starts

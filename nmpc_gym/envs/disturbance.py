"""Input disturbance of the paper: a first-order polynomial in time plus Gaussian noise,
reduced on the plant input ("output of the controller")::

    d(t_k) = d0 + d1 * t_k + w_k,    w_k ~ N(0, diag(sigma^2)) i.i.d. per sample

``d0`` and ``d1`` are drawn once per episode, uniformly in ``[-d0_max, d0_max]`` and
``[-d1_max, d1_max]`` per input, from the environment's ``np_random``; ``w_k`` is drawn at
every step and held over the sample (zero-order hold, like the control input); the
compiled env step evaluates ``d`` from :attr:`InputDisturbance.offset`, ``slope`` and
``noise_std`` (see ``nmpc_gym.envs._kernels.begin_step``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmpc_gym._random import uniform

__all__ = ["DisturbanceSpec", "InputDisturbance"]


@dataclass(frozen=True)
class DisturbanceSpec:
    """Ranges of the input disturbance, one entry per input, in input units."""

    offset_max: tuple[float, ...]
    """d0_max: bound of the constant part."""
    slope_max: tuple[float, ...]
    """d1_max: bound of the rate of the linear part (per second)."""
    noise_std: tuple[float, ...]
    """sigma: standard deviation of the white part."""

    def scaled(self, factor: float) -> DisturbanceSpec:
        f = float(factor)
        return DisturbanceSpec(
            tuple(f * v for v in self.offset_max),
            tuple(f * v for v in self.slope_max),
            tuple(f * v for v in self.noise_std),
        )


class InputDisturbance:
    """One episode's disturbance; ``enabled=False`` gives d = 0 and draws nothing."""

    def __init__(self, spec: DisturbanceSpec, enabled: bool = True):
        self.spec = spec
        self.enabled = enabled
        n = len(spec.offset_max)
        self.offset = np.zeros(n)
        self.slope = np.zeros(n)
        self.noise_std = np.asarray(spec.noise_std, dtype=np.float64)
        # (low, high) of the uniform draws of d0 and d1
        self._offset_range = (tuple(-float(v) for v in spec.offset_max), spec.offset_max)
        self._slope_range = (tuple(-float(v) for v in spec.slope_max), spec.slope_max)
        self._ranges = tuple(np.concatenate([a, b]) for a, b in
                             zip(self._offset_range, self._slope_range))
        # numpy's uniform is low + (high - low) * u: the span of both draws, once
        self._span = self._ranges[1] - self._ranges[0]

    def reset(self, rng: np.random.Generator, offset=None, slope=None) -> None:
        """Draw d0 and d1 (or take the given ones)."""
        n = len(self.spec.offset_max)
        if not self.enabled:
            self.offset = np.zeros(n)
            self.slope = np.zeros(n)
            return
        if offset is None and slope is None:  # both in one draw, in the same order
            d = self._ranges[0] + self._span * rng.random(2 * n)
            self.offset, self.slope = d[:n], d[n:]
            return
        self.offset = (uniform(rng, *self._offset_range) if offset is None
                       else np.array(offset, dtype=float))
        self.slope = (uniform(rng, *self._slope_range) if slope is None
                      else np.array(slope, dtype=float))

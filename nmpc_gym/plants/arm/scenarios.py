"""The arm's evaluation scenarios: its ``mismatch`` parameter change and its robustness
sweep (declared in :mod:`nmpc_gym.plants.arm`)."""

from dataclasses import replace

from nmpc_gym.plants.offers import Mismatch, Sweep

#: ``mismatch``: the second link 20 % heavier than the controllers' nominal 5 kg.
MISMATCH = Mismatch(lambda p: replace(p, m2=1.2 * p.m2), "arm m2 +20 % (6 kg instead of 5 kg)")

#: ``m2@f``: the second link's mass times ``f`` (nominal 5 kg).
SWEEPS = (
    Sweep("m2", "arm m2 / nominal", (0.7, 0.85, 1.0, 1.25, 1.5), 1.0,
          lambda spec, v: {"params": replace(spec.params_cls(), m2=v * spec.params_cls().m2)}),
)

"""The crane's evaluation scenarios: its ``mismatch`` parameter change and its robustness
sweep (declared in :mod:`nmpc_gym.plants.crane`)."""

from dataclasses import replace

from nmpc_gym.plants.offers import Mismatch, Sweep

#: ``mismatch``: a load of 0.13 kg where the controllers assume 0.1 kg.
MISMATCH = Mismatch(lambda p: replace(p, m=0.13), "crane load 0.13 kg (instead of 0.1 kg)")

#: ``load@m``: the load mass ``m`` [kg] (nominal 0.1).
SWEEPS = (
    Sweep("load", "crane load mass [kg]", (0.05, 0.075, 0.1, 0.15, 0.2), 0.1,
          lambda spec, v: {"params": replace(spec.params_cls(), m=v)}),
)

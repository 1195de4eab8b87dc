"""Policies with the stable-baselines3 ``predict()`` interface: the paper's NMPC + EKF
(:class:`NMPCPolicy`) and the machinery of the classical baselines
(:class:`~nmpc_gym.agents.baselines.BaselinePolicy`; each plant's own baseline lives in its
package, e.g. :class:`nmpc_gym.plants.arm.baseline.ComputedTorquePD`)."""

from nmpc_gym.agents.baselines import BaselinePolicy
from nmpc_gym.agents.nmpc import NMPCPolicy

__all__ = ["BaselinePolicy", "NMPCPolicy"]

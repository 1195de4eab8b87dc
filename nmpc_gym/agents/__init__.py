"""Policies with the stable-baselines3 ``predict()`` interface: the paper's NMPC + EKF
(:class:`NMPCPolicy`) and the classical baselines."""

from nmpc_gym.agents.baselines import ComputedTorquePD, FlatnessFeedforward, ReferenceFeedforward
from nmpc_gym.agents.nmpc import NMPCPolicy

__all__ = ["ComputedTorquePD", "FlatnessFeedforward", "NMPCPolicy", "ReferenceFeedforward"]

"""The evaluation's use of the policy registry (:mod:`nmpc_gym.agents.registry`).

Every ``--policy`` spec of ``nmpc-gym evaluate``, the leaderboard and the robustness
sweeps is parsed and built by the registry: the NMPC variants, ``baseline``, ``random``,
``zero``, the shipped zoo agents (every training seed, :func:`agent_runs`), any
stable-baselines3 / sb3-contrib model as ``ALGO:PATH``, ``module:factory`` and the kinds a
user registered (:func:`nmpc_gym.agents.registry.register_policy_kind`). What the
evaluation adds is :func:`build_policy`, which also returns the training seed of the
model it loaded. A learned run's env kwargs (:data:`AGENT_ENV_KWARGS`) make its
evaluation env, with the scenario's plant (:mod:`nmpc_gym.evaluation.episodes`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from nmpc_gym.agents import policy_specs as _policy_specs
from nmpc_gym.agents import store as _store
from nmpc_gym.agents import zoo_layout
from nmpc_gym.agents.learned import AGENT_ENV_KWARGS, AgentRun, agent_runs, missing_agent_hint
from nmpc_gym.agents.policy_specs import (
    PolicySpec,
    controller_fingerprint,
    model_fingerprint,
    policy_kinds_help,
    policy_unavailable,
)
from nmpc_gym.agents.registry import RandomPolicy, ZeroPolicy, make_policy
from nmpc_gym.agents.registry import parse_policy as parse_policy_spec

__all__ = [
    "AGENTS_ZOO",
    "AGENT_ENV_KWARGS",
    "POLICY_KINDS",
    "RL_AGENTS",
    "RL_ALGOS",
    "AgentRun",
    "PolicySpec",
    "RandomPolicy",
    "ZeroPolicy",
    "agent_runs",
    "build_policy",
    "controller_fingerprint",
    "missing_agent_hint",
    "model_fingerprint",
    "parse_policy_spec",
    "policy_kinds_help",
    "policy_unavailable",
]

#: The shipped agents' store (``agents_zoo/`` of a checkout).
AGENTS_ZOO = zoo_layout.AGENTS_ZOO
#: The algorithms of the shipped agents.
RL_ALGOS = tuple(_store.SHIPPED_ALGOS)
#: The shipped agents' names (``ppo``, ``sac``, ``td3``, ``ppo-residual``, ...).
RL_AGENTS = _policy_specs.shipped_agents()
#: The named policy kinds at import (built-in ones; :func:`policy_kinds_help` for all).
POLICY_KINDS = tuple(_policy_specs.policy_kinds())


def build_policy(spec: PolicySpec, env: gym.Env, env_id: str, run: AgentRun | None = None,
                 zoo: str | Path | None = None) -> tuple[Any, int | None]:
    """The policy of ``spec`` for ``env`` and its training seed (learned agents; else
    ``None``).

    ``run``: the trained model of a learned spec (one of :func:`agent_runs`); default: the
    first one (the lowest training seed of a shipped agent, the model of ``ALGO:PATH``).
    ``zoo``: the agent zoo of shipped agents and of the kinds that read its files
    (``nmpc-learned``, ``nmpc-tuned``; default: the default zoo).
    The env must have the run's env kwargs (``ValueError`` naming them otherwise).

    Raises ``ValueError`` for a policy the env's plant has none of (``baseline``,
    ``nmpc-nf``) and for a model trained on another env or with other spaces,
    ``FileNotFoundError`` for a missing model and ``RuntimeError`` when the RL extra is
    not installed."""
    why = policy_unavailable(spec, env.unwrapped.plant_spec, zoo)
    if why is not None:
        raise ValueError(f"policy {spec.spec!r} on {env_id}: {why}")
    if spec.is_rl and run is None:
        runs = agent_runs(spec, env_id, zoo)
        if not runs:
            raise FileNotFoundError(f"policy {spec.spec!r}: "
                                    f"{missing_agent_hint(spec, env_id, zoo)}")
        run = runs[0]
    try:
        policy = make_policy(spec, env, run=run, zoo=zoo)
    except ImportError as exc:
        raise RuntimeError(f"the RL agents need the rl extra: {_store.RL_EXTRA} ({exc})"
                           ) from None
    return policy, (run.train_seed if run is not None else None)

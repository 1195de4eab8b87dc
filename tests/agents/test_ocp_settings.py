"""NMPC settings: the cost tolerance's per-method default, and what it costs in optimality."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401
from nmpc_gym.agents import NMPCPolicy
from nmpc_gym.agents.ocp import TOL_COST_DEFAULTS, settings_for
from nmpc_gym.agents.records import problem_records
from nmpc_gym.agents.solver import ocp_plant, solve_ocp, total_cost


def test_the_cost_tolerance_defaults_per_method_and_follows_it():
    base = settings_for("crane")
    assert base.method == "gauss-newton"
    assert base.tol_cost == TOL_COST_DEFAULTS["gauss-newton"] == 1e-8
    cg = base.replace(method="cg")
    assert cg.tol_cost == TOL_COST_DEFAULTS["cg"] == 1e-9
    # a defaulted tolerance stays a default through other replacements
    assert cg.replace(horizon=12).replace(method="gauss-newton").tol_cost == 1e-8
    # an explicit one is kept
    assert base.replace(tol_cost=1e-8).replace(method="cg").tol_cost == 1e-8
    assert settings_for("arm", method="cg", tol_cost=0.0).tol_cost == 0.0
    with pytest.raises(ValueError, match="tol_cost"):
        base.replace(tol_cost=-1.0)


def test_policies_get_their_methods_default():
    env = gym.make("nmpc_gym/Crane-v0")
    assert NMPCPolicy.for_env(env).settings.tol_cost == 1e-8
    assert NMPCPolicy.for_env(env, method="cg").settings.tol_cost == 1e-9


def test_the_default_tolerance_stays_at_the_tight_optimum():
    """Gauss-Newton stopped at the default cost tolerance reaches, on the problems of a
    seeded closed-loop crane episode, the cost of a solve with no cost tolerance at all
    (stopped only by the gradient test or 50 iterations) to 1e-6 relative."""
    env = gym.make("nmpc_gym/Crane-v0")
    policy = NMPCPolicy.for_env(env)
    policy.record_problems = True
    obs, _ = env.reset(seed=2)
    start = True
    for _ in range(150):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    st = policy.settings
    worst = 0.0
    for p in policy.recorded[1:]:
        plant = ocp_plant(p["plant"])
        model, ref, weights, bounds = problem_records(p)
        args = (plant, p["x0"], p["U0"], p["D"], model, ref, weights, bounds)
        U, *_ = solve_ocp(*args, st.solver_options())
        U_tight, *_ = solve_ocp(*args, st.solver_options(50)._replace(tol_cost=0.0))
        cost = [total_cost(plant, p["x0"], np.ascontiguousarray(V), p["D"], model, ref,
                           weights) for V in (U, U_tight)]
        worst = max(worst, (cost[0] - cost[1]) / abs(cost[1]))
    assert worst < 1e-6

"""The mixes' board figures: the env steps each agent's learned part used (read from the
shipped files, checked against them here), and the figures drawn from board entries."""

import json

import numpy as np
import pytest

from nmpc_gym.agents.learned_friction import learned_path
from nmpc_gym.agents.tuned import tuned_path
from nmpc_gym.evaluation import mixed_figures as mixed
from nmpc_gym.evaluation.policies import agent_runs, parse_policy_spec

ARM = "nmpc_gym/Arm-v0"


def test_data_steps_of_each_kind():
    assert mixed.data_steps("nmpc", ARM) == 0.0
    assert mixed.data_steps("nmpc-adaptive", ARM) == 0.0
    assert mixed.data_steps("random", ARM) is None
    learned = json.loads(learned_path(ARM, "unmodelled").read_text())
    assert mixed.data_steps("nmpc-learned", ARM) == learned["env_steps"] > 0
    nf = json.loads(learned_path(ARM, "unmodelled", kind="nmpc-learned-nf").read_text())
    assert nf["kind"] == "nmpc-learned-nf"
    assert mixed.data_steps("nmpc-learned-nf", ARM) == nf["env_steps"] > 0
    tuned = json.loads(tuned_path(ARM).read_text())
    assert mixed.data_steps("nmpc-tuned", ARM) == tuned["steps_used"] > 0
    runs = agent_runs(parse_policy_spec("ppo"), ARM)
    steps = [r.config["num_timesteps_done"] for r in runs]
    assert mixed.data_steps("ppo", ARM) == pytest.approx(np.mean(steps))
    distilled = agent_runs(parse_policy_spec("nmpc-distilled"), ARM)
    assert mixed.data_steps("nmpc-distilled", ARM) == pytest.approx(
        np.mean([r.config["env_steps"] for r in distilled]))


def _entry(env, scenario, agent, rmse):
    return {"env": env, "scenario": scenario, "agent": agent, "tracking_rmse": rmse,
            "tracking_rmse_ci": (0.8 * rmse, 1.2 * rmse), "error_unit": "rad"}


def test_the_figures_draw_the_points_they_are_given():
    entries = [_entry(ARM, s, a, r) for s in ("default", "unmodelled")
               for a, r in (("nmpc", 3e-3), ("nmpc-learned", 2e-3), ("ppo", 1e-2),
                            ("zero", 1.0))]
    steps = {(ARM, "nmpc"): 0.0, (ARM, "nmpc-learned"): 7200.0, (ARM, "ppo"): 1e6,
             (ARM, "zero"): 0.0}
    fig = mixed.plot_data_efficiency(entries, [ARM], steps)
    (ax,) = fig.axes
    xs = sorted(c.lines[0].get_xdata()[0] for c in ax.containers)  # one per errorbar
    # nmpc at the "none" edge, the others at their steps; zero is never drawn
    assert xs == [mixed._NO_DATA, 7200.0, 1e6]
    fig = mixed.plot_compute(entries, [ARM], {(ARM, "nmpc"): 2e-4, (ARM, "ppo"): 5e-4})
    (ax,) = fig.axes
    xs = sorted(c.lines[0].get_xdata()[0] for c in ax.containers)
    assert xs == pytest.approx([0.2, 0.5])  # milliseconds

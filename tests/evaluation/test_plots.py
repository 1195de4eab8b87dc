"""The episode figures: per-plant figures of the paper's plants, a generic one for others."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="the figures need the report extra")

from nmpc_gym.evaluation.plots import plant_plot, plot_episode, plot_tracking  # noqa: E402
from nmpc_gym.plants.arm.model import ARM_SPEC  # noqa: E402
from nmpc_gym.plants.arm.plots import plot_arm  # noqa: E402
from nmpc_gym.plants.crane.model import CRANE_SPEC  # noqa: E402


def _arrays(n=50, nx=4, nu=2):
    t = np.arange(n) * 0.1
    ref = np.column_stack([np.sin(t), np.cos(t), np.zeros((n, 4))])
    err = np.column_stack([0.01 * t, -0.02 * t])
    return t, np.zeros((n, nx)), ref, np.column_stack([t, -t])[: n - 1], err


def test_generic_figure_draws_outputs_references_errors_and_inputs():
    t, x, ref, u, err = _arrays()
    cols = ("q1", "q2", "dq1", "dq2", "ddq1", "ddq2")
    fig = plot_tracking(t, x, ref, u, err, cols, title="t", spec=ARM_SPEC)
    axes = np.asarray(fig.axes).reshape(3, 2)
    for j in range(2):
        out, reference = axes[0, j].get_lines()[:2]
        np.testing.assert_allclose(out.get_ydata(), ref[:, j] + err[:, j])  # g(x) = r + e
        np.testing.assert_allclose(reference.get_ydata(), ref[:, j])
        np.testing.assert_allclose(axes[1, j].get_lines()[0].get_ydata(), err[:, j])
        np.testing.assert_allclose(axes[2, j].get_lines()[0].get_ydata(), u[:, j])
        assert ARM_SPEC.inputs.units[j] in axes[2, j].get_ylabel()
    with pytest.raises(ValueError, match="2 tracked outputs and 2 inputs"):
        plot_tracking(t, x, ref, u[:, :1], err, cols, spec=ARM_SPEC)


def test_a_plant_without_its_own_figure_gets_the_generic_one():
    t, x, ref, u, err = _arrays()
    cols = ("q1", "q2", "dq1", "dq2", "ddq1", "ddq2")
    other = dataclasses.replace(ARM_SPEC, name="user_arm")
    assert plant_plot(other) is None  # not registered: no declared figure
    assert plant_plot(ARM_SPEC) is plot_arm  # the arm's declaration
    generic = plot_episode(other, t, x, ref, u, err, cols)
    own = plot_episode(ARM_SPEC, t, x, ref, u, err, cols)
    assert len(generic.axes) == 6 and len(own.axes) == 6
    assert generic.axes[0].get_title() == "tracked output q1"
    assert own.axes[0].get_title() == "joint 1"


def test_crane_figure_draws_the_feedforward_from_the_given_params():
    """Before the move starts (load at rest, no rope acceleration) the flatness torques
    only hold the load, ``u = T rho`` with ``T`` proportional to the load mass: twice the
    mass, twice the torques."""
    import gymnasium as gym

    from nmpc_gym.plants.crane.model import CraneParams

    env = gym.make("nmpc_gym/Crane-v0", reference_randomization=False)
    env.reset(seed=0)
    base = env.unwrapped
    t = np.arange(40) * base.dt
    ref = base.reference.sample(t)
    dd = [base.reference_columns.index(c) for c in ("ddL1", "ddL2", "ddL3", "ddx", "ddz")]
    assert np.all(ref[0, dd] == 0.0)  # at rest at t = 0
    x = np.zeros((40, CRANE_SPEC.nx))
    torques = []
    for m in (0.1, 0.2):
        fig = plot_episode(CRANE_SPEC, t, x, ref, np.zeros((39, 2)), np.zeros((40, 2)),
                           base.reference_columns, params=CraneParams(m=m))
        ff = [line.get_ydata() for line in fig.axes[2].get_lines()
              if line.get_label().endswith("(flatness)")]
        torques.append(np.asarray(ff))
    assert torques[0].shape == (2, 40) and np.all(torques[0][:, 0] > 0)
    np.testing.assert_allclose(torques[1][:, 0], 2 * torques[0][:, 0], rtol=1e-9)

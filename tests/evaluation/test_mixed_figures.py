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


def test_label_offsets_keep_every_pair_apart():
    rng = np.random.default_rng(0)
    height = 7.0
    boxes = []
    for _ in range(40):
        left, bottom = rng.uniform(0, 60), rng.uniform(0, 40)
        boxes.append((left, left + rng.uniform(10, 50), bottom))
    shift = mixed._label_offsets(boxes, height)
    assert min(shift) >= 0.0
    placed = [(lo, hi, b + s) for (lo, hi, b), s in zip(boxes, shift)]
    for i, (l1, r1, b1) in enumerate(placed):
        for l2, r2, b2 in placed[i + 1:]:
            assert not (l1 < r2 and l2 < r1 and abs(b1 - b2) < height - 1e-9)
    # labels that overlap nothing stay where they are
    assert mixed._label_offsets([(0, 10, 0), (20, 30, 0), (0, 10, 50)], height) == [0, 0, 0]
    # under a top edge: placed downwards from it, still apart, none above it
    top = 45.0
    shift = mixed._label_offsets(boxes, height, top)
    placed = [(lo, hi, b + s) for (lo, hi, b), s in zip(boxes, shift)]
    assert max(b for _, _, b in placed) + height <= top + 1e-9
    for i, (l1, r1, b1) in enumerate(placed):
        for l2, r2, b2 in placed[i + 1:]:
            assert not (l1 < r2 and l2 < r1 and abs(b1 - b2) < height - 1e-9)
    assert mixed._label_offsets([(0, 10, 0), (0, 10, 3)], height, top) == [0.0, height - 3]


def _overlapping_labels(entries, steps):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    fig = mixed.plot_data_efficiency(entries, [ARM], steps)
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    (ax,) = fig.axes
    texts = {t.get_text(): t for t in ax.texts}
    assert set(texts) == {e["agent"] for e in entries}
    for e in entries:  # each label points at its own point
        assert texts[e["agent"]].xy == (steps[(ARM, e["agent"])], e["tracking_rmse"])
    # the texts' own boxes (an annotation's extent includes its line to the point)
    boxes = {k: Text.get_window_extent(t, renderer) for k, t in texts.items()}
    return [(a, b) for a in boxes for b in boxes if a < b and boxes[a].overlaps(boxes[b])]


def test_labels_of_points_at_the_top_stay_inside_the_axes():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    agents = ("nmpc", "nmpc-adaptive", "nmpc-cg", "baseline", "nmpc-learned")
    entries = [_entry(ARM, "unmodelled", a, r)
               for a, r in zip(agents, (1e-3, 0.2, 0.205, 0.21, 0.215))]
    steps = {(ARM, a): 0.0 for a in agents[:4]} | {(ARM, "nmpc-learned"): 7200.0}
    fig = mixed.plot_data_efficiency(entries, [ARM], steps)
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    (ax,) = fig.axes
    boxes = [Text.get_window_extent(t, renderer) for t in ax.texts]
    assert len(boxes) == 5
    assert all(b.y1 <= ax.bbox.y1 + 0.5 for b in boxes), [b.y1 for b in boxes]
    assert not any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def test_the_drawn_labels_of_points_at_one_place_do_not_overlap(monkeypatch):
    agents = ("nmpc-learned", "nmpc-learned-nf", "nmpc-distilled", "nmpc-residual", "ppo")
    entries = [_entry(ARM, "unmodelled", a, r)
               for a, r in zip(agents, (3.3e-3, 3.4e-3, 5.8e-3, 5.9e-3, 0.2))]
    steps = {(ARM, "nmpc-learned"): 7200.0, (ARM, "nmpc-learned-nf"): 7200.0,
             (ARM, "nmpc-distilled"): 4e4, (ARM, "nmpc-residual"): 6e4, (ARM, "ppo"): 1e6}
    assert _overlapping_labels(entries, steps) == []
    # without the placement, the labels at their default offsets do overlap
    monkeypatch.setattr(mixed, "_label_offsets", lambda boxes, *_: [0.0] * len(boxes))
    assert set(_overlapping_labels(entries, steps)) == {
        ("nmpc-learned", "nmpc-learned-nf"), ("nmpc-distilled", "nmpc-residual")}

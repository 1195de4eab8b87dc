"""The estimator tuning command: the choice rule and a small run."""

import json

from nmpc_gym.evaluation.tune import choose, main


def test_choose_takes_the_lowest_iqm_and_the_smaller_scale_on_a_tie():
    assert choose({1.0: [3.0, 3.0, 3.0, 3.0], 4.0: [1.0, 1.0, 1.0, 1.0]}) == 4.0
    # within 2 % of the best: the smaller (less cautious) scale
    assert choose({1.0: [1.01] * 4, 4.0: [1.0] * 4}) == 1.0
    # the IQM ignores one outlier episode out of four
    assert choose({1.0: [1.0, 1.0, 1.0, 50.0], 2.0: [1.5] * 4}) == 1.0
    # weights: a tie goes to the scale nearest 1 (the shipped weights), in log terms
    tie = {0.3: [1.0] * 4, 1.0: [1.015] * 4, 3.0: [1.01] * 4, 10.0: [2.0] * 4}
    assert choose(tie, "nearest_one") == 1.0 and choose(tie) == 0.3
    assert choose({0.5: [1.0] * 4, 3.0: [1.0] * 4}, "nearest_one") == 0.5
    assert choose({0.1: [1.0] * 4, 1.0: [1.5] * 4}, "nearest_one") == 0.1


def test_a_small_tuning_run_writes_every_candidate(tmp_path):
    out = tmp_path / "tuning.json"
    report = main(["--env", "nmpc_gym/MobileRobot-v0", "--scales", "1", "2", "--episodes",
                   "1", "--workers", "0", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(report))
    entry = data["envs"]["nmpc_gym/MobileRobot-v0"]
    assert [c["initial_noise_scale"] for c in entry["candidates"]] == [1.0, 2.0]
    assert entry["chosen"] in (1.0, 2.0)
    assert data["scenario"] == "default" and data["seeds"] == [1000, 1000]


def test_the_weights_stage_scales_the_state_weights(tmp_path):
    from nmpc_gym.agents.ocp import settings_for
    from nmpc_gym.evaluation.tune import weight_settings

    base, scaled = settings_for("crane"), weight_settings("crane", 3.0)
    assert scaled.state_weight == tuple(3.0 * w for w in base.state_weight)
    assert scaled.terminal_state_weight == tuple(3.0 * w for w in base.terminal_state_weight)
    assert scaled.output_weight == base.output_weight and scaled.input_weight == base.input_weight
    out = tmp_path / "weights.json"
    main(["--stage", "weights", "--env", "nmpc_gym/MobileRobot-v0", "--scales", "0.3", "1",
          "--episodes", "1", "--workers", "0", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data["stage"] == "weights" and data["policy"] == "nmpc"
    entry = data["envs"]["nmpc_gym/MobileRobot-v0"]
    assert [c["state_weight_scale"] for c in entry["candidates"]] == [0.3, 1.0]
    assert entry["chosen"] in (0.3, 1.0)

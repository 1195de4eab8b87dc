"""The estimator tuning command: the choice rule and a small run."""

import json

import pytest

from nmpc_gym.evaluation.tune import choose, main, run_candidate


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


def test_choose_on_results_whose_answer_is_known_by_hand():
    """IQMs by hand (the mean of the middle two of four): 2 -> 1.0, 1 -> 1.015 (within
    2 %), 4 -> 1.05 (not); the smallest tied scale is 1, the one nearest 1 is 1 too; with
    the best alone the best wins whatever the preference, and the order of the keys does
    not matter."""
    results = {4.0: [0.0, 1.05, 1.05, 9.0], 2.0: [5.0, 1.0, 1.0, -3.0],
               1.0: [1.015, 1.015, 1.015, 1.015]}
    assert choose(results) == 1.0 and choose(results, "nearest_one") == 1.0
    alone = {8.0: [0.5] * 4, 0.5: [1.0] * 4, 1.0: [0.6] * 4}
    assert choose(alone) == choose(alone, "nearest_one") == 8.0
    assert choose(dict(reversed(list(alone.items())))) == 8.0
    # nearest 1 in log terms: 0.5 and 2 are equally near, the smaller wins
    assert choose({2.0: [1.0] * 4, 0.5: [1.0] * 4, 8.0: [1.0] * 4}, "nearest_one") == 0.5
    with pytest.raises(ValueError, match="prefer must be 'smallest' or 'nearest_one'"):
        choose(alone, "largest")
    # a scale whose episodes end early is not chosen for its (short) episodes' low RMSE:
    # 8 has the lowest IQM but one early end; among the complete 0.5 and 1, 1 is best
    assert choose(alone, terminations={8.0: 1, 0.5: 0, 1.0: 0}) == 1.0
    assert choose(alone, terminations={8.0: 2, 0.5: 1, 1.0: 1}) == 1.0
    assert choose(alone, terminations={8.0: 0, 0.5: 0, 1.0: 0}) == 8.0


def test_a_small_tuning_run_writes_every_candidate(tmp_path):
    out = tmp_path / "tuning.json"
    report = main(["--env", "nmpc_gym/MobileRobot-v0", "--scales", "1", "2", "--episodes",
                   "1", "--workers", "0", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(report))
    entry = data["envs"]["nmpc_gym/MobileRobot-v0"]
    assert [c["initial_noise_scale"] for c in entry["candidates"]] == [1.0, 2.0]
    # the choice is the rule's on the candidates' own errors (one episode: its RMSE), and
    # each candidate's error is that of its episode run on its own
    errors = {c["initial_noise_scale"]: [c["tracking_rmse_iqm"]] for c in entry["candidates"]}
    ends = {c["initial_noise_scale"]: c["terminations"] for c in entry["candidates"]}
    assert entry["chosen"] == choose(errors, terminations=ends)
    for k, (rmse,) in errors.items():
        assert run_candidate(("nmpc_gym/MobileRobot-v0", k, 1000, "noise"))[3] == rmse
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
    errors = {c["state_weight_scale"]: [c["tracking_rmse_iqm"]] for c in entry["candidates"]}
    ends = {c["state_weight_scale"]: c["terminations"] for c in entry["candidates"]}
    assert entry["chosen"] == choose(errors, "nearest_one", ends)

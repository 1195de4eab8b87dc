"""The estimator tuning command: the choice rule and a small run."""

import json

from evaluate.tune import choose, main


def test_choose_takes_the_lowest_iqm_and_the_smaller_scale_on_a_tie():
    assert choose({1.0: [3.0, 3.0, 3.0, 3.0], 4.0: [1.0, 1.0, 1.0, 1.0]}) == 4.0
    # within 2 % of the best: the smaller (less cautious) scale
    assert choose({1.0: [1.01] * 4, 4.0: [1.0] * 4}) == 1.0
    # the IQM ignores one outlier episode out of four
    assert choose({1.0: [1.0, 1.0, 1.0, 50.0], 2.0: [1.5] * 4}) == 1.0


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

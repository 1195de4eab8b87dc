"""Aggregation over training seeds x episodes with rliable, the normalised score, the
learning-curve band and the generated findings, on synthetic numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

pytest.importorskip("rliable", reason="the aggregates need rliable (the report extra)")

from nmpc_gym.evaluation.board_figures import learning_curve_band  # noqa: E402
from nmpc_gym.evaluation.board_text import gap_summary  # noqa: E402
from nmpc_gym.evaluation.metrics import (  # noqa: E402
    _bootstrap_statistics,
    aggregate,
    interval_estimates,
    normalised_score,
    score_matrix,
)


def _matrix(runs: int, episodes: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).lognormal(mean=-3.0, sigma=0.8, size=(runs, episodes))


def test_iqm_and_mean_are_those_of_the_flattened_matrix():
    """Independent truth: scipy's 25 % trimmed mean and numpy's mean of all the values."""
    for runs, episodes in ((1, 16), (3, 16), (5, 7), (2, 1)):
        x = _matrix(runs, episodes, seed=runs * 100 + episodes)
        (est,) = interval_estimates([x], reps=200)
        assert est["iqm"] == pytest.approx(stats.trim_mean(x.ravel(), 0.25), rel=1e-12)
        assert est["mean"] == pytest.approx(np.mean(x), rel=1e-12)


def test_the_bootstrap_statistic_equals_rliables_aggregates():
    from rliable import metrics

    for shape in ((1, 1), (1, 5), (3, 16), (4, 9), (7, 3)):
        x = _matrix(*shape, seed=shape[0] * 31 + shape[1])
        y = -x[::-1]
        got = _bootstrap_statistics(np.stack([x, y], axis=-1))
        want = [metrics.aggregate_iqm(x), metrics.aggregate_mean(x),
                metrics.aggregate_iqm(y), metrics.aggregate_mean(y)]
        np.testing.assert_allclose(got, want, rtol=1e-12)


def test_interval_contains_the_iqm_and_shrinks_with_more_data():
    small = _matrix(3, 8, seed=1)
    large = _matrix(3, 256, seed=2)
    widths = []
    for x in (small, large):
        (est,) = interval_estimates([x], reps=1000, seed=0)
        lo, hi = est["iqm_ci"]
        assert lo <= est["iqm"] <= hi and lo < hi
        lo_m, hi_m = est["mean_ci"]
        assert lo_m <= est["mean"] <= hi_m
        widths.append(hi - lo)
    assert widths[1] < 0.5 * widths[0]
    # more training seeds on the same episodes narrow it too
    (few,) = interval_estimates([_matrix(2, 16, seed=3)], reps=1000)
    (many,) = interval_estimates([_matrix(32, 16, seed=3)], reps=1000)
    assert many["iqm_ci"][1] - many["iqm_ci"][0] < few["iqm_ci"][1] - few["iqm_ci"][0]


def test_intervals_are_reproducible_and_leave_the_global_generator_alone():
    x = _matrix(3, 16)
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = interval_estimates([x, 2 * x], reps=300, seed=7)
    assert np.array_equal(np.random.get_state()[1], before)
    b = interval_estimates([x, 2 * x], reps=300, seed=7)
    assert a == b
    c = interval_estimates([x], reps=300, seed=8)
    assert c[0]["iqm_ci"] != a[0]["iqm_ci"]
    # the matrices share the resampled episodes: with one row (nothing else to resample)
    # a scaled copy gets the scaled interval
    row = _matrix(1, 16)
    d = interval_estimates([row, 2 * row], reps=300, seed=7)
    np.testing.assert_allclose(d[1]["iqm_ci"], 2 * np.asarray(d[0]["iqm_ci"]), rtol=1e-12)


def test_a_constant_or_single_episode_matrix_has_a_point_interval():
    (one,) = interval_estimates([np.array([[0.5]])], reps=50)
    assert one["iqm"] == one["iqm_ci"][0] == one["iqm_ci"][1] == 0.5
    (const,) = interval_estimates([np.full((2, 4), 3.0)], reps=50)
    assert const["iqm_ci"] == [3.0, 3.0]


def _records(train_seeds, episodes, values=None):
    out = []
    for i, ts in enumerate(train_seeds):
        for j, ep in enumerate(episodes):
            v = values[i][j] if values is not None else 0.01 * (1 + i + j)
            out.append({"train_seed": ts, "seed": ep, "rms_error": v, "return": -v,
                        "max_error": 2 * v, "action_rms": 0.1, "effort_rms": {"u1": 1.0},
                        "terminated": ep == episodes[-1] and ts == train_seeds[-1],
                        "termination": "diverged", "steps": 10, "control_steps": 10,
                        "cost_mean": 0.5,
                        "constraints": {c: {"steps": 0, "duration_s": 0.0, "max_excess": 0.0}
                                        for c in ("input_saturation", "state")},
                        "solver": None})
    return out


def test_score_matrix_rows_are_training_seeds_and_columns_episodes():
    recs = _records([2, 0], [5, 6, 7])
    m, seeds, eps = score_matrix(recs)
    assert seeds == [0, 2] and eps == [5, 6, 7]
    np.testing.assert_allclose(m, [[0.02, 0.03, 0.04], [0.01, 0.02, 0.03]])
    # an episode that one training seed lacks is left out (rliable needs a rectangle)
    m, seeds, eps = score_matrix([r for r in recs if not (r["train_seed"] == 0
                                                           and r["seed"] == 6)])
    assert eps == [5, 7] and m.shape == (2, 2)
    m, seeds, _ = score_matrix(_records([None], [0, 1]))
    assert seeds == [None] and m.shape == (1, 2)


def test_aggregate_reports_training_seeds_and_completed_episodes():
    values = _matrix(2, 4).tolist()
    a = aggregate(_records([0, 1], [0, 1, 2, 3], values), reps=200)
    assert a["training_seeds"] == [0, 1] and a["episodes_per_seed"] == 4
    assert a["episodes"] == 8 and a["terminations"] == 1 and a["completed"] == 7
    assert a["tracking_rmse_iqm"] == pytest.approx(stats.trim_mean(np.ravel(values), 0.25))
    assert a["control_steps"] == [10]
    b = aggregate(_records([None], [0, 1, 2]), reps=200)
    assert b["training_seeds"] == [] and b["episodes_per_seed"] == 3


def test_normalised_score_is_zero_for_zero_one_for_nmpc_and_monotone():
    zero, nmpc = 0.5, 0.002
    assert normalised_score(zero, zero, nmpc) == 0.0
    assert normalised_score(nmpc, zero, nmpc) == pytest.approx(1.0)
    rmse = np.geomspace(10.0, 1e-5, 50)
    scores = [normalised_score(r, zero, nmpc) for r in rmse]
    assert np.all(np.diff(scores) > 0)  # a lower error, a higher score
    assert normalised_score(0.001, zero, nmpc) > 1  # better than NMPC+EKF
    assert normalised_score(1.0, zero, nmpc) < 0  # worse than doing nothing
    # the log scale: the geometric middle of the two references scores 0.5
    assert normalised_score(np.sqrt(zero * nmpc), zero, nmpc) == pytest.approx(0.5)
    for bad in ((None, zero, nmpc), (0.1, None, nmpc), (0.1, zero, zero), (0.0, zero, nmpc),
                (float("nan"), zero, nmpc), (0.1, -1.0, nmpc)):
        assert normalised_score(*bad) is None


def test_learning_curve_band_over_seeds_on_a_common_grid():
    a = (np.array([100, 200, 400, 800]), np.array([0.0, 1.0, 2.0, 3.0]))
    b = (np.array([150, 300, 600, 1000]), np.array([1.0, 1.0, 1.0, 1.0]))
    band = learning_curve_band([a, b], points=5)
    t = np.asarray(band["timesteps"])
    assert t[0] == 150 and t[-1] == 800 and len(t) == 5  # where both seeds have data
    lo, mean, hi = (np.asarray(band[k]) for k in ("min", "mean", "max"))
    assert np.all(lo <= mean) and np.all(mean <= hi)
    np.testing.assert_allclose(mean, 0.5 * (np.interp(t, *a) + np.interp(t, *b)))
    single = learning_curve_band([a], points=4)
    assert single["min"] == single["mean"] == single["max"]
    assert learning_curve_band([])["timesteps"] == []


def _entry(agent, kind, rmse, score, rank, completed=4, episodes=4, scenario="default"):
    return {"env": "nmpc_gym/Crane-v0", "scenario": scenario, "agent": agent, "kind": kind,
            "label": agent.upper(), "tracking_rmse": rmse, "tracking_rmse_ci": [rmse, rmse],
            "score": score, "score_ci": [score, score], "rank": rank,
            "ratio_to_nmpc": rmse / 0.001, "completed": completed, "episodes": episodes}


def test_findings_say_where_rl_closes_the_gap_and_where_not():
    entries = []
    for scenario, rl_rmse in (("default", 0.01), ("mismatch", 0.0009), ("noise_x3", 0.05)):
        entries += [_entry("nmpc", "nmpc", 0.001, 1.0, 1, scenario=scenario),
                    _entry("sac", "rl", rl_rmse, 0.5, 2, scenario=scenario),
                    _entry("zero", "reference", 0.1, 0.0, 3, scenario=scenario)]
    gaps, findings = gap_summary(entries, ["nmpc_gym/Crane-v0"],
                                 ["default", "mismatch", "noise_x3"])
    assert [(g["scenario"], g["closes_gap"]) for g in gaps] == [
        ("default", False), ("mismatch", True), ("noise_x3", False)]
    assert gaps[1]["ratio"] == pytest.approx(0.9)
    text = findings[0]
    assert text.startswith("Crane-v0:")
    assert "RL closes the gap under mismatch" in text
    assert "RL does not close the gap under noise_x3" in text
    assert findings[-1].startswith("Over all envs, RL closes the gap to NMPC+EKF in 1 of 2")
    # an agent that does not complete its episodes does not close it
    entries[4]["completed"] = 3
    gaps, _ = gap_summary(entries, ["nmpc_gym/Crane-v0"], ["mismatch"])
    assert gaps[0]["closes_gap"] is False


# ------------------------------------------------------------ the board: ranks and scores
CRANE_ID = "nmpc_gym/Crane-v0"


def _agent_records(agent, train_seeds, rmse, terminated=()):
    """Episode records of ``agent`` on the crane's default scenario: four episodes per
    training seed, the RMSE of episode ``j`` ``rmse * (1 + 0.1 j)`` (so the intervals
    have a width); ``terminated`` lists the ``(train_seed, episode)`` that ended early."""
    values = [[rmse * (1.0 + 0.1 * j) for j in range(4)] for _ in train_seeds]
    recs = _records(train_seeds, [0, 1, 2, 3], values)
    for r in recs:
        r.update(env_id=CRANE_ID, scenario="default", agent=agent, label=agent.upper(),
                 error_unit="m", terminated=(r["train_seed"], r["seed"]) in terminated)
        r["constraints"]["state"]["limit"] = "rope margin"
    return recs


def _iqm_by_hand(recs):
    return stats.trim_mean([r["rms_error"] for r in recs], 0.25)


@pytest.fixture(scope="module")
def synthetic_board():
    """A board of one cell from hand-made records: (entries by agent, records by agent).

    ``ppo`` tracks better than NMPC but ends one of its 8 episodes early (1/8); ``td3``
    tracks better still and ends one of its 4 (1/4); ``sac`` tracks 10x worse than NMPC
    and completes every episode."""
    from nmpc_gym.evaluation.leaderboard import build_board

    recs = {
        "nmpc": _agent_records("nmpc", [None], 0.001),
        "zero": _agent_records("zero", [None], 0.1),
        "random": _agent_records("random", [None], 0.05),
        "sac": _agent_records("sac", [0], 0.01),
        "ppo": _agent_records("ppo", [0, 1], 0.0008, terminated={(1, 2)}),
        "td3": _agent_records("td3", [0], 0.0005, terminated={(0, 3)}),
    }
    entries = build_board([r for rs in recs.values() for r in rs], [CRANE_ID], ["default"],
                          list(recs), reps=300)
    return {e["agent"]: e for e in entries}, recs


def test_board_ranks_by_the_fraction_of_terminations_then_by_the_rmse(synthetic_board):
    """Ranking by hand: the agents that complete every episode by RMSE (nmpc 0.001 <
    sac 0.01 < random 0.05 < zero 0.1), then ppo (1 of 8 ended) before td3 (1 of 4)
    although td3's RMSE is the lowest of all."""
    by, _ = synthetic_board
    ranked = sorted(by.values(), key=lambda e: e["rank"])
    assert [e["agent"] for e in ranked] == ["nmpc", "sac", "random", "zero", "ppo", "td3"]
    assert [e["rank"] for e in ranked] == [1, 2, 3, 4, 5, 6]
    assert (by["ppo"]["terminations"], by["ppo"]["episodes"]) == (1, 8)
    assert (by["td3"]["terminations"], by["td3"]["episodes"]) == (1, 4)
    assert by["td3"]["tracking_rmse"] < by["ppo"]["tracking_rmse"] < by["nmpc"]["tracking_rmse"]


def test_board_scores_and_their_intervals_are_the_formula_by_hand(synthetic_board):
    """score = log(z / r) / log(z / n) with the RMSE IQMs (scipy's trimmed mean of the
    records); its interval maps the RMSE interval's ends, the high error to the low score:
    low end below the high end, the score inside."""
    by, recs = synthetic_board
    z, n = _iqm_by_hand(recs["zero"]), _iqm_by_hand(recs["nmpc"])
    for agent, e in by.items():
        r = _iqm_by_hand(recs[agent])
        assert e["tracking_rmse"] == pytest.approx(r, rel=1e-12)
        assert e["score"] == pytest.approx(np.log(z / r) / np.log(z / n), rel=1e-9)
        lo, hi = e["tracking_rmse_ci"]
        assert lo < r < hi, agent
        s_lo, s_hi = e["score_ci"]
        assert s_lo == pytest.approx(np.log(z / hi) / np.log(z / n), rel=1e-9)
        assert s_hi == pytest.approx(np.log(z / lo) / np.log(z / n), rel=1e-9)
        assert s_lo < e["score"] < s_hi, (agent, e["score_ci"], e["score"])
    # sac's error is 10x NMPC's: one decade of the zero policy's 2 decades below it
    assert by["sac"]["score"] == pytest.approx(0.5, abs=1e-9)


def test_board_ratio_to_nmpc_is_the_agents_rmse_over_nmpcs(synthetic_board):
    """ratio_to_nmpc = RMSE IQM of the agent / NMPC+EKF's: 10 for an agent 10x worse,
    below 1 for a better one; an agent 10x worse never closes the gap, though it completes
    its episodes."""
    by, recs = synthetic_board
    n = _iqm_by_hand(recs["nmpc"])
    for agent, e in by.items():
        assert e["ratio_to_nmpc"] == pytest.approx(_iqm_by_hand(recs[agent]) / n, rel=1e-12)
    assert by["sac"]["ratio_to_nmpc"] == pytest.approx(10.0)
    assert by["nmpc"]["ratio_to_nmpc"] == pytest.approx(1.0)
    assert by["ppo"]["ratio_to_nmpc"] == pytest.approx(0.8)
    # the best RL agent of the cell by rank is sac (ppo and td3 ended episodes early)
    gaps, findings = gap_summary(list(by.values()), [CRANE_ID], ["default"])
    (gap,) = gaps
    assert gap["best_rl"] == "sac" and gap["ratio"] == pytest.approx(10.0)
    assert gap["best_rl_completed"] == gap["best_rl_episodes"] == 4
    assert gap["closes_gap"] is False
    assert "the best RL agent trails NMPC+EKF" in findings[0]
    assert "(10x NMPC+EKF's" in findings[0]


def test_summary_tables_order_agents_by_their_mean_rank():
    """Two scenarios: the summary's rows by the mean of each agent's two ranks (by hand:
    a (1, 2) -> 1.5, b (3, 1) -> 2, c (2, 3) -> 2.5), each cell the score and completed."""
    from nmpc_gym.evaluation.report import summary_tables

    ranks = {"a": (1, 2), "b": (3, 1), "c": (2, 3)}
    entries = [{"env": CRANE_ID, "scenario": s, "agent": a, "label": a.upper(),
                "kind": "rl", "training_seeds": [0], "rank": r[i], "score": 0.25 * r[i],
                "completed": 4 - i, "episodes": 4}
               for a, r in ranks.items() for i, s in enumerate(("default", "noise"))]
    board = {"envs": [CRANE_ID], "scenarios": ["default", "noise"], "entries": entries}
    ((env, header, rows),) = summary_tables(board)
    assert env == CRANE_ID
    assert header[-2:] == ("default: score · completed", "noise: score · completed")
    assert rows == [["1.5", "A", "rl", "0", "0.25 · 4/4", "0.5 · 3/4"],
                    ["2", "B", "rl", "0", "0.75 · 4/4", "0.25 · 3/4"],
                    ["2.5", "C", "rl", "0", "0.5 · 4/4", "0.75 · 3/4"]]

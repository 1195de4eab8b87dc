"""Robustness sweeps: the ``<sweep>@<value>`` scenarios, the per-point check and a quick
run of ``nmpc-gym robustness``."""

import json

import pytest

from nmpc_gym.evaluation.robustness import check_points, main
from nmpc_gym.evaluation.scenarios import get_scenario, sweep_applies, sweeps

CRANE, ARM, ROBOT = "nmpc_gym/Crane-v0", "nmpc_gym/Arm-v0", "nmpc_gym/MobileRobot-v0"


def test_sweep_scenarios_change_one_thing():
    assert get_scenario("load@0.2").make_kwargs(CRANE)["params"].m == 0.2
    assert get_scenario("m2@1.5").make_kwargs(ARM)["params"].m2 == pytest.approx(7.5)
    assert get_scenario("noise@5").make_kwargs(ROBOT) == {"noise_scale": 5.0}
    from nmpc_gym.plants.spec import get_plant

    base = get_plant("arm").plant_friction()
    scaled = get_scenario("friction@2").make_kwargs(ARM)["friction"]
    assert scaled == base.scaled(2.0)
    assert get_scenario("load@0.15").name == "load@0.15"
    assert {"load", "m2", "friction", "noise", "unmodelled"} <= set(sweeps())  # declared + shared
    for sweep in sweeps().values():  # every grid holds the registered env's value
        assert sweep.nominal in sweep.values


@pytest.mark.parametrize(("name", "message"), [
    ("load@heavy", "not a number"), ("mass@0.2", "unknown sweep"),
    ("noise@-1", "positive number"), ("noise@nan", "positive number"),
    ("nosuch", "unknown scenario"),
])
def test_bad_sweep_scenarios_are_refused(name, message):
    with pytest.raises(ValueError, match=message):
        get_scenario(name)


def test_a_sweep_of_another_plant_is_refused():
    assert sweep_applies("load", CRANE) and not sweep_applies("load", ARM)
    with pytest.raises(ValueError, match="applies to the plants"):
        get_scenario("load@0.2").make_kwargs(ARM)


def _point(agent, iqm, ci, terminations=0, nmpc=False, value=1.0):
    return {"env": CRANE, "sweep": "noise", "value": value, "agent": agent,
            "tracking_rmse_iqm": iqm, "tracking_rmse_iqm_ci": ci,
            "terminations": terminations, "nmpc": nmpc}


def test_check_points_first_within_ci_and_terminations():
    first = check_points([_point("nmpc", 1.0, [0.9, 1.1], nmpc=True),
                          _point("baseline", 2.0, [1.5, 2.5])])[0]
    assert first["nmpc_first_or_within_ci"] and first["best_agent"] == "nmpc"
    within = check_points([_point("nmpc", 1.2, [1.0, 1.4], nmpc=True),
                           _point("baseline", 1.0, [0.8, 1.3])])[0]
    assert within["nmpc_first_or_within_ci"] and within["best_agent"] == "baseline"
    beaten = check_points([_point("nmpc", 1.5, [1.4, 1.6], nmpc=True),
                           _point("baseline", 1.0, [0.8, 1.3])])[0]
    assert not beaten["nmpc_first_or_within_ci"]
    # a low error with a termination neither ranks first nor counts for the NMPC
    ended = check_points([_point("nmpc", 0.5, [0.4, 0.6], terminations=1, nmpc=True),
                          _point("baseline", 1.0, [0.8, 1.3])])[0]
    assert ended["best_agent"] == "baseline" and not ended["nmpc_first_or_within_ci"]
    assert ended["nmpc_terminations"] == 1


def test_quick_robustness_run_writes_the_report(tmp_path):
    out = tmp_path / "reports"
    report = main(["--quick", "--env", ROBOT, "--sweep", "noise", "--policy", "nmpc",
                   "--policy", "zero", "--workers", "0", "--results",
                   str(tmp_path / "r.jsonl"), "--out", str(out)])
    data = json.loads((out / "robustness.json").read_text())
    assert data == json.loads(json.dumps(report))
    got = {(p["agent"], p["value"]) for p in data["points"]}
    assert got == {(a, v) for a in ("nmpc", "zero") for v in (1.0, 5.0)}
    assert all(p["episodes"] == 2 for p in data["points"])
    assert {c["value"] for c in data["checks"]} == {1.0, 5.0}
    assert (out / "figures" / "robustness.png").stat().st_size > 1000
    assert "measurement noise / nominal" in (out / "robustness.md").read_text()
    # resumed: the same call runs nothing new and gives the same points
    again = main(["--quick", "--env", ROBOT, "--sweep", "noise", "--policy", "nmpc",
                  "--policy", "zero", "--workers", "0", "--results",
                  str(tmp_path / "r.jsonl"), "--out", str(out)])
    assert [p["tracking_rmse_iqm"] for p in again["points"]] == [
        p["tracking_rmse_iqm"] for p in data["points"]]


def test_leaderboard_runs_the_sweeps_and_reports_them(tmp_path):
    """``nmpc-gym leaderboard --robustness``: the sweeps run first with the
    board's policies and envs, and the board carries their figure and finding."""
    from nmpc_gym.evaluation.leaderboard import main as leaderboard

    out = tmp_path / "board"
    board = leaderboard(["--quick", "--robustness", "--env", ROBOT, "--policy", "nmpc",
                         "--policy", "zero", "--workers", "0", "--out", str(out),
                         "--no-progress"])
    data = json.loads((out / "robustness.json").read_text())
    assert {p["agent"] for p in data["points"]} == {"nmpc", "zero"}
    # the shared sweeps (the robot declares an unmodelled effect, no sweep of its own)
    assert {p["sweep"] for p in data["points"]} == {"friction", "noise", "unmodelled"}
    assert (tmp_path / "board" / "robustness.jsonl").is_file()
    assert board["robustness"]["points"] == len(data["checks"]) == 6
    assert any(f["path"] == "figures/robustness.png" for f in board["figures"])
    assert any(f.startswith("Robustness sweeps") for f in board["findings"])
    assert "figures/robustness.png" in (out / "leaderboard.md").read_text()

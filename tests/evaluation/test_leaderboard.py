"""The leaderboard ``nmpc-gym leaderboard --quick``: files, schema, HTML rendering."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import contextlib
import html
import io
import json
import math
import re
import struct
import subprocess
from pathlib import Path

import gymnasium as gym
import pytest

from nmpc_gym.evaluation.leaderboard import main, quick_steps

CHROMIUM = Path("/usr/bin/chromium")
ENTRY_KEYS = {"env", "scenario", "agent", "label", "kind", "rank", "episodes", "tracking_rmse",
              "tracking_rmse_ci", "return_mean", "return_mean_ci", "terminations", "solver",
              "training_seeds", "completed", "score", "score_ci", "ratio_to_nmpc"}


@pytest.fixture(scope="module")
def quick_board(tmp_path_factory):
    """One quick leaderboard over NMPC, the baseline and zero on every env: (output dir,
    board)."""
    tmp = tmp_path_factory.mktemp("leaderboard")
    out = tmp / "reports"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        board = main(["--quick", "--episodes", "1", "--workers", "0", "--scenario", "default",
                      "--policy", "nmpc", "--policy", "baseline", "--policy", "zero",
                      "--out", str(out), "--no-progress"])
    return out, board


def _episode_records(out):
    """The results file's records by (env, agent): one episode each in the quick board."""
    lines = (out / "leaderboard.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines if line.strip()]
    by = {(r["env_id"], r["agent"]): r for r in records}
    assert len(by) == len(records) == 3 * 3
    return by


def _score_by_hand(rmse, zero, nmpc):
    return math.log(zero / rmse) / math.log(zero / nmpc)


def _png_size(data):
    """(width, height) from a PNG's IHDR chunk; fails on anything that is not a PNG."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_writes_markdown_html_json_and_figures(quick_board):
    """The ranked table of each env holds its three agents in the order of their episodes'
    RMSE (from the results file; none but the robot's zero policy ends early, and it is
    last anyway), each row with the RMSE and the score computed by hand; the figures are
    PNGs of the size of their panels (one per env, 90 dpi)."""
    out, board = quick_board
    recs = _episode_records(out)
    md = (out / "leaderboard.md").read_text()
    assert json.loads((out / "leaderboard.json").read_text()) == board
    for env in board["envs"]:
        mine = {a: r for (e, a), r in recs.items() if e == env}
        order = sorted(mine, key=lambda a: (mine[a]["terminated"], mine[a]["rms_error"]))
        assert order[0] == "nmpc" and order[-1] == "zero"
        section = md.split(f"## {env} — default")[1].split("\n## ")[0]
        rows = [line.split(" | ") for line in section.splitlines() if re.match(r"\| \d+ \|", line)]
        assert [(r[0], r[1]) for r in rows] == [(f"| {i}", mine[a]["label"])
                                                for i, a in enumerate(order, 1)]
        z, n = mine["zero"]["rms_error"], mine["nmpc"]["rms_error"]
        for row, agent in zip(rows, order):
            rmse = mine[agent]["rms_error"]
            assert row[2].split(" [")[0] == f"{_score_by_hand(rmse, z, n):.2g}", (env, row)
            assert row[3].split(" [")[0] == f"{rmse:.3g}", (env, row)
            completed = 0 if mine[agent]["terminated"] else 1
            assert row[6] == f"{completed}/1", (env, row)
    sizes = {Path(f["path"]).stem: _png_size((out / f["path"]).read_bytes())
             for f in board["figures"]}
    assert set(sizes) == {"scenario_gap", "solver_times", "arm_nmpc", "crane_nmpc",
                          "mobilerobot_nmpc"}
    n_envs = len(board["envs"])
    assert sizes["scenario_gap"] == (round(4.6 * n_envs * 90), round(4.4 * 90))
    assert sizes["solver_times"] == (round(4.2 * n_envs * 90), round(3.2 * 90))
    for name in ("arm_nmpc", "crane_nmpc", "mobilerobot_nmpc"):
        width, height = sizes[name]
        assert width >= 600 and height >= 400, (name, sizes[name])
        assert (out / "figures" / f"{name}.png").stat().st_size > 20_000  # not a blank


def test_json_schema(quick_board):
    out, board = quick_board
    on_disk = json.loads((out / "leaderboard.json").read_text())
    assert on_disk == board
    assert on_disk["schema_version"] == 2
    assert {"command", "date", "machine", "versions", "wall_time_s"} <= set(on_disk["meta"])
    entries = on_disk["entries"]
    assert len(entries) == 3 * 3  # envs x policies, one scenario
    for e in entries:
        assert ENTRY_KEYS <= set(e), ENTRY_KEYS - set(e)
        lo, hi = e["tracking_rmse_ci"]
        assert lo <= e["tracking_rmse"] <= hi
        assert e["training_seeds"] == [] and e["completed"] == e["episodes"] - e["terminations"]
        if e["agent"] in ("nmpc", "zero"):
            assert e["score"] == pytest.approx(1.0 if e["agent"] == "nmpc" else 0.0)
    # a score that is neither 0 nor 1 by construction: the baseline's, by hand from the
    # episodes' RMSE in the results file (one episode: the IQM is its RMSE)
    recs = _episode_records(out)
    for e in entries:
        if e["agent"] == "baseline":
            rmse = recs[(e["env"], "baseline")]["rms_error"]
            want = _score_by_hand(rmse, recs[(e["env"], "zero")]["rms_error"],
                                  recs[(e["env"], "nmpc")]["rms_error"])
            assert 0.1 < want < 0.95 and e["score"] == pytest.approx(want, rel=1e-9)
            assert e["score_ci"] == [pytest.approx(want, rel=1e-9)] * 2
            assert e["ratio_to_nmpc"] == pytest.approx(
                rmse / recs[(e["env"], "nmpc")]["rms_error"], rel=1e-12)
    assert on_disk["gaps"] == []  # no RL agent in this board
    for e in entries:  # the plant's own units and constraint
        spec = gym.make(e["env"]).unwrapped.plant_spec
        assert e["error_unit"] == spec.tracked.units[0]
        assert e["state_constraint"] == spec.report.description
        assert spec.report.description in on_disk["method"]
    assert {e["label"] for e in entries if e["agent"] == "baseline"} == {
        "computed-torque-pd", "flatness-pd", "kanayama"}
    for env in on_disk["envs"]:
        ranked = sorted((e for e in entries if e["env"] == env), key=lambda e: e["rank"])
        assert ranked[0]["agent"] == "nmpc"  # NMPC + EKF tracks best in every env
        assert ranked[0]["solver"]["steps"] > 0


def test_quick_runs_cut_the_episodes_to_half_at_most_300_steps(quick_board):
    assert [quick_steps(e) for e in ("nmpc_gym/Arm-v0", "nmpc_gym/Crane-v0",
                                      "nmpc_gym/MobileRobot-v0")] == [200, 300, 300]
    _, board = quick_board
    for e in board["entries"]:
        assert e["steps_mean"] <= quick_steps(e["env"])


def test_markdown_has_the_ranked_tables(quick_board):
    out, _ = quick_board
    md = (out / "leaderboard.md").read_text()
    assert "## nmpc_gym/Arm-v0 — default" in md
    assert "| 1 | NMPC+EKF (Gauss-Newton) |" in md
    assert "nmpc-gym leaderboard --quick" in md


def test_html_is_self_contained(quick_board):
    out, board = quick_board
    page = (out / "leaderboard.html").read_text()
    assert page.count("src='data:image/png;base64,") == len(board["figures"])
    assert not re.search(r"src=['\"](?!data:)", page)


def test_html_renders_its_images_in_headless_chromium(quick_board, tmp_path):
    if not CHROMIUM.exists():  # CI's set-up installs it: there a missing browser fails
        message = ("headless Chromium not installed (/usr/bin/chromium missing; "
                   "apt-get install -y chromium, as scripts/setup.sh does)")
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    out, board = quick_board
    probe = tmp_path / "probe.html"
    script = ("<script>window.addEventListener('load', () => document.body.setAttribute("
              "'data-rendered', JSON.stringify([...document.images].map("
              "i => [i.complete, i.naturalWidth, i.naturalHeight]))));"
              "window.addEventListener('load', () => document.body.setAttribute("
              "'data-backticks', String((document.body.innerText.match(/`/g) || []).length)"
              "));</script></body>")
    probe.write_text((out / "leaderboard.html").read_text().replace("</body>", script))
    result = subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu",
         "--disable-dev-shm-usage", "--virtual-time-budget=5000", "--dump-dom",
         probe.as_uri()],
        capture_output=True, text=True, timeout=120, check=True)
    match = re.search(r'data-rendered="([^"]*)"', result.stdout)
    assert match, result.stdout[-2000:]
    images = json.loads(html.unescape(match.group(1)))
    assert len(images) == len(board["figures"])
    for complete, width, height in images:
        assert complete and width > 300 and height > 200
    # what a reader sees holds no markdown: code spans are <code>, not raw backticks
    assert re.search(r'data-backticks="0"', result.stdout), result.stdout[-2000:]


def test_html_code_spans():
    from nmpc_gym.evaluation.report import inline_html

    assert inline_html("run `a < b` then `c`") == "run <code>a &lt; b</code> then <code>c</code>"
    assert inline_html("one ` tick") == "one ` tick"
    assert inline_html("a `b` c ` d") == "a <code>b</code> c ` d"


def test_user_trained_agent_and_resume(tiny_zoo, tmp_path):
    """A user-trained model runs through the leaderboard on its env; a rerun resumes from
    the results file (no new lines); on another env it is refused."""
    agent = tiny_zoo.plain_run  # a run folder of the zoo layout, trained on the crane
    out = tmp_path / "r"
    argv = ["--quick", "--episodes", "1", "--workers", "0", "--scenario", "default",
            "--policy", f"ppo:{agent}", "--policy", "zero", "--out", str(out),
            "--no-progress"]
    with contextlib.redirect_stdout(io.StringIO()):
        board = main([*argv, "--env", "crane"])
    assert {(e["env"], e["agent"]) for e in board["entries"]} == {
        ("nmpc_gym/Crane-v0", f"ppo:{agent}"), ("nmpc_gym/Crane-v0", "zero")}
    assert "learning_curves" in {Path(f["path"]).stem for f in board["figures"]}
    user = next(e for e in board["entries"] if e["kind"] == "rl")
    assert user["training_seeds"] == [0] and user["score"] is None  # no NMPC in the board
    lines = (out / "leaderboard.jsonl").read_text().splitlines()
    with contextlib.redirect_stdout(io.StringIO()):
        main([*argv, "--env", "crane"])
    assert (out / "leaderboard.jsonl").read_text().splitlines() == lines
    with pytest.raises(SystemExit, match="trained on nmpc_gym/Crane-v0, not nmpc_gym/Arm-v0"):
        with contextlib.redirect_stdout(io.StringIO()):
            main([*argv, "--env", "arm"])


def test_a_plant_registered_outside_the_package_gets_its_board(tmp_path):
    """The example user plant: its own units, constraint and episode figure; its own
    declared baseline, and no shipped RL agents, in its default policies."""
    import importlib.util

    if importlib.util.find_spec("examples") is None or \
            importlib.util.find_spec("examples.pendulum") is None:
        pytest.skip("examples/pendulum.py (the user-plant example) is not there")
    from nmpc_gym.evaluation.leaderboard import default_policies

    env_id = "pendulum_example/Pendulum-v0"
    out = tmp_path / "p"
    with contextlib.redirect_stdout(io.StringIO()):
        board = main(["--quick", "--episodes", "1", "--workers", "0", "--scenario", "default",
                      "--scenario", "mismatch", "--import", "examples.pendulum", "--env",
                      env_id, "--policy", "nmpc", "--policy", "zero", "--out", str(out),
                      "--no-progress"])
    spec = gym.make(env_id).unwrapped.plant_spec
    assert board["envs"] == [env_id] and board["meta"]["imports"] == ["examples.pendulum"]
    assert {(e["scenario"], e["agent"]) for e in board["entries"]} == {
        (s, a) for s in ("default", "mismatch") for a in ("nmpc", "zero")}
    for e in board["entries"]:
        assert e["error_unit"] == spec.tracked.units[0]
        assert e["state_constraint"] == spec.report.description
        assert e["steps_mean"] <= quick_steps(env_id)
    assert (out / "figures" / "pendulum_nmpc.png").stat().st_size > 1000
    assert default_policies([env_id], tmp_path / "no_zoo", lambda m: None)[env_id] == [
        "nmpc", "nmpc-cg", "baseline", "random", "zero"]


def test_scenario_gap_legend_is_outside_the_panels():
    """The legend of the tracking-error figure sits below the panels, where it covers no
    bar (inside a panel it hid the SAC and ppo-stack bars of the arm)."""
    from nmpc_gym.evaluation.report import plot_scenario_gap

    agents = [f"agent{i}" for i in range(12)]
    envs, scenarios = ["a/Arm-v0", "a/Crane-v0"], ["default", "mismatch"]
    entries = [{"env": e, "scenario": s, "agent": a, "tracking_rmse": 0.1 * (i + 1),
                "tracking_rmse_ci": (0.09 * (i + 1), 0.11 * (i + 1)), "error_unit": "rad"}
               for e in envs for s in scenarios for i, a in enumerate(agents)]
    fig = plot_scenario_gap(entries, envs, scenarios, agents)
    assert all(ax.get_legend() is None for ax in fig.axes)
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == agents
    colours = {tuple(p.get_facecolor()) for ax in fig.axes for p in ax.patches}
    assert len(colours) == len(agents)  # twelve agents, twelve colours
    # the legend lies below every panel
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    box = legend.get_window_extent(renderer)
    assert all(box.y1 <= ax.get_window_extent(renderer).y0 for ax in fig.axes)

"""Smoke test of the main job ``python -m evaluate.baselines --quick``."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import contextlib
import io
import json
import math

import matplotlib.image as mpimg
import numpy as np
import pytest

import nmpc_gym
from evaluate.baselines import ENVS, main

RECORD_KEYS = {
    "env_id", "policy", "seed", "steps", "terminated", "truncated", "termination", "return",
    "rms_error", "max_error", "rms_error_components", "max_error_components", "effort_rms",
    "wall_time_s",
}
#: Loose bounds on the RMS tracking error of the feedback controllers (rad, m, m).
FEEDBACK_BOUNDS = {
    ("nmpc_gym/Arm-v0", "nmpc-ekf"): 0.02,
    ("nmpc_gym/Crane-v0", "nmpc-ekf"): 0.005,
    ("nmpc_gym/MobileRobot-v0", "nmpc-ekf"): 0.05,
    ("nmpc_gym/Arm-v0", "computed-torque-pd"): 0.1,
    ("nmpc_gym/Crane-v0", "flatness-pd"): 0.01,
    ("nmpc_gym/MobileRobot-v0", "kanayama"): 0.2,
}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """Run the job once for the module: (output dir, returned summary, stdout)."""
    out = tmp_path_factory.mktemp("baselines")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        summary = main(["--quick", "--out", str(out)])
    return out, summary, stdout.getvalue()


def test_writes_all_files(quick_run):
    out, _, _ = quick_run
    names = ["results.jsonl", "summary.json", "summary.md"]
    names += [f"{spec.short_name}.png" for spec in ENVS.values()]
    for name in names:
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0, name


def test_results_jsonl_has_one_record_per_episode(quick_run):
    out, _, _ = quick_run
    lines = (out / "results.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    expected = {(env_id, p.name) for env_id, spec in ENVS.items() for p in spec.policies}
    assert {(r["env_id"], r["policy"]) for r in records} == expected
    assert len(records) == len(expected)  # --quick: one episode per policy
    for r in records:
        assert RECORD_KEYS <= set(r), RECORD_KEYS - set(r)
        assert r["seed"] == 0
        assert r["steps"] >= 1
        assert set(r["rms_error_components"]) == set(r["max_error_components"])
        assert len(r["effort_rms"]) == 2
        if r["env_id"] in ("nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0"):
            assert r["steps"] <= 300


def test_figures_are_real_images(quick_run):
    out, _, _ = quick_run
    for spec in ENVS.values():
        image = mpimg.imread(out / f"{spec.short_name}.png")
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
        assert np.ptp(image[..., :3]) > 0.5  # not a blank canvas


def test_summary_covers_every_env_and_the_feedback_baselines_track(quick_run):
    out, summary, _ = quick_run
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    assert set(nmpc_gym.ENV_IDS) <= set(on_disk["results"])
    assert on_disk["versions"]["nmpc_gym"] == nmpc_gym.__version__
    assert on_disk["quick"] is True
    for (env_id, policy), bound in FEEDBACK_BOUNDS.items():
        s = on_disk["results"][env_id][policy]
        assert s["episodes"] == 1
        assert s["terminations"] == 0
        assert s["rms_error_mean"] is not None and math.isfinite(s["rms_error_mean"])
        assert s["rms_error_mean"] < bound, (env_id, policy, s["rms_error_mean"])


def test_stdout_ends_with_the_summary_as_json(quick_run):
    out, summary, stdout = quick_run
    lines = stdout.strip().splitlines()
    assert json.loads(lines[-1]) == summary
    assert "| computed-torque-pd |" in stdout
    assert (out / "summary.md").read_text().strip() in stdout

"""Learned agents in the evaluation: metrics over every sample with ``control_steps > 1``,
the agent's env kwargs, its training seeds from the zoo, and a tiny leaderboard run."""

from __future__ import annotations

import contextlib
import io
import json

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

from nmpc_gym.evaluation.episodes import _ENV_CACHE, execute_task, make_env, run_episode
from nmpc_gym.evaluation.policies import (
    AGENT_ENV_KWARGS,
    RL_AGENTS,
    agent_runs,
    model_fingerprint,
    parse_policy_spec,
)
from nmpc_gym.evaluation.run import make_tasks, run_tasks
from tests.evaluation.conftest import CONTROL_STEPS, CRANE

ARM = "nmpc_gym/Arm-v0"


class HeldSequence:
    """Actions ``actions[i // hold]`` at the i-th call, whatever the observation."""

    def __init__(self, actions: np.ndarray, hold: int) -> None:
        self.actions, self.hold, self.i = actions, hold, 0

    def seed(self, seed: int) -> None:
        self.i = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        a = self.actions[min(self.i // self.hold, len(self.actions) - 1)]
        self.i += 1
        return a, state


def _truth(env_id, scenario, kwargs, actions, samples, seed):
    """The metrics of stepping the env one sample at a time (control_steps=1), holding
    each action for CONTROL_STEPS samples, computed here from the per-step infos."""
    env = gym.make(env_id, **{**kwargs, **_scenario(env_id, scenario)},
                   max_episode_steps=samples)
    env.reset(seed=seed)
    base = env.unwrapped
    err, u, rewards, costs = [], [], [], []
    requested = []
    for i in range(samples):
        a = actions[i // CONTROL_STEPS]
        _, r, terminated, truncated, info = env.step(a)
        err.append(info["tracking_error"])
        u.append(info["input"])
        rewards.append(r)
        costs.append(info["cost"])
        requested.append(a)
        if terminated or truncated:
            break
    norm = np.linalg.norm(np.asarray(err), axis=1)
    u = np.asarray(u)
    applied = 2 * (u - base.u_low) / (base.u_high - base.u_low) - 1
    return {
        "steps": len(err), "terminated": bool(terminated), "rms_error": np.sqrt(np.mean(norm**2)),
        "max_error": norm.max(), "final_error": norm[-1], "return": float(np.sum(rewards)),
        "cost_mean": float(np.mean(costs)),
        "effort_rms": np.sqrt(np.mean(u**2, axis=0)),
        "saturated": int(np.sum(np.max(np.abs(applied), axis=1) >= 0.999)),
        "action_rms": np.sqrt(np.mean(np.asarray(requested, dtype=float) ** 2)),
    }


def _scenario(env_id, scenario):
    from nmpc_gym.evaluation.scenarios import get_scenario

    return get_scenario(scenario).make_kwargs(env_id)


@pytest.mark.parametrize("env_id, scenario, action, amplitude", [
    # (residual actions hold their feedforward over the control period, so their one-
    # sample-per-step equivalent is not the same action; the metrics do not depend on it)
    (CRANE, "default", "plain", 0.3),
    (CRANE, "mismatch", "plain", 0.4),
    (ARM, "noise_x3", "plain", 1.1),  # saturates and ends early, inside a held step
])
def test_metrics_over_the_samples_of_held_steps_equal_one_sample_per_step(
        env_id, scenario, action, amplitude):
    samples, seed = 200, 3
    rng = np.random.default_rng(7)
    actions = rng.uniform(-amplitude, amplitude, size=(samples // CONTROL_STEPS, 2))
    actions[0] = amplitude  # beyond the bound when amplitude > 1
    actions = actions.astype(np.float32)
    truth = _truth(env_id, scenario, {"action": action}, actions, samples, seed)
    env = make_env(env_id, scenario, samples, {"action": action,
                                               "control_steps": CONTROL_STEPS})
    assert env.unwrapped.control_steps == CONTROL_STEPS
    m = run_episode(env, HeldSequence(actions, 1), seed, record_trajectory=True)
    assert m["steps"] == truth["steps"] and m["terminated"] == truth["terminated"]
    assert m["env_steps"] == -(-truth["steps"] // CONTROL_STEPS)
    assert m["control_steps"] == CONTROL_STEPS
    for k in ("rms_error", "max_error", "final_error", "return", "cost_mean", "action_rms"):
        assert m[k] == pytest.approx(truth[k], rel=1e-9, abs=1e-12), k
    np.testing.assert_allclose(list(m["effort_rms"].values()), truth["effort_rms"],
                               rtol=1e-9)
    assert m["constraints"]["input_saturation"]["steps"] == truth["saturated"]
    assert m["trajectory"]["tracking_error"].shape[0] == truth["steps"] + 1
    if env_id == ARM:
        assert truth["terminated"] and truth["steps"] % CONTROL_STEPS != 0
        assert truth["saturated"] > 0
    # the runner's own control_steps=1 run of the same held actions agrees
    one = run_episode(make_env(env_id, scenario, samples, {"action": action}),
                      HeldSequence(actions, CONTROL_STEPS), seed)
    for k in ("rms_error", "max_error", "return", "steps"):
        assert one[k] == pytest.approx(m[k], rel=1e-9), k


def test_the_agents_interface_kwargs_reach_the_env_and_the_scenario_wins():
    env = make_env(CRANE, "mismatch", 100, {"action": "residual", "control_steps": 5})
    base = env.unwrapped
    assert (base.action_mode, base.control_steps) == ("residual", 5)
    assert base.params.m == pytest.approx(0.13)  # the scenario's plant
    assert env.spec.max_episode_steps == 20  # the cut in samples: 100 / 5 env steps
    clash = make_env(CRANE, "noise_x3", None, {"noise_scale": 1.0, "observation": "raw"})
    assert clash.unwrapped.noise_scale == 3.0 and clash.unwrapped.observation_mode == "raw"
    assert "observation" in AGENT_ENV_KWARGS and "noise_scale" not in AGENT_ENV_KWARGS


def test_agent_names_are_the_zoos():
    zoo = pytest.importorskip("nmpc_gym.agents.store")
    assert RL_AGENTS == zoo.agent_names()
    spec = parse_policy_spec("td3-residual")
    assert (spec.kind, spec.variant, spec.agent, spec.is_shipped) == (
        "td3", "residual", "td3-residual", True)
    assert spec.label() == "TD3 (residual)"
    with pytest.raises(ValueError, match="takes no path"):
        parse_policy_spec("ppo-residual:model.zip")


def test_a_shipped_agent_is_every_training_seed_with_its_env_kwargs(tiny_zoo):
    runs = agent_runs(parse_policy_spec("ppo-residual"), CRANE, tiny_zoo.root)
    assert [r.train_seed for r in runs] == [0, 1]
    for r in runs:
        assert dict(r.env_kwargs) == {"action": "residual", "control_steps": CONTROL_STEPS}
        assert r.fingerprint == model_fingerprint(r.model_file)
    tasks = make_tasks([CRANE], ["mismatch"], ["ppo-residual", "zero"], episodes=2, seed=4,
                       max_episode_steps=60, zoo=tiny_zoo.root)
    rl = [t for t in tasks if t.policy == "ppo-residual"]
    assert sorted((t.train_seed, t.seed) for t in rl) == [(0, 4), (0, 5), (1, 4), (1, 5)]
    assert len({t.key for t in tasks}) == len(tasks) == 6
    assert {t.model for t in rl} == {r.fingerprint for r in runs}
    _ENV_CACHE.clear()
    records = [execute_task(t) for t in tasks if t.seed == 4]
    for r in records:
        assert r["steps"] == 60  # samples, whatever the control period
        if r["agent"] == "ppo-residual":
            assert r["env_kwargs"] == {"action": "residual", "control_steps": CONTROL_STEPS}
            assert r["control_steps"] == CONTROL_STEPS and r["env_steps"] == 6
            assert r["train_seed"] in (0, 1) and r["model"] in {x.fingerprint for x in runs}
        else:
            assert r["env_kwargs"] == {} and r["control_steps"] == 1
            assert r["train_seed"] is None and r["model"] is None
    # envs are cached by their full kwargs: one per agent interface
    assert len([k for k in _ENV_CACHE if k[:2] == (CRANE, "mismatch")]) == 2
    json.dumps(records)


def test_a_missing_agent_is_an_error_or_a_note(tiny_zoo, tmp_path):
    with pytest.raises(FileNotFoundError, match="no shipped sac agent for nmpc_gym/Crane-v0"):
        make_tasks([CRANE], ["default"], ["sac"], 1, zoo=tiny_zoo.root)
    notes = []
    tasks = make_tasks([CRANE], ["default"], ["sac", "zero"], 1, zoo=tiny_zoo.root,
                       missing=notes.append)
    assert {t.policy for t in tasks} == {"zero"} and "left out" in notes[0]
    from nmpc_gym.evaluation.leaderboard import default_policies

    notes = []
    got = default_policies([CRANE], tiny_zoo.root, notes.append)
    assert got[CRANE] == ["nmpc", "nmpc-cg", "nmpc-adaptive", "baseline", "ppo",
                          "ppo-residual", "random", "zero"]
    # missing agents of the shipped training set are noted (not sac-residual, sac-stack,
    # ...: the shipped set has none); so are the mixes, which this zoo lacks
    rl = [n for n in notes if "left out (" not in n]
    assert sorted(n.split()[2] for n in rl) == ["ppo-stack", "sac", "td3"]
    mixes = [n.split()[1] for n in notes if "left out (" in n]
    assert mixes == ["nmpc-learned", "nmpc-learned-nf", "nmpc-tuned", "nmpc-residual",
                     "nmpc-distilled"]
    empty = default_policies([CRANE], tmp_path / "no_zoo", lambda m: None)
    assert empty[CRANE] == ["nmpc", "nmpc-cg", "nmpc-adaptive", "baseline", "random",
                            "zero"]


def test_a_user_run_folder_brings_its_seed_and_env_kwargs(tiny_zoo, tmp_path):
    folder = tiny_zoo.residual_runs[1]
    spec = parse_policy_spec(f"ppo:{folder}")
    (run,) = agent_runs(spec, CRANE)
    assert run.train_seed == 1 and dict(run.env_kwargs)["control_steps"] == CONTROL_STEPS
    records = run_tasks(make_tasks([CRANE], ["default"], [spec.spec], 1,
                                   max_episode_steps=30), tmp_path / "r.jsonl", progress=False)
    assert records[0]["train_seed"] == 1 and records[0]["control_steps"] == CONTROL_STEPS


def test_a_retrained_agent_is_not_taken_for_the_old_one(tiny_zoo, tmp_path):
    """The model's fingerprint is part of an episode's identity: after retraining, the
    results file's episodes of the old model are not reused."""
    import shutil

    from tests.evaluation.conftest import train_tiny

    zoo = tmp_path / "zoo"
    shutil.copytree(tiny_zoo.root, zoo)
    path = tmp_path / "results.jsonl"
    first = run_tasks(make_tasks([CRANE], ["default"], ["ppo"], 1, max_episode_steps=20,
                                 zoo=zoo), path, progress=False)
    shutil.rmtree(zoo / "ppo")
    train_tiny(zoo, CRANE, 0, env_kwargs={"observation": "raw"})  # same seed, new model
    tasks = make_tasks([CRANE], ["default"], ["ppo"], 1, max_episode_steps=20, zoo=zoo)
    assert tasks[0].model != first[0]["model"]
    second = run_tasks(tasks, path, progress=False)
    assert second[0]["model"] == tasks[0].model
    assert second[0]["env_kwargs"] == {"observation": "raw"}
    assert len(path.read_text().splitlines()) == 2


@pytest.fixture(scope="module")
def tiny_board(tiny_zoo, tmp_path_factory):
    from nmpc_gym.evaluation.leaderboard import main

    out = tmp_path_factory.mktemp("board")
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        board = main(["--quick", "--episodes", "2", "--workers", "0", "--env", "crane",
                      "--scenario", "default", "--scenario", "noise_x3",
                      "--zoo", str(tiny_zoo.root), "--bootstrap-reps", "100",
                      "--policy", "nmpc", "--policy", "zero", "--policy", "random",
                      "--policy", "ppo-residual", "--policy", "sac", "--out", str(out),
                      "--no-progress"])
    return out, board


def test_a_tiny_leaderboard_writes_training_seeds_and_scores(tiny_board):
    out, board = tiny_board
    assert json.loads((out / "leaderboard.json").read_text()) == board
    assert board["schema_version"] == 2
    assert any("sac" in n and "left out" in n for n in board["meta"]["notes"])
    entries = {(e["scenario"], e["agent"]): e for e in board["entries"]}
    assert set(entries) == {(s, a) for s in ("default", "noise_x3")
                            for a in ("nmpc", "zero", "random", "ppo-residual")}
    for (scenario, agent), e in entries.items():
        assert e["kind"] == {"nmpc": "nmpc", "ppo-residual": "rl"}.get(agent, "reference")
        assert isinstance(e["training_seeds"], list)
        lo, hi = e["tracking_rmse_ci"]
        assert lo <= e["tracking_rmse"] <= hi
        if agent == "ppo-residual":
            assert e["training_seeds"] == [0, 1] and e["episodes"] == 4
            assert e["episodes_per_seed"] == 2 and e["control_steps"] == [CONTROL_STEPS]
            assert e["env_kwargs"] == {"action": "residual", "control_steps": CONTROL_STEPS}
            assert e["steps_mean"] <= 300
        else:
            assert e["training_seeds"] == [] and e["episodes"] == 2
        z, n = entries[(scenario, "zero")], entries[(scenario, "nmpc")]
        want = (np.log(z["tracking_rmse"] / e["tracking_rmse"])
                / np.log(z["tracking_rmse"] / n["tracking_rmse"]))
        assert e["score"] == pytest.approx(want)
    assert entries[("default", "zero")]["score"] == 0.0
    assert entries[("default", "nmpc")]["score"] == pytest.approx(1.0)
    assert [(g["scenario"], g["best_rl"]) for g in board["gaps"]] == [
        ("default", "ppo-residual"), ("noise_x3", "ppo-residual")]
    assert board["findings"] and "noise_x3" in board["findings"][0]
    curves = board["learning_curves"][CRANE]["ppo-residual"]
    assert curves["seeds"] == [0, 1] and len(curves["runs"]) == 2
    assert all(lo <= m <= hi for lo, m, hi in zip(curves["min"], curves["mean"],
                                                   curves["max"]))


def test_the_report_shows_scores_beside_the_zero_and_random_policies(tiny_board):
    out, board = tiny_board
    md = (out / "leaderboard.md").read_text()
    assert "## Normalised scores" in md and "log(RMSE_zero / RMSE_agent)" in md
    assert "log scale because the errors span decades" in md
    summary = md.split("## Normalised scores")[1].split("## The best RL agent")[0]
    for label in ("| zero |", "| random |", "| PPO (residual) |", "| NMPC+EKF (Gauss-Newton) |"):
        assert label in summary
    assert "· 4/4" in summary  # completed episodes over both training seeds
    assert board["findings"][0] in md
    html = (out / "leaderboard.html").read_text()
    assert "Normalised scores" in html and "closes the gap" in html


def test_rliable_iqm_in_the_board_is_that_of_the_records(tiny_board):
    out, board = tiny_board
    records = [json.loads(line) for line in (out / "leaderboard.jsonl").read_text().splitlines()]
    rl = [r["rms_error"] for r in records
          if r["agent"] == "ppo-residual" and r["scenario"] == "default"]
    e = next(e for e in board["entries"]
             if e["agent"] == "ppo-residual" and e["scenario"] == "default")
    assert len(rl) == 4 and e["tracking_rmse"] == pytest.approx(stats.trim_mean(rl, 0.25))


def test_retuned_nmpc_settings_make_new_episodes(monkeypatch):
    """An NMPC variant's tasks carry a fingerprint of the settings it builds itself from,
    so that a results file's episodes of the old weights are not reused after a retune;
    policies without settings carry none."""
    import dataclasses

    from nmpc_gym.evaluation.policies import controller_fingerprint

    tasks = {t.policy: t for t in make_tasks([CRANE], ["default"],
                                              ["nmpc", "nmpc-adaptive", "zero"], episodes=1)}
    assert tasks["zero"].model is None
    fp = tasks["nmpc"].model
    assert fp.startswith("settings-") and fp != tasks["nmpc-adaptive"].model
    from nmpc_gym.plants import registry

    info = registry.plant_info("crane")
    nmpc = info.tuning.nmpc.replace(state_weight=tuple(2.0 * w for w in
                                                       info.tuning.nmpc.state_weight))
    retuned = dataclasses.replace(info, tuning=dataclasses.replace(info.tuning, nmpc=nmpc))
    monkeypatch.setitem(registry._INFOS, "crane", retuned)
    assert controller_fingerprint(parse_policy_spec("nmpc"), "crane") != fp
    monkeypatch.undo()
    assert controller_fingerprint(parse_policy_spec("nmpc"), "crane") == fp

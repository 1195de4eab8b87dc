"""The policy kinds that read files of the agent zoo (``nmpc-tuned``: tuned settings;
``nmpc-learned``, ``nmpc-learned-nf``: a learned friction model) read them from the zoo
the programs are given (``--zoo``), not from the default one: their availability, their
policy, their controller fingerprint and the evaluation's tasks."""

import json
import shutil

import gymnasium as gym
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.learned_friction import learned_path
from nmpc_gym.agents.policy_specs import (
    controller_fingerprint,
    policy_kinds,
    policy_unavailable,
    variant_unavailable,
)
from nmpc_gym.agents.registry import make_policy
from nmpc_gym.agents.tuned import tuned_path
from nmpc_gym.agents.zoo_layout import AGENTS_ZOO
from nmpc_gym.evaluation.episodes import _task_policy
from nmpc_gym.evaluation.leaderboard import default_policies
from nmpc_gym.evaluation.run import make_tasks

ARM = "nmpc_gym/Arm-v0"


def _tuned_zoo(zoo, factor):
    """A zoo with the shipped arm tuning, its state-weight factor set to ``factor``."""
    data = json.loads(tuned_path(ARM).read_text())
    data["factors"]["state_weight"] = factor
    path = tuned_path(ARM, zoo)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(data))
    return data


def test_the_file_kinds_declare_it():
    kinds = policy_kinds()
    assert all(kinds[k].zoo_files for k in ("nmpc-tuned", "nmpc-learned", "nmpc-learned-nf"))
    assert not any(kinds[k].zoo_files for k in ("nmpc", "nmpc-adaptive", "baseline"))


def test_an_empty_zoo_has_none_of_them(tmp_path):
    assert policy_unavailable("nmpc-tuned", "arm") is None  # the shipped zoo has them
    why = policy_unavailable("nmpc-tuned", "arm", tmp_path)
    assert "no tuned NMPC of plant 'arm'" in why
    for kind in ("nmpc-learned", "nmpc-learned-nf"):
        assert policy_unavailable(kind, "arm") is None
        assert f"no {kind} model learned" in policy_unavailable(kind, "arm", tmp_path)
        assert variant_unavailable(kind, ARM, "unmodelled") is None
        assert str(tmp_path) in variant_unavailable(kind, ARM, "unmodelled", tmp_path)
    with pytest.raises(ValueError, match="no tuned NMPC"):
        make_tasks([ARM], ["default"], ["nmpc-tuned"], 1, zoo=tmp_path)


def test_the_tuned_policy_has_the_given_zoos_factors(tmp_path):
    shipped = json.loads(tuned_path(ARM).read_text())["factors"]["state_weight"]
    factor = 7.0 * shipped
    _tuned_zoo(tmp_path, factor)
    env = gym.make(ARM)
    try:
        default = make_policy("nmpc-tuned", env).settings.state_weight
        given = make_policy("nmpc-tuned", env, zoo=tmp_path).settings.state_weight
    finally:
        env.close()
    assert given == pytest.approx(tuple(7.0 * w for w in default), rel=1e-12)


def test_the_learned_policy_reads_the_given_zoos_model(tmp_path):
    src = learned_path(ARM, "default", AGENTS_ZOO, "nmpc-learned")
    dst = learned_path(ARM, "default", tmp_path, "nmpc-learned")
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    env = gym.make(ARM)
    try:
        policy = make_policy("nmpc-learned", env, zoo=tmp_path)
    finally:
        env.close()
    assert hasattr(policy, "predict")
    dst.unlink()
    env = gym.make(ARM)
    try:
        with pytest.raises(ValueError, match="no nmpc-learned model learned"):
            make_policy("nmpc-learned", env, zoo=tmp_path)
    finally:
        env.close()


def test_the_fingerprint_and_the_tasks_follow_the_given_zoo(tmp_path):
    same, other = tmp_path / "same", tmp_path / "other"
    shutil.copytree(tuned_path(ARM).parent, tuned_path(ARM, same).parent)
    _tuned_zoo(other, 3.0)
    shipped = controller_fingerprint("nmpc-tuned", "arm")
    assert controller_fingerprint("nmpc-tuned", "arm", same) == shipped  # same file
    assert controller_fingerprint("nmpc-tuned", "arm", other) != shipped
    task, = make_tasks([ARM], ["default"], ["nmpc-tuned"], 1, seed=5000, zoo=other,
                       max_episode_steps=5)
    assert task.zoo == str(other)
    assert task.model == controller_fingerprint("nmpc-tuned", "arm", other)
    _, policy, *_ = _task_policy(task)
    default = make_tasks([ARM], ["default"], ["nmpc-tuned"], 1, seed=5000,
                         max_episode_steps=5)[0]
    _, policy_default, *_ = _task_policy(default)
    ratio = 3.0 / json.loads(tuned_path(ARM).read_text())["factors"]["state_weight"]
    assert policy.settings.state_weight == pytest.approx(
        tuple(ratio * w for w in policy_default.settings.state_weight), rel=1e-12)


def test_the_board_takes_the_mixes_the_given_zoo_has(tmp_path):
    _tuned_zoo(tmp_path, 1.0)
    notes = []
    policies = default_policies([ARM], tmp_path, notes.append)[ARM]
    assert "nmpc-tuned" in policies
    assert "nmpc-learned" not in policies and "nmpc-learned-nf" not in policies
    assert any("nmpc-learned left out (no nmpc-learned model learned" in n for n in notes)


def test_the_real_time_check_and_lock_step_read_the_given_zoo(tmp_path):
    from nmpc_gym.agents.registry import check_policy
    from nmpc_gym.realtime.lockstep import run_lockstep

    check_policy("nmpc-tuned", ARM)  # the shipped zoo has it
    with pytest.raises(ValueError, match="no tuned NMPC"):
        check_policy("nmpc-tuned", ARM, zoo=tmp_path)
    with pytest.raises(ValueError, match="no tuned NMPC"):
        run_lockstep(ARM, 3, policy="nmpc-tuned", zoo=str(tmp_path))
    _tuned_zoo(tmp_path, 1.0)
    check_policy("nmpc-tuned", ARM, zoo=tmp_path)
    assert run_lockstep(ARM, 3, policy="nmpc-tuned", zoo=str(tmp_path)).steps == 3

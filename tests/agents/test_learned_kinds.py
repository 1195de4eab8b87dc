"""The two learned-model kinds (nmpc-learned: a residual network; nmpc-learned-nf: a
neuro-fuzzy model of the whole friction) as policy kinds: each reads its own folder of the
zoo, says which command makes a missing file, and its files are part of its controller
fingerprint (a refit reruns its episodes, the other kind's stay)."""

import shutil

import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.learned_friction import LEARNED_KINDS, learn_command, learned_path
from nmpc_gym.agents.policy_specs import (
    LEARNED_MODEL_KINDS,
    NMPC_KINDS,
    controller_fingerprint,
    policy_kinds,
    policy_unavailable,
    variant_unavailable,
)
from nmpc_gym.agents.zoo_layout import AGENTS_ZOO

ARM = "nmpc_gym/Arm-v0"


def test_both_forms_are_nmpc_kinds_with_their_own_folders(tmp_path):
    assert set(LEARNED_KINDS.values()) == set(LEARNED_MODEL_KINDS)
    assert set(LEARNED_MODEL_KINDS) <= set(NMPC_KINDS) and set(LEARNED_MODEL_KINDS) <= set(
        policy_kinds())
    paths = {k: learned_path(ARM, "unmodelled", tmp_path, k) for k in LEARNED_MODEL_KINDS}
    assert len(set(paths.values())) == 2
    assert all(p.parent.parent.name == k for k, p in paths.items())
    assert learn_command(ARM, "mismatch", "nmpc-learned-nf").endswith(
        "--scenario mismatch --model neuro-fuzzy")
    assert "--model" not in learn_command(ARM, "mismatch")
    with pytest.raises(ValueError, match="kind must be one of"):
        learned_path(ARM, "default", tmp_path, "nmpc-learned-gp")


def test_a_missing_file_is_said_with_its_command(tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GYM_ZOO", str(tmp_path))
    why = policy_unavailable("nmpc-learned-nf", "arm")
    assert "no nmpc-learned-nf model learned" in why and "--model neuro-fuzzy" in why
    assert "--model" not in policy_unavailable("nmpc-learned", "arm")
    # one form's files do not make the other available
    src = learned_path(ARM, "unmodelled", AGENTS_ZOO, "nmpc-learned")
    dst = learned_path(ARM, "unmodelled", tmp_path, "nmpc-learned")
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    assert policy_unavailable("nmpc-learned", "arm") is None
    assert policy_unavailable("nmpc-learned-nf", "arm") is not None
    assert variant_unavailable("nmpc-learned", ARM, "unmodelled") is None
    assert variant_unavailable("nmpc-learned", ARM, "mismatch") is not None
    why = variant_unavailable("nmpc-learned-nf", ARM, "unmodelled")
    assert "--scenario unmodelled --model neuro-fuzzy" in why


def test_each_kinds_fingerprint_follows_its_own_files(tmp_path, monkeypatch):
    monkeypatch.setenv("NMPC_GYM_ZOO", str(tmp_path))
    before = {k: controller_fingerprint(k, "arm") for k in LEARNED_MODEL_KINDS}
    assert before["nmpc-learned"] != before["nmpc-learned-nf"]
    src = learned_path(ARM, "unmodelled", AGENTS_ZOO, "nmpc-learned-nf")
    dst = learned_path(ARM, "unmodelled", tmp_path, "nmpc-learned-nf")
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    after = {k: controller_fingerprint(k, "arm") for k in LEARNED_MODEL_KINDS}
    assert after["nmpc-learned"] == before["nmpc-learned"]
    assert after["nmpc-learned-nf"] != before["nmpc-learned-nf"]

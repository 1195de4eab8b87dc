"""Corrupted model and data files give a ValueError that names the file, says what is wrong
and how to recover -- never a raw library error (EOFError, BadZipFile, UnpicklingError,
torch's RuntimeError, SB3's AssertionError) and never a silently changed model.

Every corrupted file is built in ``tmp_path`` from the real one: truncated, with one byte
flipped, or with other content."""

from __future__ import annotations

import hashlib
import importlib.resources
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.identification import FrictionData
from nmpc_gym.models.friction_files import (
    SHIPPED_NEURO_FUZZY,
    load_neuro_fuzzy_friction,
    load_shipped_neuro_fuzzy_friction,
)

SHIPPED = Path(nmpc_gym.__file__).resolve().parent / "data" / "friction"
ROOT = Path(__file__).resolve().parents[2]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _truncate(src: Path, dst: Path, keep: int) -> Path:
    dst.write_bytes(src.read_bytes()[:keep])
    return dst


def _flip(src: Path, dst: Path, offset: int, mask: int = 0x01) -> Path:
    raw = bytearray(src.read_bytes())
    raw[offset] ^= mask
    dst.write_bytes(bytes(raw))
    return dst


def _copy_shipped(dst: Path) -> Path:
    """The three shipped files in ``dst`` (same names)."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in SHIPPED_NEURO_FUZZY.values():
        shutil.copy(SHIPPED / name, dst / name)
    return dst


# ------------------------------------------------------------------ the shipped kernel
def test_shipped_record_holds_the_checksums_of_the_shipped_files():
    record = json.loads((SHIPPED / SHIPPED_NEURO_FUZZY["record"]).read_text())
    assert record["kernel_sha256"] == _sha256(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"])
    assert record["state_dict_sha256"] == _sha256(SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"])
    assert record["files"]["kernel"] == SHIPPED_NEURO_FUZZY["kernel"]


@pytest.fixture
def fake_package(tmp_path, monkeypatch):
    """``importlib.resources.files("nmpc_gym")`` pointed at a copy of the package data,
    so that the shipped loader reads files the test may corrupt."""
    root = tmp_path / "pkg"
    folder = _copy_shipped(root / "data" / "friction")
    real = importlib.resources.files

    def files(package):
        return root if package == "nmpc_gym" else real(package)

    monkeypatch.setattr(importlib.resources, "files", files)
    return folder


def test_shipped_loader_reads_the_intact_copy(fake_package):
    model = load_shipped_neuro_fuzzy_friction()
    np.testing.assert_array_equal(
        model.as_array(), np.load(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"]))


def test_every_bit_flip_of_the_shipped_kernel_is_detected(fake_package):
    kernel = fake_package / SHIPPED_NEURO_FUZZY["kernel"]
    good = kernel.read_bytes()
    for offset in range(len(good)):
        _flip(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"], kernel, offset)
        with pytest.raises(ValueError, match="checksum") as err:
            load_shipped_neuro_fuzzy_friction()
        msg = str(err.value)
        assert SHIPPED_NEURO_FUZZY["kernel"] in msg and "does not match" in msg
        assert "train/friction.py" in msg  # how to regenerate it


@pytest.mark.parametrize("keep", [0, 10, 128, 591])
def test_truncated_shipped_kernel(fake_package, keep):
    kernel = fake_package / SHIPPED_NEURO_FUZZY["kernel"]
    _truncate(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"], kernel, keep)
    with pytest.raises(ValueError, match=r"checksum .*does not match.*train/friction\.py"):
        load_shipped_neuro_fuzzy_friction()


def test_shipped_record_without_checksum_or_unreadable(fake_package):
    record = fake_package / SHIPPED_NEURO_FUZZY["record"]
    data = json.loads(record.read_text())
    del data["kernel_sha256"]
    record.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"arm_neuro_fuzzy\.json.*kernel_sha256.*train/friction"):
        load_shipped_neuro_fuzzy_friction()
    _truncate(SHIPPED / SHIPPED_NEURO_FUZZY["record"], record, 100)
    with pytest.raises(ValueError, match=r"arm_neuro_fuzzy\.json"):
        load_shipped_neuro_fuzzy_friction()


def test_missing_shipped_kernel(fake_package):
    (fake_package / SHIPPED_NEURO_FUZZY["kernel"]).unlink()
    with pytest.raises(FileNotFoundError, match=r"arm_neuro_fuzzy_kernel\.npy.*train/friction"):
        load_shipped_neuro_fuzzy_friction()


# ------------------------------------------------------------------ a trained kernel file
def test_kernel_file_with_its_record_is_verified(tmp_path):
    folder = _copy_shipped(tmp_path / "run")
    kernel = folder / SHIPPED_NEURO_FUZZY["kernel"]
    model = load_neuro_fuzzy_friction(kernel, 0.05)
    assert model.tanh_velocity == 0.05
    np.testing.assert_array_equal(model.centres, load_shipped_neuro_fuzzy_friction().centres)
    # a flipped byte in a rule value: found through the record next to the file
    _flip(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"], kernel, len(kernel.read_bytes()) - 3)
    with pytest.raises(ValueError, match=r"arm_neuro_fuzzy_kernel\.npy.*checksum.*does not "
                                         r"match.*train/friction\.py"):
        load_neuro_fuzzy_friction(kernel)
    # without a record the flip is invisible, unless the caller gives the checksum
    (folder / SHIPPED_NEURO_FUZZY["record"]).unlink()
    changed = load_neuro_fuzzy_friction(kernel)
    assert not np.array_equal(changed.as_array(), load_shipped_neuro_fuzzy_friction().as_array())
    with pytest.raises(ValueError, match="checksum"):
        load_neuro_fuzzy_friction(kernel, sha256=_sha256(SHIPPED / SHIPPED_NEURO_FUZZY["kernel"]))


@pytest.mark.parametrize("case", ["truncated", "text", "npz", "wrong_array", "pickle"])
def test_unreadable_kernel_files(tmp_path, case):
    path = tmp_path / "nf_kernel.npy"
    src = SHIPPED / SHIPPED_NEURO_FUZZY["kernel"]
    if case == "truncated":
        _truncate(src, path, 300)
    elif case == "text":
        path.write_text("not an array")
    elif case == "npz":
        with open(path, "wb") as fh:
            np.savez(fh, a=np.zeros(3))
    elif case == "wrong_array":
        np.save(path, np.zeros((2, 3)))
    else:
        np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match=r"nf_kernel\.npy.*train/friction\.py"):
        load_neuro_fuzzy_friction(path)
    with pytest.raises(FileNotFoundError, match="train/friction.py"):
        load_neuro_fuzzy_friction(tmp_path / "missing_kernel.npy")


def test_every_bit_flip_of_an_unchecked_kernel_is_an_error_or_a_model(tmp_path):
    """Without a checksum a flip may change a value silently (hence the checksum), but
    it never gives anything other than a ValueError or a valid model."""
    from nmpc_gym.models.friction import TakagiSugenoFriction

    src = SHIPPED / SHIPPED_NEURO_FUZZY["kernel"]
    path = tmp_path / "k.npy"
    errors = 0
    for offset in range(len(src.read_bytes())):
        _flip(src, path, offset, 0x80)
        try:
            model = load_neuro_fuzzy_friction(path)
        except ValueError as exc:
            assert "k.npy" in str(exc)
            errors += 1
        else:
            assert isinstance(model, TakagiSugenoFriction)
    assert errors > 0


# ------------------------------------------------------------------ the .pt state dict
@pytest.fixture
def torch():
    """torch (the rl extra), or skip."""
    return pytest.importorskip("torch")


def test_state_dict_file_loads_and_is_verified(tmp_path, torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    folder = _copy_shipped(tmp_path / "run")
    pt = folder / SHIPPED_NEURO_FUZZY["state_dict"]
    model = NeuroFuzzyFriction.load(pt)
    np.testing.assert_array_equal(model.export().as_array(),
                                  load_shipped_neuro_fuzzy_friction().as_array())
    # every flip is caught by the checksum of the record next to it
    size = len(pt.read_bytes())
    for offset in range(0, size, 7):
        _flip(SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"], pt, offset)
        with pytest.raises(ValueError, match=r"arm_neuro_fuzzy\.pt.*checksum.*train/friction"):
            NeuroFuzzyFriction.load(pt)


@pytest.mark.parametrize("keep", [0, 100, 1500, 2800])
def test_truncated_state_dict_file(tmp_path, keep, torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    pt = _truncate(SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"], tmp_path / "nf.pt", keep)
    with pytest.raises(ValueError, match=r"nf\.pt is not a readable torch state_dict file "
                                         r"\(truncated or corrupted.*train/friction\.py"):
        NeuroFuzzyFriction.load(pt)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol:UserWarning")
def test_unchecked_state_dict_flips_give_value_errors_or_models(tmp_path, torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    src = SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"]
    pt = tmp_path / "nf.pt"
    for offset in range(0, len(src.read_bytes()), 5):
        _flip(src, pt, offset, 0x80)
        try:
            model = NeuroFuzzyFriction.load(pt)
        except ValueError as exc:
            assert "nf.pt" in str(exc) and "train/friction.py" in str(exc)
        else:
            assert isinstance(model, NeuroFuzzyFriction)


def test_state_dict_files_with_wrong_content(tmp_path, torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    good = torch.load(SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"], weights_only=True)
    cases = {
        "text": None,
        "keys": {"centres": good["centres"]},
        "extra": dict(good, bias=torch.zeros(2)),
        "shape": dict(good, consequents=torch.zeros(2, 4, 2, dtype=torch.float64)),
        "widths": dict(good, log_widths=torch.zeros(2, 3, dtype=torch.float64)),
        "scalar": dict(good, tanh_velocity=torch.zeros(2, dtype=torch.float64)),
        "ints": dict(good, centres=torch.zeros(2, 4, dtype=torch.int64)),
        "float": dict(good, tanh_velocity=0.01),
        "nan": dict(good, centres=torch.full((2, 4), float("nan"), dtype=torch.float64)),
        "list": [1, 2, 3],
    }
    for name, state in cases.items():
        path = tmp_path / f"{name}.pt"
        if state is None:
            path.write_text("not a torch file")
        else:
            torch.save(state, path)
        with pytest.raises(ValueError, match=rf"{name}\.pt.*train/friction\.py"):
            NeuroFuzzyFriction.load(path)
    # arbitrary pickled objects are not loaded (weights_only)
    torch.save({"obj": Path("x")}, tmp_path / "obj.pt")
    with pytest.raises(ValueError, match=r"obj\.pt is not a readable"):
        NeuroFuzzyFriction.load(tmp_path / "obj.pt")
    with pytest.raises(FileNotFoundError, match="train/friction.py"):
        NeuroFuzzyFriction.load(tmp_path / "missing.pt")


def test_from_state_dict_wrong_shapes_are_value_errors(torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

    good = torch.load(SHIPPED / SHIPPED_NEURO_FUZZY["state_dict"], weights_only=True)
    with pytest.raises(ValueError, match="'consequents' must have shape"):
        NeuroFuzzyFriction.from_state_dict(
            dict(good, consequents=torch.zeros(2, 4, 2, dtype=torch.float64)))
    with pytest.raises(ValueError, match="'log_widths' must have shape"):
        NeuroFuzzyFriction.from_state_dict(dict(good, log_widths=torch.zeros(3, 4)))
    with pytest.raises(ValueError, match="'centres' must have shape"):
        NeuroFuzzyFriction.from_state_dict(dict(good, centres=torch.zeros(8)))
    with pytest.raises(ValueError, match="floating-point tensor"):
        NeuroFuzzyFriction.from_state_dict(dict(good, centres="abc"))


# ------------------------------------------------------------------ identification data
def _small_data() -> FrictionData:
    """Synthetic plateau samples: 2 joints x 4 plateaus x 12 samples."""
    from nmpc_gym.plants.arm.model import default_arm_friction

    rng = np.random.default_rng(0)
    fr = default_arm_friction()
    levels = (0.1, -0.1, 1.0, -1.0)
    cols = {k: [] for k in ("velocity", "torque", "joint", "plateau", "true_velocity",
                            "true_friction")}
    p_vel, p_joint = [], []
    for j in range(2):
        for level in levels:
            v = level + 1e-3 * rng.standard_normal(12)
            V = np.zeros((12, 2))
            V[:, j] = v
            h = np.array([fr.torque(x)[j] for x in V])
            cols["velocity"].append(v)
            cols["torque"].append(h + 0.01 * rng.standard_normal(12))
            cols["joint"].append(np.full(12, j))
            cols["plateau"].append(np.full(12, len(p_vel)))
            cols["true_velocity"].append(v)
            cols["true_friction"].append(h)
            p_vel.append(level)
            p_joint.append(j)
    return FrictionData(**{k: np.concatenate(v) for k, v in cols.items()},
                        plateau_velocity=np.array(p_vel), plateau_joint=np.array(p_joint),
                        metadata={"n_joints": 2, "note": "synthetic"})


@pytest.fixture(scope="module")
def friction_file(tmp_path_factory) -> Path:
    return _small_data().save(tmp_path_factory.mktemp("data") / "friction.npz")


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.9, 0.99])
def test_truncated_friction_data(friction_file, tmp_path, fraction):
    size = len(friction_file.read_bytes())
    bad = _truncate(friction_file, tmp_path / "cut.npz", int(fraction * size))
    with pytest.raises(ValueError, match=r"cut\.npz .*(not a readable|damaged).*"
                                         r"train/friction\.py"):
        FrictionData.load(bad)


def test_friction_data_with_other_content(friction_file, tmp_path):
    cases = {"text.npz": b"not a zip file", "empty.npz": b"",
             "npy.npz": None, "pickle.npz": None}
    for name, raw in cases.items():
        path = tmp_path / name
        if name == "npy.npz":
            with open(path, "wb") as fh:
                np.save(fh, np.zeros(3))
        elif name == "pickle.npz":
            with open(path, "wb") as fh:
                np.save(fh, np.array([{"a": 1}], dtype=object), allow_pickle=True)
        else:
            path.write_bytes(raw)
        with pytest.raises(ValueError, match=rf"{name}.*train/friction\.py"):
            FrictionData.load(path)
    with pytest.raises(ValueError, match=r"missing\.npz"):
        FrictionData.load(tmp_path / "missing.npz")


def test_every_bit_flip_of_friction_data_is_an_error_or_the_same_data(friction_file,
                                                                      tmp_path):
    """A flip in the zip metadata that nobody reads (a timestamp) may load the same data;
    anything else is a ValueError naming the file (a flipped value byte fails the zip
    CRC check)."""
    good = FrictionData.load(friction_file)
    bad = tmp_path / "flip.npz"
    size = len(friction_file.read_bytes())
    errors = 0
    for offset in range(0, size, 5):
        _flip(friction_file, bad, offset, 0x10)
        try:
            back = FrictionData.load(bad)
        except ValueError as exc:
            assert "flip.npz" in str(exc)
            errors += 1
            continue
        for name in ("velocity", "torque", "joint", "plateau", "plateau_velocity"):
            np.testing.assert_array_equal(getattr(back, name), getattr(good, name))
    assert errors > size // 10


def test_training_script_writes_checksums_the_loaders_verify(friction_file, tmp_path,
                                                            torch):
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction
    from nmpc_gym.training.friction import main

    out = tmp_path / "out"
    record = main(["--data", str(friction_file), "--max-epochs", "1", "--out-dir", str(out),
                   "--name", "nf"])
    assert record["kernel_sha256"] == _sha256(out / "nf_kernel.npy")
    assert record["state_dict_sha256"] == _sha256(out / "nf.pt")
    saved = json.loads((out / "nf.json").read_text())
    assert saved["kernel_sha256"] == record["kernel_sha256"]
    kernel = load_neuro_fuzzy_friction(out / "nf_kernel.npy")
    np.testing.assert_array_equal(NeuroFuzzyFriction.load(out / "nf.pt").export().as_array(),
                                  kernel.as_array())
    _flip(out / "nf_kernel.npy", out / "nf_kernel.npy", 200)
    with pytest.raises(ValueError, match="checksum"):
        load_neuro_fuzzy_friction(out / "nf_kernel.npy")


# ------------------------------------------------------------------ trained RL agents
ARM = "nmpc_gym/Arm-v0"
NAME = "nmpc_gym-Arm-v0"  # the rl_zoo3 layout's file names: <EnvName>.zip, <EnvName>/...
MODEL = f"{NAME}.zip"
VECNORM = f"{NAME}/vecnormalize.pkl"
TINY_PPO = {"n_timesteps": 128, "policy": "MlpPolicy", "n_envs": 2,
            "normalize": "{'norm_obs': True, 'norm_reward': True}", "n_steps": 64,
            "batch_size": 64, "n_epochs": 1,
            "policy_kwargs": "dict(net_arch=dict(pi=[8], vf=[8]))"}


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A tiny PPO run of the arm (128 steps) in a store of its own (the rl_zoo3 layout)."""
    pytest.importorskip("stable_baselines3")
    import contextlib
    import io

    import yaml

    from nmpc_gym.training.rl import main as train_main

    root = tmp_path_factory.mktemp("zoo")
    hp = root / "ppo.yml"
    hp.write_text(yaml.safe_dump({ARM: TINY_PPO}))
    with contextlib.redirect_stdout(io.StringIO()):
        config = train_main(["--algo", "ppo", "--env", ARM, "--seed", "0", "-f", str(root),
                             "--hyperparams", str(hp), "--eval-episodes", "1",
                             "--n-evaluations", "1", "--no-progress-bar"])
    return Path(config["folder"])


@pytest.fixture
def agent_dir(trained_run, tmp_path) -> Path:
    dst = tmp_path / trained_run.name
    shutil.copytree(trained_run, dst)
    return dst


def _build(path: Path):
    import gymnasium as gym

    from nmpc_gym.evaluation.policies import build_policy, parse_policy_spec

    env = gym.make(ARM)
    try:
        return build_policy(parse_policy_spec(f"ppo:{path}"), env, ARM)
    finally:
        env.close()


def test_intact_agent_copy_loads(agent_dir):
    agent, _ = _build(agent_dir)
    assert agent.vecnormalize is not None


@pytest.mark.parametrize("keep", [0, 22, 1000, 10_000, -30])
def test_truncated_agent_zip(trained_run, agent_dir, keep):
    src = trained_run / MODEL
    size = len(src.read_bytes())
    _truncate(src, agent_dir / MODEL, keep % size if keep < 0 else keep)
    with pytest.raises(ValueError, match=r"Arm-v0\.zip .*(truncated or corrupted|corrupted).*"
                                         r"nmpc-gym train --algo ppo --env "
                                         r"nmpc_gym/Arm-v0"):
        _build(agent_dir)


def test_bit_flipped_agent_zip(trained_run, agent_dir):
    src = trained_run / MODEL
    size = len(src.read_bytes())
    for offset in (size // 3, size // 2, 2 * size // 3):
        _flip(src, agent_dir / MODEL, offset, 0xFF)
        with pytest.raises(ValueError, match=r"Arm-v0\.zip.*nmpc-gym train"):
            _build(agent_dir)


@pytest.mark.parametrize("case", ["truncated", "empty", "text", "missing", "other"])
def test_damaged_or_missing_vecnormalize(trained_run, agent_dir, case):
    import pickle

    vn = agent_dir / VECNORM
    if case == "truncated":
        _truncate(trained_run / VECNORM, vn, 1000)
    elif case == "empty":
        vn.write_bytes(b"")
    elif case == "text":
        vn.write_text("not a pickle")
    elif case == "other":
        vn.write_bytes(pickle.dumps({"mean": 1.0}))
    else:
        vn.unlink()
    with pytest.raises(ValueError, match=r"vecnormalize\.pkl.*nmpc-gym train --algo ppo"):
        _build(agent_dir)


def test_damaged_agent_config(trained_run, agent_dir):
    _truncate(trained_run / "config.json", agent_dir / "config.json", 100)
    with pytest.raises(ValueError, match=r"config\.json is not readable JSON.*nmpc-gym train"):
        _build(agent_dir)


def test_damaged_agent_through_the_evaluate_cli(trained_run, agent_dir, tmp_path):
    from nmpc_gym.evaluation.run import main

    size = len((trained_run / MODEL).read_bytes())
    _truncate(trained_run / MODEL, agent_dir / MODEL, size // 2)
    with pytest.raises(SystemExit) as err:
        main(["--policy", f"ppo:{agent_dir}", "--env", ARM, "--episodes", "1",
              "--workers", "1", "--out", str(tmp_path / "r.jsonl"), "--no-progress"])
    msg = str(err.value.code)
    assert msg.startswith("error:") and MODEL in msg and "nmpc-gym train" in msg

"""Friction identification experiments, their data files and the training script."""

import json

import numpy as np
import pytest

from nmpc_gym.identification import (
    FORMAT_VERSION,
    ExperimentSettings,
    FrictionData,
    measure_friction,
    run_experiment,
)
from nmpc_gym.plants.arm.model import ArmModel

SMALL = ExperimentSettings(velocities=(0.1, 1.0))


@pytest.fixture(scope="module")
def data() -> FrictionData:
    return run_experiment(SMALL, seed=3)


def test_plateaus_measure_the_true_friction(data):
    """Plateau means of the measured torque and velocity against the simulation truth
    (recorded for verification) and the commanded velocity."""
    assert len(data.plateau_velocity) == 8  # 2 joints x 2 levels x 2 directions
    for p, v_cmd in enumerate(data.plateau_velocity):
        sel = data.plateau == p
        assert sel.sum() > 20
        assert abs(data.velocity[sel].mean() - v_cmd) < 0.01 * abs(v_cmd) + 2e-3
        assert abs(data.torque[sel].mean() - data.true_friction[sel].mean()) < 0.08
        assert np.sign(data.torque[sel].mean()) == np.sign(v_cmd)


def test_metadata(data):
    meta = data.metadata
    assert meta["format_version"] == FORMAT_VERSION
    assert meta["env_id"] == "nmpc_gym/Arm-v0"
    assert meta["seed"] == 3 and meta["episode_seeds"] == list(range(3, 11))
    assert meta["settings"]["velocities"] == [0.1, 1.0]
    assert "package_version" in meta
    assert ExperimentSettings.from_dict(meta["settings"]) == SMALL


def test_measure_friction_recovers_a_known_torque():
    """Torque balance on a synthetic constant-velocity motion of joint 1 (gravity varies
    along it) with a constant friction torque and the zero-order-hold torque."""
    model, dt, c = ArmModel(), 0.025, np.array([2.5, -1.0])
    t = np.arange(161) * dt
    q = np.stack([-0.6 + 1.5 * t, np.full_like(t, 0.9)], axis=1)
    dq = np.tile([1.5, 0.0], (161, 1))
    # torque held on [t_k, t_k+1): the average of the required torque over the interval
    sub = np.linspace(0, 1, 41)
    tau = np.array([
        np.mean([model.inverse_dynamics(q[k] + s * dt * dq[k], dq[k], np.zeros(2))
                 for s in sub], axis=0) + c
        for k in range(160)
    ])
    h, v = measure_friction(model, q, tau, dt, 15, 2, 61)
    inner = slice(40, 120)
    np.testing.assert_allclose(h[inner], np.tile(c, (80, 1)), atol=0.02)
    np.testing.assert_allclose(v[inner], dq[:160][inner], atol=1e-9)


def test_save_load_round_trip(data, tmp_path):
    path = data.save(tmp_path / "friction.npz")
    back = FrictionData.load(path)
    for name in ("velocity", "torque", "joint", "plateau", "true_velocity", "true_friction",
                 "plateau_velocity", "plateau_joint"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.metadata == data.metadata
    train, val = back.split(0.25, seed=1)
    assert train.n_samples + val.n_samples == data.n_samples
    assert set(np.unique(val.plateau)) == set(range(8))


def _rewrite(src, dst, **changes):
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(dst, **arrays)
    return dst


def test_load_rejects_mismatched_files(data, tmp_path):
    good = data.save(tmp_path / "good.npz")
    meta = dict(data.metadata, format_version=FORMAT_VERSION + 1)
    bad = _rewrite(good, tmp_path / "v.npz", metadata=np.array(json.dumps(meta)))
    with pytest.raises(ValueError, match="format version"):
        FrictionData.load(bad)
    bad = _rewrite(good, tmp_path / "m.npz", torque=None)
    with pytest.raises(ValueError, match="missing"):
        FrictionData.load(bad)
    bad = _rewrite(good, tmp_path / "s.npz", torque=data.torque[:-1])
    with pytest.raises(ValueError, match="inconsistent"):
        FrictionData.load(bad)
    bad = _rewrite(good, tmp_path / "n.npz", torque=np.full(data.n_samples, np.nan))
    with pytest.raises(ValueError, match="finite"):
        FrictionData.load(bad)
    (tmp_path / "x.npz").write_text("not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        FrictionData.load(tmp_path / "x.npz")


def test_data_and_settings_validation(data):
    kw = {k: getattr(data, k) for k in ("velocity", "torque", "joint", "plateau",
                                        "true_velocity", "true_friction",
                                        "plateau_velocity", "plateau_joint")}
    with pytest.raises(ValueError, match="at least one sample"):
        FrictionData(**{k: (v[:0] if k not in ("plateau_velocity", "plateau_joint") else v)
                        for k, v in kw.items()})
    with pytest.raises(ValueError, match="1-D"):
        FrictionData(**dict(kw, torque=np.zeros((data.n_samples, 2))))
    with pytest.raises(ValueError, match="must be odd"):
        ExperimentSettings(window=14)
    with pytest.raises(ValueError, match="levels > 0"):
        ExperimentSettings(velocities=(0.1, -1.0))
    with pytest.raises(ValueError, match="must not set"):
        run_experiment(SMALL, env_kwargs={"friction": False})


def test_training_script_writes_model_and_record(data, tmp_path):
    import torch

    from nmpc_gym.models.friction import TakagiSugenoFriction
    from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction
    from nmpc_gym.training.friction import main

    path = data.save(tmp_path / "d.npz")
    out = tmp_path / "out"
    record = main(["--data", str(path), "--seed", "1", "--max-epochs", "2",
                   "--out-dir", str(out), "--name", "nf"])
    saved = json.loads((out / "nf.json").read_text())
    assert saved["seed"] == 1 and saved["validation_rmse"] == record["validation_rmse"]
    assert saved["command"].startswith("python train/friction.py --data")
    model = NeuroFuzzyFriction.from_state_dict(torch.load(out / "nf.pt"))
    kernel = TakagiSugenoFriction.from_array(np.load(out / "nf_kernel.npy"))
    np.testing.assert_array_equal(model.export().as_array(), kernel.as_array())
    # the trained model is close to the truth on the plateaus it was trained on
    v, h_true = data.joint_data(0, truth=True)
    V = np.zeros((v.size, 2))
    V[:, 0] = v
    err = kernel.evaluate(V)[0][:, 0] - h_true
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.abs(h_true).max()


def test_friction_setting_vocabulary_and_round_trip():
    """``DEFAULT`` is the env's documented friction, ``None`` no friction, a model that
    model; each survives the JSON round trip, and a record written with ``null`` (before
    the vocabulary) reads as the default."""
    from nmpc_gym.plants.arm.model import default_arm_friction
    from nmpc_gym.plants.spec import DEFAULT

    assert ExperimentSettings().friction is DEFAULT
    for fr in (DEFAULT, None, default_arm_friction().scaled(0.5)):
        s = ExperimentSettings(velocities=(0.1,), friction=fr)
        d = json.loads(json.dumps(s.to_dict()))
        assert ExperimentSettings.from_dict(d) == s
    legacy = dict(ExperimentSettings().to_dict(), friction=None)
    assert ExperimentSettings.from_dict(legacy).friction is DEFAULT
    with pytest.raises(TypeError, match="friction must be DEFAULT"):
        ExperimentSettings(friction=True)
    with pytest.raises(ValueError, match="friction must be"):
        ExperimentSettings.from_dict(dict(ExperimentSettings().to_dict(), friction="linear"))


def test_experiment_without_friction_measures_none():
    """The null experiment (``friction=None``): no friction acts, and the measured torque
    balance finds none (within the measurement noise of the plateaus)."""
    s = ExperimentSettings(velocities=(0.5,), joints=(0,), friction=None)
    data = run_experiment(s, seed=0)
    np.testing.assert_array_equal(data.true_friction, 0.0)
    for p in range(len(data.plateau_velocity)):
        sel = data.plateau == p
        assert abs(data.torque[sel].mean()) < 0.08

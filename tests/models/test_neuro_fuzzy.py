"""The neuro-fuzzy friction model, its export to the compiled kernels and the shipped model."""

import json
from importlib import resources

import numpy as np
import pytest
import torch

from nmpc_gym.models.friction import (
    LinearFrictionParams,
    TakagiSugenoFriction,
    friction_arrays,
    friction_torque,
    friction_torque_and_derivative,
    linear_joint_friction,
    ts_joint_friction,
)
from nmpc_gym.models.friction_files import load_shipped_neuro_fuzzy_friction
from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction, TrainingSettings, train_neuro_fuzzy
from nmpc_gym.plants.arm.model import default_arm_friction
from tests.helpers import takagi_sugeno_torque


def random_model(seed=0, n_joints=2, n_rules=5, eps=0.03) -> NeuroFuzzyFriction:
    rng = np.random.default_rng(seed)
    c = np.sort(rng.uniform(-2, 2, size=(n_joints, n_rules)), axis=1)
    w = rng.uniform(0.05, 1.0, size=(n_joints, n_rules))
    th = rng.normal(size=(n_joints, n_rules, 3))
    return NeuroFuzzyFriction(c, w, th, tanh_velocity=eps)


def eq17_data(n=400, seed=0, noise=0.0):
    """Synthetic per-joint samples of the arm's default friction."""
    rng = np.random.default_rng(seed)
    fk, fp = friction_arrays(default_arm_friction())
    vs, hs = [], []
    for j in range(2):
        v = rng.choice([-1, 1], n) * np.exp(rng.uniform(np.log(0.02), np.log(3.0), n))
        V = np.zeros((n, 2))
        V[:, j] = v
        h = np.array([friction_torque(x, fk, fp)[j] for x in V]) + noise * rng.normal(size=n)
        vs.append(v)
        hs.append(h)
    return vs, hs


VELOCITIES = np.concatenate([np.linspace(-3, 3, 121), [-40.0, -1e-9, 0.0, 1e-9, 55.0]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exported_kernel_equals_torch_value_and_autograd(seed):
    model = random_model(seed)
    V = np.stack([VELOCITIES, -0.7 * VELOCITIES], axis=1)
    h_t, dh_t = model.torque_and_derivative(V)
    exported = model.export()
    h_k, dh_k = exported.evaluate(V)
    np.testing.assert_allclose(h_k, h_t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dh_k, dh_t, rtol=0, atol=1e-9 * max(1.0, np.abs(dh_t).max()))
    # the model's kernel on a row reads the same model
    fk, fp = friction_arrays(exported)
    assert fk is ts_joint_friction and exported.kernel is ts_joint_friction
    for v in (-1.3, 0.0, 0.02, 2.5):
        h, dh = fk(v, fp, 1)
        ht, dht = model.torque_and_derivative(np.array([[0.0, v]]))
        assert abs(h - ht[0, 1]) < 1e-9 and abs(dh - dht[0, 1]) < 1e-9


def test_kernel_is_chosen_by_the_model_type_not_by_the_array():
    """The compiled consumers take the model's kernel next to its array: the Takagi-Sugeno
    kernel evaluates the rules (equal to the numpy formula of the model), and the linear
    kernel refuses a Takagi-Sugeno row (NaN) instead of reading it as a linear one."""
    ts = random_model(3).export()
    fk, fp = friction_arrays(ts)
    lin = default_arm_friction()
    for v in np.linspace(-2, 2, 37):
        x = np.array([v, 0.4 * v])
        h, dh = friction_torque_and_derivative(x, fk, fp)
        np.testing.assert_allclose(h, takagi_sugeno_torque(ts, x), rtol=1e-12, atol=1e-12)
        assert np.array_equal(h, ts.evaluate(x)[0]) and np.array_equal(dh, ts.evaluate(x)[1])
        h_bad, dh_bad = friction_torque_and_derivative(x, linear_joint_friction, fp)
        assert np.all(np.isnan(h_bad)) and np.all(np.isnan(dh_bad))
        np.testing.assert_array_equal(
            friction_torque(x, *friction_arrays(lin)), lin.torque(x)
        )


def test_kernel_derivative_matches_finite_differences():
    ts = random_model(4).export()
    fk, fp = friction_arrays(ts)
    for v in (-1.1, -0.05, 0.01, 0.3, 2.0):
        x = np.array([v, -v])
        _, dh = friction_torque_and_derivative(x, fk, fp)
        step = 1e-6
        fd = (friction_torque(x + step, fk, fp) - friction_torque(x - step, fk, fp)) / (2 * step)
        np.testing.assert_allclose(dh, fd, rtol=1e-6, atol=1e-6)


def test_export_round_trips_through_the_kernel_array():
    ts = random_model(5).export()
    back = TakagiSugenoFriction.from_array(ts.as_array())
    np.testing.assert_array_equal(back.as_array(), ts.as_array())
    module = NeuroFuzzyFriction.from_exported(back)
    np.testing.assert_array_equal(module.export().as_array(), ts.as_array())
    assert ts.n_joints == 2 and ts.n_rules == 5


def test_takagi_sugeno_validation():
    c = np.zeros((2, 3))
    with pytest.raises(ValueError, match="widths must be > 0"):
        TakagiSugenoFriction(c, np.zeros((2, 3)), np.zeros((2, 3, 3)), 0.01)
    with pytest.raises(ValueError, match="consequents must have shape"):
        TakagiSugenoFriction(c, np.ones((2, 3)), np.zeros((2, 3, 2)), 0.01)
    with pytest.raises(ValueError, match="finite"):
        TakagiSugenoFriction(c + np.nan, np.ones((2, 3)), np.zeros((2, 3, 3)), 0.01)
    with pytest.raises(ValueError, match="tanh_velocity"):
        TakagiSugenoFriction(c, np.ones((2, 3)), np.zeros((2, 3, 3)), 0.0)
    with pytest.raises(ValueError, match="marker"):
        TakagiSugenoFriction.from_array(np.ones((2, 14)))
    with pytest.raises(ValueError, match="columns"):
        TakagiSugenoFriction.from_array(random_model().export().as_array()[:, :-5])
    with pytest.raises(ValueError, match="last dimension"):
        random_model().export().evaluate(np.zeros(3))


def test_module_input_checks():
    model = random_model()
    with pytest.raises(ValueError, match="shape"):
        model(torch.zeros(4, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="finite"):
        model(torch.full((2, 2), float("nan"), dtype=torch.float64))
    with pytest.raises(TypeError, match="float64"):
        model(torch.zeros(2, 2, dtype=torch.float32))
    with pytest.raises(TypeError, match="torch.Tensor"):
        model(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="widths"):
        NeuroFuzzyFriction(np.zeros((2, 3)), -np.ones((2, 3)))


def test_from_data_input_checks():
    vs, hs = eq17_data(50)
    with pytest.raises(ValueError, match="even"):
        NeuroFuzzyFriction.from_data(vs, hs, n_rules=3)
    with pytest.raises(ValueError, match="no samples"):
        NeuroFuzzyFriction.from_data([np.array([]), vs[1]], [np.array([]), hs[1]])
    with pytest.raises(ValueError, match="finite"):
        NeuroFuzzyFriction.from_data([vs[0], vs[1]], [hs[0] * np.nan, hs[1]])
    with pytest.raises(ValueError, match="equal length"):
        NeuroFuzzyFriction.from_data(vs, [hs[0][:-1], hs[1]])
    with pytest.raises(ValueError, match="empty"):
        NeuroFuzzyFriction.from_data([], [])
    with pytest.raises(TypeError, match="one 1-D array per joint"):
        NeuroFuzzyFriction.from_data(np.zeros((2, 5)), np.zeros((2, 5)))


def test_initialisation_is_symmetric_and_least_squares_fits():
    vs, hs = eq17_data(400)
    model = NeuroFuzzyFriction.from_data(vs, hs, n_rules=6)
    c = model.centres.detach().numpy()
    np.testing.assert_allclose(c, -c[:, ::-1])
    assert np.all(np.diff(c, axis=1) > 0)
    # the least-squares consequents already fit noise-free eq. (17) data closely
    V = torch.zeros((400, 2), dtype=torch.float64)
    V[:, 0] = torch.as_tensor(vs[0])
    err = model(V).detach().numpy()[:, 0] - hs[0]
    assert np.sqrt(np.mean(err**2)) < 0.05 * np.abs(hs[0]).max()


def test_short_training_reduces_the_loss():
    vs, hs = eq17_data(300, seed=1, noise=0.02)
    vv, vh = eq17_data(100, seed=2, noise=0.02)
    model = NeuroFuzzyFriction.from_data(vs, hs, n_rules=4)
    with torch.no_grad():  # start away from the least-squares consequents
        model.consequents.mul_(0.5)
    res = train_neuro_fuzzy(model, (vs, hs), (vv, vh),
                            TrainingSettings(max_epochs=5, steps_per_epoch=10))
    assert res.train_loss[res.best_epoch - 1] < 0.2 * res.initial_train_loss
    assert res.best_validation_rmse < 0.1
    with pytest.raises(ValueError, match="joints"):
        train_neuro_fuzzy(model, ([vs[0]], [hs[0]]), (vv, vh))
    with pytest.raises(ValueError, match="optimizer"):
        TrainingSettings(optimizer="sgd")


def test_state_dict_round_trip(tmp_path):
    model = random_model(6)
    path = tmp_path / "nf.pt"
    torch.save(model.state_dict(), path)
    loaded = NeuroFuzzyFriction.from_state_dict(torch.load(path))
    V = torch.as_tensor(np.stack([VELOCITIES, VELOCITIES], axis=1))
    assert torch.equal(loaded(V), model(V))
    with pytest.raises(ValueError, match="state_dict"):
        NeuroFuzzyFriction.from_state_dict({"centres": torch.zeros(2, 2)})


def test_shipped_model_matches_its_state_dict_and_record():
    shipped = load_shipped_neuro_fuzzy_friction()
    folder = resources.files("nmpc_gym").joinpath("data", "friction")
    with folder.joinpath("arm_neuro_fuzzy.pt").open("rb") as fh:
        module = NeuroFuzzyFriction.from_state_dict(torch.load(fh))
    np.testing.assert_array_equal(module.export().as_array(), shipped.as_array())
    record = json.loads(folder.joinpath("arm_neuro_fuzzy.json").read_text())
    for key in ("command", "seed", "validation_rmse", "package_version", "training"):
        assert key in record
    assert "train/friction.py" in record["command"]
    # close to the plant's friction away from the switch (the controller's use)
    v = np.array([[x, -0.8 * x] for x in (-2.0, -0.5, -0.1, 0.1, 0.5, 2.0)])
    truth = np.array([default_arm_friction().torque(x) for x in v])
    np.testing.assert_allclose(shipped.evaluate(v)[0], truth, atol=0.15)
    assert load_shipped_neuro_fuzzy_friction(0.05).tanh_velocity == 0.05


def test_controllers_accept_the_exported_model():
    import gymnasium as gym

    import nmpc_gym  # noqa: F401
    from nmpc_gym.agents.augmented import make_augmented_model
    from nmpc_gym.agents.nmpc import NMPCPolicy

    env = gym.make("nmpc_gym/Arm-v0")
    shipped = load_shipped_neuro_fuzzy_friction(0.05)
    policy = NMPCPolicy.for_env(env, friction=shipped)
    assert policy.friction is shipped
    assert policy._fk is ts_joint_friction  # the solver gets the Takagi-Sugeno kernel
    assert policy._fp[0, 6] < 0  # and its array (marker -R)
    ts = random_model(7).export()
    model = make_augmented_model("arm", 0.025, friction=ts)
    z = np.array([0.1, 0.2, 0.3, -0.4])
    z = np.concatenate([z, np.zeros(model.nz - 4)])
    z_next, _ = model.transition(z, np.zeros(2))
    lin = make_augmented_model("arm", 0.025, friction=LinearFrictionParams.zero(2))
    z_free, _ = lin.transition(z, np.zeros(2))
    assert np.all(np.isfinite(z_next)) and not np.allclose(z_next, z_free)
    with pytest.raises(TypeError, match="TakagiSugenoFriction"):
        make_augmented_model("arm", 0.025, friction="bad")
    # no string names for friction models any more: the model is passed
    with pytest.raises(TypeError, match="TakagiSugenoFriction"):
        NMPCPolicy.for_env(env, friction="neuro-fuzzy")
    env.close()

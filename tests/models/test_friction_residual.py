"""The residual friction model: its compiled kernel against the formula and against torch
(the exported network), its derivative against finite differences and autograd, the
fit against a known residual, the JSON record round trip and the checks."""

import numpy as np
import pytest
import torch

from nmpc_gym.agents.learned_friction import model_from_record, model_to_record
from nmpc_gym.models.friction import (
    LinearFrictionParams,
    ResidualFriction,
    TakagiSugenoFriction,
    check_friction_model,
    friction_arrays,
)
from nmpc_gym.models.friction_residual import (
    FrictionResidualNet,
    fit_friction_residual,
    fit_neuro_fuzzy_friction,
)
from nmpc_gym.models.neuro_fuzzy import NeuroFuzzyFriction

BASE = LinearFrictionParams((2.0, 1.0), (1.8, 0.9), (1.5, 0.8), (1.3, 0.7), (1.0, 0.5),
                            (0.8, 0.4), (0.1, 0.1), 2.0, 0.05)
V = np.concatenate([np.linspace(-2.0, 2.0, 41), [-1e-3, 1e-3, 0.0]])
GRID = np.stack([V, -0.7 * V], axis=1)


def _random_net(seed=3, hidden=5):
    net = FrictionResidualNet(2, hidden, velocity_scale=(0.8, 0.5), seed=seed)
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed)
        net.a.copy_(torch.randn(2, hidden, generator=g, dtype=torch.float64))
    return net


def test_shaped_kernel_is_the_formula():
    m = ResidualFriction.shaped(BASE, (2.0, 1.0), (0.25, 0.3), (4.0, 2.0), size=1.5)
    h, _ = m.evaluate(GRID)
    hb, _ = ResidualFriction(BASE).evaluate(GRID)
    t = np.tanh(GRID / BASE.smoothing_velocity)
    extra = 1.5 * (np.array([2.0, 1.0]) * t * np.exp(-np.abs(GRID) / np.array([0.25, 0.3]))
                   + np.array([4.0, 2.0]) * GRID * np.abs(GRID))
    np.testing.assert_allclose(h - hb, extra, rtol=1e-12, atol=1e-12)
    # the base part is the linear model's own kernel
    lin = np.array([BASE.torque(row) for row in GRID])
    np.testing.assert_allclose(hb, lin, rtol=0, atol=0)


def test_size_zero_is_the_base_exactly():
    m = ResidualFriction.shaped(BASE, (2.0, 1.0), (0.25, 0.3), (4.0, 2.0), size=0.0)
    for row in GRID:
        assert np.array_equal(m.torque(row), BASE.torque(row))


@pytest.mark.parametrize("which", ["shaped", "network"])
def test_derivative_against_finite_differences(which):
    if which == "shaped":
        m = ResidualFriction.shaped(BASE, (2.0, 1.0), (0.25, 0.3), (4.0, 2.0))
    else:
        m = _random_net().export(BASE)
    v = GRID[np.abs(GRID[:, 0]) > 1e-2]  # away from the kink of |v| (t(0) = 0 there)
    h, dh = m.evaluate(v)
    e = 1e-6
    fd = (m.evaluate(v + e)[0] - m.evaluate(v - e)[0]) / (2 * e)
    np.testing.assert_allclose(dh, fd, rtol=1e-6, atol=1e-6)


def test_exported_network_matches_torch_and_autograd():
    net = _random_net()
    m = net.export(BASE)
    v = torch.tensor(GRID, dtype=torch.float64, requires_grad=True)
    r = net(v)
    # d r_j / d v_j: the network of joint j sees only v_j
    (grad,) = torch.autograd.grad(r.sum(), v)
    h, dh = m.evaluate(GRID)
    hb, dhb = ResidualFriction(BASE).evaluate(GRID)
    np.testing.assert_allclose(h - hb, r.detach().numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dh - dhb, grad.numpy(), rtol=1e-10, atol=1e-10)


def test_the_residual_vanishes_at_rest():
    m = _random_net().export(BASE)
    base = ResidualFriction(BASE)
    assert np.allclose(m.torque(np.zeros(2)), base.torque(np.zeros(2)), atol=1e-12)


def test_round_trip_through_the_record_and_back_to_torch():
    m = _random_net().export(BASE)
    back = model_from_record(model_to_record(m))
    np.testing.assert_array_equal(back.as_array(), m.as_array())
    net = FrictionResidualNet.from_exported(back, velocity_scale=(0.8, 0.5))
    np.testing.assert_allclose(net.export(BASE).as_array(), m.as_array(), rtol=1e-15)
    with pytest.raises(ValueError, match="not a ResidualFriction or TakagiSugenoFriction"):
        model_from_record({"type": "other"})


def test_level_mask_and_scaled_agree():
    m = ResidualFriction.shaped(BASE, (2.0, 1.0), (0.25, 0.3), (4.0, 2.0))
    net = _random_net().export(BASE)
    for model in (m, net):
        k = 1.7
        fp = model.as_array() * (1 + (k - 1) * model.level_mask())
        np.testing.assert_allclose(fp, model.scaled(k).as_array(), rtol=1e-15)
        np.testing.assert_allclose(model.scaled(k).evaluate(GRID)[0],
                                   k * model.evaluate(GRID)[0], rtol=1e-12, atol=1e-12)


def test_fit_recovers_a_known_residual_with_episode_offsets():
    rng = np.random.default_rng(0)
    n_ep, n = 6, 400
    Vs = rng.uniform(-1.5, 1.5, size=(n_ep * n, 2))
    truth = ResidualFriction.shaped(BASE, (2.0, 1.0), (0.25, 0.3), (4.0, 2.0))
    R = truth.evaluate(Vs)[0] - ResidualFriction(BASE).evaluate(Vs)[0]
    G = np.repeat(np.arange(n_ep), n)
    T = np.tile(np.arange(n, dtype=float), n_ep)
    offsets = rng.uniform(-3, 3, size=(n_ep, 2))
    drift = rng.uniform(-0.005, 0.005, size=(n_ep, 2))
    noisy = R + offsets[G] + drift[G] * T[:, None] + 0.1 * rng.standard_normal(R.shape)
    fit = fit_friction_residual(Vs, noisy, hidden=8, groups=G, times=T, seed=1)
    m = fit.net.export(BASE)
    grid = np.stack([np.linspace(-1.4, 1.4, 57)] * 2, axis=1)
    err = m.evaluate(grid)[0] - truth.evaluate(grid)[0]
    # r(0) = 0 (friction vanishes at rest) identifies the constant: the episodes' offsets
    # stay in their nuisance terms
    assert np.sqrt((err ** 2).mean(axis=0)).max() < 0.15, err
    assert all(e < 0.2 for e in fit.validation_rmse)


def test_neuro_fuzzy_fit_recovers_a_whole_friction_with_episode_offsets():
    # the other learned form: a Takagi-Sugeno model of the whole friction, fitted to the
    # same kind of samples (offsets and drifts per episode beside it)
    rng = np.random.default_rng(1)
    n_ep, n = 6, 400
    Vs = rng.uniform(-1.5, 1.5, size=(n_ep * n, 2))
    truth = ResidualFriction.shaped(BASE, (1.0, 0.5), (0.25, 0.3), (1.0, 0.5))
    H = truth.evaluate(Vs)[0]
    G = np.repeat(np.arange(n_ep), n)
    T = np.tile(np.arange(n, dtype=float), n_ep)
    offsets = rng.uniform(-3, 3, size=(n_ep, 2))
    drift = rng.uniform(-0.005, 0.005, size=(n_ep, 2))
    noisy = H + offsets[G] + drift[G] * T[:, None] + 0.1 * rng.standard_normal(H.shape)
    fit = fit_neuro_fuzzy_friction(Vs, noisy, rules=4, tanh_velocity=BASE.smoothing_velocity,
                                   groups=G, times=T, seed=1)
    assert isinstance(fit.net, NeuroFuzzyFriction)
    m = fit.net.export()
    grid = np.stack([np.linspace(-1.4, 1.4, 57)] * 2, axis=1)
    err = m.evaluate(grid)[0] - truth.evaluate(grid)[0]
    size = np.sqrt((truth.evaluate(grid)[0] ** 2).mean(axis=0))
    # the nominal linear model's error on this law, for scale
    nominal = ResidualFriction(BASE).evaluate(grid)[0] - truth.evaluate(grid)[0]
    rms = np.sqrt((err ** 2).mean(axis=0))
    assert np.all(rms < 0.2) and np.all(rms < 0.08 * size), (rms, size)
    assert np.all(rms < 0.4 * np.sqrt((nominal ** 2).mean(axis=0))), nominal
    # held at rest: h(0) = 0 exactly in the returned rules, the torch module and the export
    np.testing.assert_allclose(m.evaluate(np.zeros((1, 2)))[0], 0.0, atol=1e-12)
    with torch.no_grad():
        np.testing.assert_allclose(fit.net(torch.zeros(1, 2, dtype=torch.float64)).numpy(),
                                   0.0, atol=1e-12)
    # the record round trip keeps the model exactly
    back = model_from_record(model_to_record(m))
    assert isinstance(back, TakagiSugenoFriction)
    np.testing.assert_array_equal(back.as_array(), m.as_array())
    with pytest.raises(ValueError, match="damaged TakagiSugenoFriction"):
        model_from_record({"type": "TakagiSugenoFriction", "centres": [[0.0]]})
    # a warm start continues from the given model
    again = fit_neuro_fuzzy_friction(Vs, noisy, init=fit.net, groups=G, times=T,
                                     iterations=5)
    assert again.net is fit.net
    with pytest.raises(TypeError, match="NeuroFuzzyFriction of 2 joints"):
        fit_neuro_fuzzy_friction(Vs, noisy, init=_random_net())


def test_neuro_fuzzy_prior_holds_the_model_where_the_data_say_nothing():
    # one-sided data (a drive that only moves forward): without a prior the rules of the
    # other side are free; with the nominal model as prior the fit stays near it there
    # (and friction opposes the motion), while the data region is still fitted
    rng = np.random.default_rng(2)
    n_ep, n = 4, 300
    Vs = rng.uniform(0.2, 0.8, size=(n_ep * n, 2))
    truth = ResidualFriction.shaped(BASE, (1.0, 0.5), (0.25, 0.3), (1.0, 0.5))
    H = truth.evaluate(Vs)[0] + 0.05 * rng.standard_normal(Vs.shape)
    G = np.repeat(np.arange(n_ep), n)
    T = np.tile(np.arange(n, dtype=float), n_ep)
    nominal = ResidualFriction(BASE)
    fit = fit_neuro_fuzzy_friction(Vs, H, rules=6, tanh_velocity=BASE.smoothing_velocity,
                                   groups=G, times=T, prior=nominal)
    m = fit.net.export()
    inside = np.stack([np.linspace(0.25, 0.75, 21)] * 2, axis=1)
    err_in = m.evaluate(inside)[0] - truth.evaluate(inside)[0]
    # on one side of zero a constant level is the episodes' offsets' as much as the
    # model's (not identified by these data): the shape is
    err_in -= err_in.mean(axis=0)
    assert np.sqrt((err_in ** 2).mean(axis=0)).max() < 0.03
    # outside, the model changes from the data's edge as the prior does
    outside = np.stack([np.linspace(-1.5, -0.3, 25)] * 2, axis=1)
    edge = np.quantile(Vs, 0.005, axis=0)[None, :]
    h_out = m.evaluate(outside)[0] - m.evaluate(edge)[0]
    want = nominal.evaluate(outside)[0] - nominal.evaluate(edge)[0]
    assert np.all(m.evaluate(outside)[0] < 0)
    np.testing.assert_allclose(h_out, want, atol=0.15 * np.abs(want).max())


def test_checks():
    with pytest.raises(TypeError, match="LinearFrictionParams"):
        ResidualFriction(object())
    with pytest.raises(ValueError, match="one entry per joint"):
        ResidualFriction(BASE, exp_level=(1.0,))
    with pytest.raises(ValueError, match="exp_velocity"):
        ResidualFriction(BASE, exp_velocity=(0.0, 1.0))
    with pytest.raises(ValueError, match="together"):
        ResidualFriction(BASE, weights=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="shape"):
        ResidualFriction(BASE, weights=np.zeros((3, 3)), offsets=np.zeros((3, 3)),
                         amplitudes=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="hidden"):
        FrictionResidualNet(2, 0)
    with pytest.raises(ValueError, match="shape"):
        fit_friction_residual(np.zeros((20, 2)), np.zeros((20, 3)))
    with pytest.raises(ValueError, match="together"):
        fit_friction_residual(np.zeros((20, 2)), np.zeros((20, 2)), groups=np.zeros(20, int))
    m = ResidualFriction(BASE)
    assert check_friction_model("f", m, 2) is m
    assert friction_arrays(m)[0] is m.kernel
    with pytest.raises(ValueError, match="3 joints"):
        check_friction_model("f", m, 3)


def test_the_network_is_held_at_the_edges_of_its_velocity_range():
    net = _random_net()
    m = net.export(BASE, velocity_range=((-0.5, -0.2), (0.5, 0.3)))
    base = ResidualFriction(BASE)
    v = np.array([[0.9, -0.9], [0.5, -0.2], [1.7, 0.3], [-2.0, -1.0], [-0.5, 0.3]])
    r = m.evaluate(v)[0] - base.evaluate(v)[0]
    edge = np.array([[0.5, -0.2], [0.5, -0.2], [0.5, 0.3], [-0.5, -0.2], [-0.5, 0.3]])
    with torch.no_grad():
        expected = net(torch.tensor(edge)).numpy()
    np.testing.assert_allclose(r, expected, rtol=1e-12, atol=1e-12)
    # outside the range the derivative is the base's
    out = np.array([[0.9, -0.9], [-2.0, 1.0]])
    np.testing.assert_allclose(m.evaluate(out)[1], base.evaluate(out)[1], rtol=1e-12)
    back = model_from_record(model_to_record(m))
    np.testing.assert_array_equal(back.as_array(), m.as_array())
    with pytest.raises(ValueError, match="velocity_low must be < velocity_high"):
        net.export(BASE, velocity_range=((0.5, 0.0), (0.1, 1.0)))

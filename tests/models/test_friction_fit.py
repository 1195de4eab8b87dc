"""Least-squares fit of eq. (17)-(18): recovery, standard errors and input checks."""

import numpy as np
import pytest

from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.models.friction_fit import fit_joint, fit_linear_friction

TRUE = LinearFrictionParams(
    coulomb_pos=(2.0, 1.0), coulomb_neg=(1.8, 0.9), viscous_pos=(1.5, 0.8),
    viscous_neg=(1.3, 0.7), stribeck_pos=(1.0, 0.5), stribeck_neg=(0.8, 0.4),
    stribeck_velocity=(0.1, 0.2),
)


def eq17(v, j):
    """Eq. (17) written out for joint j of TRUE (exact switch)."""
    s = np.exp(-((v / TRUE.stribeck_velocity[j]) ** 2))
    hp = TRUE.coulomb_pos[j] + TRUE.viscous_pos[j] * v + TRUE.stribeck_pos[j] * s
    hn = -TRUE.coulomb_neg[j] + TRUE.viscous_neg[j] * v - TRUE.stribeck_neg[j] * s
    return np.where(v >= 0, hp, hn)


def velocities(n, rng):
    return rng.choice([-1.0, 1.0], n) * np.exp(rng.uniform(np.log(0.01), np.log(2.0), n))


def test_recovers_parameters_from_noise_free_data():
    rng = np.random.default_rng(0)
    vs = [velocities(200, rng) for _ in range(2)]
    hs = [eq17(v, j) for j, v in enumerate(vs)]
    fit = fit_linear_friction(vs, hs, stribeck_velocity=TRUE.stribeck_velocity)
    np.testing.assert_allclose(fit.theta, TRUE.theta(), atol=1e-10)
    assert fit.params.stribeck_velocity == TRUE.stribeck_velocity
    assert np.all(fit.rmse < 1e-10) and not fit.clipped.any()


def test_grid_search_finds_the_stribeck_velocity():
    rng = np.random.default_rng(1)
    vs = [velocities(300, rng) for _ in range(2)]
    hs = [eq17(v, j) for j, v in enumerate(vs)]
    grid = np.geomspace(0.025, 0.8, 16)  # contains 0.1 and 0.2
    fit = fit_linear_friction(vs, hs, grid=grid)
    np.testing.assert_allclose(fit.params.stribeck_velocity, (0.1, 0.2), rtol=1e-12)
    np.testing.assert_allclose(fit.theta, TRUE.theta(), atol=1e-9)


def test_standard_errors_have_nominal_coverage():
    """Over repeated noisy draws the 95 % intervals cover the truth about 95 % of the
    time and the standard errors match the spread of the estimates."""
    rng = np.random.default_rng(2)
    v = velocities(120, rng)  # fixed design
    sigma = 0.1
    truth = TRUE.theta()[0]
    est, se = [], []
    for _ in range(600):
        h = eq17(v, 0) + sigma * rng.normal(size=v.size)
        theta, cov, s, _ = fit_joint(v, h, stribeck_velocity=0.1)
        est.append(theta)
        se.append(np.sqrt(np.diag(cov)))
    est, se = np.array(est), np.array(se)
    cover = np.mean(np.abs(est - truth) <= 1.96 * se, axis=0)
    # binomial(600, 0.95): 3 standard deviations ~ 0.027
    assert np.all(np.abs(cover - 0.95) < 0.03), cover
    np.testing.assert_allclose(se.mean(0), est.std(0), rtol=0.1)
    assert np.all(np.abs(est.mean(0) - truth) < 4 * se.mean(0) / np.sqrt(600))  # unbiased


def test_negative_estimates_are_clipped_and_flagged():
    rng = np.random.default_rng(3)
    v = velocities(200, rng)
    h = np.where(v >= 0, 1.0 + 0.5 * v, -1.0 + 0.5 * v) - 0.2 * np.exp(-((v / 0.1) ** 2))
    fit = fit_linear_friction([v], [h], stribeck_velocity=0.1)
    assert fit.theta[0, 5] < 0 and fit.clipped[0, 5]
    assert fit.params.stribeck_pos == (0.0,)


def test_input_checks():
    rng = np.random.default_rng(4)
    v = velocities(50, rng)
    h = eq17(v, 0)
    with pytest.raises(ValueError, match="empty"):
        fit_linear_friction([], [])
    with pytest.raises(ValueError, match="no samples|more than 6"):
        fit_linear_friction([np.array([])], [np.array([])])
    with pytest.raises(ValueError, match="finite"):
        fit_linear_friction([v], [h * np.nan])
    with pytest.raises(ValueError, match="one entry per sample"):
        fit_linear_friction([v], [h[:-1]])
    with pytest.raises(ValueError, match="one 1-D array per joint"):
        fit_linear_friction(v, h)
    with pytest.raises(ValueError, match="rank deficient"):
        fit_linear_friction([np.abs(v)], [np.abs(h)])
    with pytest.raises(ValueError, match="> 0"):
        fit_linear_friction([v], [h], stribeck_velocity=-0.1)
    with pytest.raises(ValueError, match="2 joints but torques has 1"):
        fit_linear_friction([v, v], [h])

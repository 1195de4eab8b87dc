"""The arm's periodic joint path: the documented two-harmonic formula, its derivatives
against finite differences, periodicity and the random paths' ranges."""

from __future__ import annotations

import numpy as np
import pytest

from nmpc_gym.plants.arm.reference import ArmPath


def _formula(path: ArmPath, t: np.ndarray) -> np.ndarray:
    """q_dj(t) = c_j + a_j sin(w t + phi_j) + b_j sin(2 w t + psi_j), written out per
    joint in numpy, with its first and second derivatives."""
    w = 2.0 * np.pi / path.period
    cols = []
    for order in range(3):
        for j in range(2):
            c, a, b = path.center[j], path.amplitude[j], path.amplitude2[j]
            ph1, ph2 = w * t + path.phase[j], 2.0 * w * t + path.phase2[j]
            if order == 0:
                cols.append(c + a * np.sin(ph1) + b * np.sin(ph2))
            elif order == 1:
                cols.append(a * w * np.cos(ph1) + 2.0 * b * w * np.cos(ph2))
            else:
                cols.append(-a * w**2 * np.sin(ph1) - 4.0 * b * w**2 * np.sin(ph2))
    return np.column_stack(cols)


def _paths():
    rng = np.random.default_rng(4)
    return [ArmPath(), *(ArmPath.random(rng) for _ in range(5)),
            ArmPath(center=(0.1, -0.2), amplitude=(0.3, 0.0), amplitude2=(0.0, 0.4),
                    phase=(1.0, -2.0), phase2=(0.5, 3.0), period=2.5)]


@pytest.mark.parametrize("path", _paths())
def test_rows_are_the_documented_harmonics(path):
    t = np.linspace(-3.0, 11.0, 777)
    np.testing.assert_allclose(path.sample(t), _formula(path, t), rtol=0, atol=1e-13)
    assert path.sample(0.7).shape == (1, 6)
    np.testing.assert_array_equal(path.sample(0.7)[0], path.sample([0.3, 0.7])[1])


def _numpy_rows(path: ArmPath, t: np.ndarray) -> np.ndarray:
    """The first release's vectorised numpy evaluation, operation for operation."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    w = 2.0 * np.pi / path.period
    c, a, b, phase, phase2 = (np.array(v) for v in (path.center, path.amplitude,
                                                     path.amplitude2, path.phase,
                                                     path.phase2))
    ph1 = w * t + phase
    ph2 = 2.0 * w * t + phase2
    s1, s2 = np.sin(ph1), np.sin(ph2)
    q = c + a * s1 + b * s2
    dq = a * w * np.cos(ph1) + 2.0 * b * w * np.cos(ph2)
    ddq = -a * w**2 * s1 - 4.0 * b * w**2 * s2
    return np.concatenate([q, dq, ddq], axis=1)


@pytest.mark.parametrize("path", [*_paths(), ArmPath(period=87.18306951210064),
                                  ArmPath(period=0.3)])
def test_rows_equal_the_numpy_evaluation_bit_for_bit(path):
    """The compiled rows are the numpy formulas' rows exactly (seeded episodes and the
    NMPC's preview keep their values), also for periods where ``w**2 != w * w``."""
    t = np.concatenate([np.linspace(-2.0, 30.0, 1601), [0.0, 1e-9, 1e6]])
    np.testing.assert_array_equal(path.sample(t), _numpy_rows(path, t))


@pytest.mark.parametrize("path", _paths())
def test_velocities_and_accelerations_are_the_derivatives(path):
    t = np.linspace(0.0, 8.0, 41)
    h = 1e-5
    plus, minus, mid = path.sample(t + h), path.sample(t - h), path.sample(t)
    np.testing.assert_allclose((plus[:, :2] - minus[:, :2]) / (2 * h), mid[:, 2:4], atol=1e-8)
    np.testing.assert_allclose((plus[:, 2:4] - minus[:, 2:4]) / (2 * h), mid[:, 4:6], atol=1e-7)


def test_the_path_repeats_with_its_period():
    path = ArmPath(period=3.0)
    t = np.linspace(0.0, 3.0, 50)
    np.testing.assert_allclose(path.sample(t + 3.0), path.sample(t), atol=1e-12)


def test_random_paths_scale_the_default_amplitudes_and_keep_its_centre():
    rng = np.random.default_rng(0)
    base = ArmPath()
    for _ in range(50):
        p = ArmPath.random(rng)
        assert p.center == base.center and p.period == base.period
        scale = np.array(p.amplitude) / np.array(base.amplitude)
        assert np.all((0.7 <= scale) & (scale <= 1.3))
        np.testing.assert_allclose(np.array(p.amplitude2) / np.array(base.amplitude2), scale)
        assert all(-np.pi <= v <= np.pi for v in p.phase + p.phase2)


def test_random_paths_are_numpys_uniform_draws():
    """The scale and the phases are the values of numpy's ``uniform(0.7, 1.3, size=2)``
    and twice ``uniform(-pi, pi, size=2)``, drawn in that order (bit for bit: seeded
    episodes stay the same episodes)."""
    base = ArmPath()
    rng, ref = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(200):
        p = ArmPath.random(rng)
        scale = ref.uniform(0.7, 1.3, size=2)
        phase, phase2 = ref.uniform(-np.pi, np.pi, size=2), ref.uniform(-np.pi, np.pi, size=2)
        np.testing.assert_array_equal(p.amplitude, np.array(base.amplitude) * scale)
        np.testing.assert_array_equal(p.amplitude2, np.array(base.amplitude2) * scale)
        np.testing.assert_array_equal(p.phase, phase)
        np.testing.assert_array_equal(p.phase2, phase2)
    assert rng.random() == ref.random()


@pytest.mark.parametrize("t", [np.zeros((2, 2)), [[0.0]]])
def test_times_must_be_a_vector(t):
    with pytest.raises(ValueError, match="1-D array of times"):
        ArmPath().sample(t)


def test_bad_paths_are_refused():
    with pytest.raises(ValueError, match="period"):
        ArmPath(period=0.0)
    with pytest.raises((ValueError, TypeError), match="center"):
        ArmPath(center=(1.0, 2.0, 3.0))

import numpy as np
import pytest

from nmpc_gym.models.friction import (
    LinearFrictionParams,
    TakagiSugenoFriction,
    check_friction_model,
    friction_arrays,
    friction_rows,
    friction_torque,
    friction_torque_and_derivative,
    linear_joint_friction,
    no_friction,
    regressor,
)


def params(eps=0.0, delta=2.0):
    return LinearFrictionParams(
        coulomb_pos=(2.0, 1.0), coulomb_neg=(1.5, 0.7), viscous_pos=(0.5, 0.2),
        viscous_neg=(0.4, 0.3), stribeck_pos=(1.0, 0.4), stribeck_neg=(0.6, 0.2),
        stribeck_velocity=(0.1, 0.2), stribeck_exponent=delta, smoothing_velocity=eps,
    )


def eq17(v, p: LinearFrictionParams, j: int) -> float:
    """Eq. (17) written out directly for one joint."""
    s = np.exp(-abs(v / p.stribeck_velocity[j]) ** p.stribeck_exponent)
    hp = p.coulomb_pos[j] + p.viscous_pos[j] * v + p.stribeck_pos[j] * s
    hn = -p.coulomb_neg[j] + p.viscous_neg[j] * v - p.stribeck_neg[j] * s
    return hp if v >= 0 else hn


@pytest.mark.parametrize("delta", [2.0, 1.0, 0.6])
def test_kernel_matches_eq17(delta):
    p = params(delta=delta)
    for v1 in np.linspace(-1, 1, 41):
        v = np.array([v1, -0.5 * v1])
        h = friction_torque(v, p.kernel, p.as_array())
        np.testing.assert_allclose(h, [eq17(v[0], p, 0), eq17(v[1], p, 1)], rtol=1e-13)


def test_regressor_is_linear_in_theta():
    p = params()
    v = np.random.default_rng(0).uniform(-1, 1, size=(50, 2))
    h_lin = (regressor(v, p) * p.theta()).sum(-1)
    h_ker = np.array([friction_torque(vi, p.kernel, p.as_array()) for vi in v])
    np.testing.assert_allclose(h_lin, h_ker, rtol=1e-13)


def test_smoothing_regressor_matches_kernel():
    p = params(eps=0.01)
    v = np.random.default_rng(2).uniform(-0.05, 0.05, size=(50, 2))
    h_lin = (regressor(v, p) * p.theta()).sum(-1)
    h_ker = np.array([friction_torque(vi, p.kernel, p.as_array()) for vi in v])
    np.testing.assert_allclose(h_lin, h_ker, rtol=1e-12)


@pytest.mark.parametrize("eps", [0.0, 0.01])
@pytest.mark.parametrize("delta", [2.0, 1.5])
def test_derivative_matches_finite_differences(eps, delta):
    fk, fp = friction_arrays(params(eps=eps, delta=delta))
    for v1 in [-0.7, -0.12, -0.03, 0.004, 0.05, 0.3, 1.2]:
        v = np.array([v1, -v1])
        _, dh = friction_torque_and_derivative(v, fk, fp)
        step = 1e-7
        fd = (friction_torque(v + step, fk, fp) - friction_torque(v - step, fk, fp)) / (2 * step)
        np.testing.assert_allclose(dh, fd, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("eps", [0.0, 0.01])
def test_friction_opposes_motion(eps):
    """Asymmetric levels (F_c+ != F_c-): the smooth form still vanishes at rest and has the
    sign of the velocity everywhere, also within the smoothing band."""
    fk, fp = friction_arrays(params(eps=eps))
    speeds = np.concatenate([np.linspace(-2, 2, 81), np.geomspace(1e-7, 0.05, 30)])
    for v1 in np.concatenate([speeds, -speeds]):
        if v1 == 0:
            continue
        h = friction_torque(np.array([v1, v1]), fk, fp)
        assert np.all(np.sign(h) == np.sign(v1)), (v1, h)
    if eps > 0:
        np.testing.assert_array_equal(friction_torque(np.zeros(2), fk, fp), np.zeros(2))


def test_smooth_form_approaches_eq17_away_from_zero():
    p_exact, p_smooth = params(eps=0.0), params(eps=0.01)
    for v1 in (-1.0, -0.2, 0.15, 0.8):
        v = np.array([v1, -v1])
        np.testing.assert_allclose(p_smooth.torque(v), p_exact.torque(v), rtol=1e-8)


def test_zero_and_scaled():
    z = LinearFrictionParams.zero(3)
    assert np.all(friction_torque(np.array([1.0, -1.0, 0.0]), z.kernel, z.as_array()) == 0)
    p = params()
    np.testing.assert_allclose(p.scaled(2.0).theta(), 2.0 * p.theta())


@pytest.mark.parametrize(
    "kwargs",
    [
        {"coulomb_pos": (-1.0, 1.0)},
        {"stribeck_velocity": (0.0, 1.0)},
        {"viscous_neg": (1.0,)},
        {"smoothing_velocity": -1.0},
        {"stribeck_exponent": 0.0},
        {"coulomb_neg": (np.nan, 1.0)},
    ],
)
def test_bad_params(kwargs):
    base = dict(
        coulomb_pos=(1.0, 1.0), coulomb_neg=(1.0, 1.0), viscous_pos=(1.0, 1.0),
        viscous_neg=(1.0, 1.0), stribeck_pos=(1.0, 1.0), stribeck_neg=(1.0, 1.0),
        stribeck_velocity=(0.1, 0.1),
    )
    base.update(kwargs)
    with pytest.raises(ValueError):
        LinearFrictionParams(**base)


def test_regressor_shape_checked():
    with pytest.raises(ValueError, match="last dimension"):
        regressor(np.zeros(3), params())


def test_torque_method_and_rows_equal_the_written_out_law():
    """``model.torque`` and ``friction_rows`` evaluate eq. (17) (exact switch) row by row."""
    p = params()
    fk, fp = friction_arrays(p)
    V = np.random.default_rng(5).uniform(-1, 1, size=(30, 2))
    rows = friction_rows(V, fk, fp)
    for v, h in zip(V, rows):
        expect = [eq17(v[0], p, 0), eq17(v[1], p, 1)]
        np.testing.assert_allclose(h, expect, rtol=1e-13)
        np.testing.assert_allclose(p.torque(v), expect, rtol=1e-13)


def test_friction_arrays_pick_the_kernel_of_the_model_type():
    p = params()
    fk, fp = friction_arrays(p)
    assert fk is linear_joint_friction and p.kernel is linear_joint_friction
    np.testing.assert_array_equal(fp, p.as_array())
    zk, zp = no_friction(3)
    assert zk is linear_joint_friction and zp.shape == (3, 9)
    assert np.all(friction_torque(np.array([2.0, -1.0, 0.3]), zk, zp) == 0.0)
    with pytest.raises(TypeError, match="no_friction"):
        friction_arrays(None)
    with pytest.raises(TypeError,
                       match="LinearFrictionParams, TakagiSugenoFriction or ResidualFriction"):
        friction_arrays("linear")
    assert check_friction_model("friction", None, 2) is None
    assert check_friction_model("friction", p, 2) is p
    with pytest.raises(ValueError, match="3 joints, got 2"):
        check_friction_model("friction", p, 3)


def test_linear_kernel_refuses_a_takagi_sugeno_row():
    """A mixed-up (kernel, array) pair cannot pass silently: the linear kernel returns NaN
    on a Takagi-Sugeno row (marked by -R in column 6)."""
    ts = TakagiSugenoFriction(
        centres=np.array([[-1.0, 1.0], [-0.5, 0.5]]), widths=np.ones((2, 2)),
        consequents=np.ones((2, 2, 3)), tanh_velocity=0.05,
    )
    fp = ts.as_array()
    h, dh = friction_torque_and_derivative(np.array([0.3, -0.2]), linear_joint_friction, fp)
    assert np.all(np.isnan(h)) and np.all(np.isnan(dh))

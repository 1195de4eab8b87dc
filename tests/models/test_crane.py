"""Tests of the 2D crane model (eq. 11-16) against geometry, finite differences and
physical invariants."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nmpc_gym.models.friction import (
    LinearFrictionParams,
    friction_arrays,
    no_friction,
    regressor,
)
from nmpc_gym.plants.crane import _generated as gen
from nmpc_gym.plants.crane.dynamics import (
    CRANE_STATE_REASONS,
    crane_f,
    crane_jacobians,
    crane_plant_rhs,
    crane_plant_step,
    crane_tensions,
)
from nmpc_gym.plants.crane.kinematics import crane_load_position, crane_load_velocity
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.crane.params import CRANE_PARAM_ORDER, default_winch_friction
from tests.helpers import random_takagi_sugeno, takagi_sugeno_torque

ROOT = Path(__file__).resolve().parents[2]
PARAMS = CraneParams()
P = PARAMS.as_array()
MODEL = CraneModel()
FK0, FP0 = no_friction(2)


def random_states(n: int, seed: int = 0, rate: float = 0.05) -> list[tuple[np.ndarray, np.ndarray]]:
    """Physical states near rest positions in the workspace, with random rates and inputs."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        xz = rng.uniform([0.11, -0.42], [0.18, -0.05])
        x = MODEL.rest_state(xz)
        x[:3] += rng.uniform(-0.003, 0.003, 3)
        x[3:] = rng.uniform(-rate, rate, 3)
        u = MODEL.static_input(MODEL.rest_state(xz)) * rng.uniform(0.9, 1.1, 2)
        if MODEL.check_state(x, u) is None:
            out.append((x, u))
    return out


def pulley_and_load_by_construction(x: np.ndarray, pr: CraneParams = PARAMS):
    """B as the intersection of the circles |B - A| = L1, |B - P| = L2 (on the outer side
    of the boom), and C from the pulley's force balance: AB bisects PB and BC, so BC is
    the mirror image of BP about line AB (independent of eq. 12-13)."""
    a, tip = pr.point_a, pr.point_p
    l1, l2, l3 = x[:3]
    d = np.linalg.norm(tip - a)
    e = (tip - a) / d
    along = (l1**2 - l2**2 + d**2) / (2 * d)
    h = math.sqrt(l1**2 - along**2)
    normal = np.array([e[1], -e[0]])  # right of the boom, looking from A to P
    b = a + along * e + h * normal
    to_p = (tip - b) / l2
    axis = (b - a) / l1
    to_c = 2 * (to_p @ axis) * axis - to_p
    return b, b + l3 * to_c, to_c


# ------------------------------------------------------------------------- parameters
def test_params_defaults_and_packing():
    assert CRANE_PARAM_ORDER == ("alpha", "k", "l", "J1", "J2", "rho1", "rho2", "m", "g")
    pr = CraneParams()
    np.testing.assert_array_equal(
        pr.as_array(), [0.4454, 0.1662, 0.351, 1e-4, 1e-4, 0.025, 0.025, 0.1, 9.81]
    )
    assert pr.as_array().dtype == np.float64
    np.testing.assert_allclose(pr.point_p, 0.5172 * np.array([np.sin(0.4454), np.cos(0.4454)]))


@pytest.mark.parametrize("field", CRANE_PARAM_ORDER)
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_params_reject_nonpositive_and_nonfinite(field, bad):
    with pytest.raises(ValueError, match=field):
        CraneParams(**{field: bad})


def test_params_reject_non_numbers():
    with pytest.raises(TypeError, match="m must be a real number"):
        CraneParams(m="heavy")
    with pytest.raises(ValueError, match="alpha must be < pi/2"):
        CraneParams(alpha=2.0)


# ------------------------------------------------------------------------- geometry
def test_load_position_matches_geometric_construction():
    for x, _ in random_states(20, seed=1):
        b, c, to_c = pulley_and_load_by_construction(x)
        np.testing.assert_allclose(MODEL.load_position(x), c, atol=1e-12)
        theta = MODEL.rope_angle(x)
        np.testing.assert_allclose(to_c, [np.sin(theta), -np.cos(theta)], atol=1e-12)
        # the pulley position of (8): P - L2 (S_(alpha-beta), C_(alpha-beta))
        beta = gen.gen_kinematics(x, P)[3][2]
        expect_b = PARAMS.point_p - x[1] * np.array(
            [np.sin(PARAMS.alpha - beta), np.cos(PARAMS.alpha - beta)]
        )
        np.testing.assert_allclose(b, expect_b, atol=1e-12)


def test_kinematic_derivatives_vs_finite_differences():
    for x, _ in random_states(5, seed=2):
        pos, jac, _, _ = gen.gen_kinematics(x, P)
        d = x[3:] / np.linalg.norm(x[3:])
        y = x.copy()
        y[3:] = d
        quad = gen.gen_kinematics(y, P)[2]
        vel = crane_load_velocity(y, P)

        def along(eps, x=x, d=d):
            y = x.copy()
            y[:3] += eps * d
            return crane_load_position(y, P)

        h = 1e-4
        vel_fd = (along(1e-6) - along(-1e-6)) / 2e-6
        acc_fd = (along(h) - 2 * along(0.0) + along(-h)) / h**2
        np.testing.assert_allclose(vel, vel_fd, rtol=1e-6)
        np.testing.assert_allclose(quad, acc_fd, rtol=1e-5, atol=1e-5 * np.abs(quad).max())
        for j in range(3):
            e = np.zeros(6)
            e[j] = 1e-6
            fd = (crane_load_position(x + e, P) - crane_load_position(x - e, P)) / 2e-6
            np.testing.assert_allclose(jac[:, j], fd, rtol=1e-6, atol=1e-9)


# ------------------------------------------------------------------------- dynamics
def test_A_b_derivatives_vs_finite_differences():
    for x, _ in random_states(4, seed=3):
        a, b, da, db_dl, db_ddl = gen.gen_A_b_derivatives(x, P)
        a0, b0 = gen.gen_A_b(x, P)
        np.testing.assert_allclose(a, a0, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(b, b0, rtol=1e-13, atol=1e-16)
        for j in range(6):
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(6)
            e[j] = h
            ap, bp = gen.gen_A_b(x + e, P)
            am, bm = gen.gen_A_b(x - e, P)
            db_fd = (bp - bm) / (2 * h)
            if j < 3:
                scale = np.abs(da[j]).max()
                np.testing.assert_allclose(da[j], (ap - am) / (2 * h), atol=1e-6 * scale)
                np.testing.assert_allclose(
                    db_dl[:, j], db_fd, rtol=1e-5, atol=1e-7 * np.abs(db_dl).max()
                )
            else:
                np.testing.assert_allclose((ap - am) / (2 * h), 0.0, atol=1e-12)
                np.testing.assert_allclose(db_ddl[:, j - 3], db_fd, rtol=1e-6, atol=1e-9)


def test_jacobians_vs_central_differences():
    for x, u in random_states(8, seed=4, rate=0.1):
        dfdx, dfdu = crane_jacobians(x, u, P)
        fd_x = np.empty((6, 6))
        for j in range(6):
            h = 1e-6 * max(1.0, abs(x[j]))
            e = np.zeros(6)
            e[j] = h
            fd_x[:, j] = (crane_f(x + e, u, P) - crane_f(x - e, u, P)) / (2 * h)
        fd_u = np.empty((6, 2))
        for j in range(2):
            h = 1e-6 * abs(u[j])
            e = np.zeros(2)
            e[j] = h
            fd_u[:, j] = (crane_f(x, u + e, P) - crane_f(x, u - e, P)) / (2 * h)
        np.testing.assert_allclose(dfdx, fd_x, rtol=1e-6, atol=1e-6 * np.abs(fd_x).max())
        np.testing.assert_allclose(dfdu, fd_u, rtol=1e-6, atol=1e-6 * np.abs(fd_u).max())
        jx, ju = MODEL.jacobians(x, u)
        np.testing.assert_array_equal(jx, dfdx)
        np.testing.assert_array_equal(ju, dfdu)


def test_equations_of_motion_hold():
    """The accelerations of f satisfy eq. (11) and (14) checked on the load directly."""
    for x, u in random_states(10, seed=5, rate=0.1):
        f = MODEL.f(x, u)
        np.testing.assert_array_equal(f[:3], x[3:])
        ddl = f[3:]
        t1, t3 = MODEL.tensions(x, u)
        # load acceleration by second differences along the trajectory L(s) = L + s dL + s^2/2 ddL
        def pos(s, x=x, ddl=ddl):
            y = x.copy()
            y[:3] += s * x[3:] + 0.5 * s * s * ddl
            return crane_load_position(y, P)

        h = 1e-4
        acc = (pos(h) - 2 * pos(0.0) + pos(-h)) / h**2
        theta = MODEL.rope_angle(x)
        # m a = T3 * (B - C)/|B - C| - m g e_z, the rope pulls from C towards B
        weight = np.array([0.0, PARAMS.m * PARAMS.g])
        force = t3 * np.array([-np.sin(theta), np.cos(theta)]) - weight
        np.testing.assert_allclose(PARAMS.m * acc, force, atol=2e-6)
        # winch equations (11)
        r1, r2, j1, j2 = PARAMS.rho1, PARAMS.rho2, PARAMS.J1, PARAMS.J2
        assert j1 / r1 * ddl[0] == pytest.approx(t1 * r1 - u[0], rel=1e-9, abs=1e-12)
        assert j2 / r2 * (ddl[1] + ddl[2]) == pytest.approx(t3 * r2 - u[1], rel=1e-9, abs=1e-12)
        gamma = gen.gen_kinematics(x, P)[3][1]
        assert t1 == pytest.approx(2 * np.cos(gamma) * t3, rel=1e-12)


def test_rest_state_is_an_equilibrium():
    for xz in [(0.10, -0.45), (0.10, 0.0), (0.19, -0.45), (0.19, 0.0), (0.12, -0.35), (0.17, -0.2)]:
        x = MODEL.rest_state(xz)
        np.testing.assert_array_equal(x[3:], 0.0)
        np.testing.assert_allclose(MODEL.load_position(x), xz, atol=1e-12)
        assert MODEL.rope_angle(x) == pytest.approx(0.0, abs=1e-12)
        u = MODEL.static_input(x)
        np.testing.assert_allclose(MODEL.f(x, u), 0.0, atol=1e-12)
        t1, t3 = MODEL.tensions(x, u)
        assert t3 == pytest.approx(PARAMS.m * PARAMS.g, rel=1e-10)
        _, c, _ = pulley_and_load_by_construction(x)
        np.testing.assert_allclose(c, xz, atol=1e-12)
        assert u[1] == pytest.approx(PARAMS.m * PARAMS.g * PARAMS.rho2, rel=1e-10)
        assert MODEL.check_state(x, u) is None
        # any other torque accelerates it
        assert np.abs(MODEL.f(x, u * 1.01)[3:]).max() > 1e-3


def test_energy_is_conserved_with_constant_torques():
    """1/2 m |v|^2 + winch kinetic energy + m g z + work potential of the constant torques."""
    pr = PARAMS

    def energy(x, u):
        v = crane_load_velocity(x, P)
        z = crane_load_position(x, P)[1]
        kin = 0.5 * pr.m * v @ v + 0.5 * pr.J1 * (x[3] / pr.rho1) ** 2
        kin += 0.5 * pr.J2 * ((x[4] + x[5]) / pr.rho2) ** 2
        return kin, kin + pr.m * pr.g * z + u[0] * x[0] / pr.rho1 + u[1] * (x[1] + x[2]) / pr.rho2

    for x, _ in random_states(3, seed=6, rate=0.05):
        u = MODEL.static_input(MODEL.rest_state(MODEL.load_position(x))) * 1.005
        kins, es = [], []
        for _ in range(400):
            kin, e = energy(x, u)
            kins.append(kin)
            es.append(e)
            x = crane_plant_step(x, u, P, FK0, FP0, 1e-3, 2)
            assert MODEL.check_state(x, u) is None
        kins, es = np.array(kins), np.array(es)
        assert np.ptp(kins) > 1e-5  # the energy really moves between its forms
        assert np.ptp(es) < 1e-9 * np.ptp(kins)


# ------------------------------------------------------------------------- plant
def test_plant_rhs_with_friction_is_f_at_shifted_torque():
    fr = default_winch_friction()
    fk, fp = friction_arrays(fr)
    for x, u in random_states(6, seed=7, rate=0.05):
        omega = np.array([x[3] / PARAMS.rho1, (x[4] + x[5]) / PARAMS.rho2])
        h = (regressor(omega, fr) * fr.theta()).sum(-1)
        np.testing.assert_allclose(crane_plant_rhs(x, u, P, fk, fp), crane_f(x, u + h, P),
                                   rtol=1e-12)
        np.testing.assert_allclose(MODEL.plant_rhs(x, u, fr), crane_f(x, u + h, P), rtol=1e-12)
        np.testing.assert_array_equal(crane_plant_rhs(x, u, P, FK0, FP0), crane_f(x, u, P))
        np.testing.assert_array_equal(MODEL.plant_rhs(x, u, None), crane_f(x, u, P))


def test_plant_rhs_takes_a_takagi_sugeno_winch_friction():
    """Any friction model acts on the winches: a Takagi-Sugeno model's torque (computed
    here in numpy from its rules) shifts the torques like the linear one."""
    ts = random_takagi_sugeno(seed=2, n_joints=2, scale=1e-3)
    for x, u in random_states(4, seed=9, rate=0.05):
        omega = np.array([x[3] / PARAMS.rho1, (x[4] + x[5]) / PARAMS.rho2])
        h = takagi_sugeno_torque(ts, omega)
        assert np.all(np.abs(h) > 0)
        np.testing.assert_allclose(MODEL.plant_rhs(x, u, ts), crane_f(x, u + h, P), rtol=1e-10)


def test_friction_opposes_winch_motion():
    fk, fp = friction_arrays(default_winch_friction())
    x = MODEL.rest_state((0.15, -0.3))
    u = MODEL.static_input(x)
    for sign in (1.0, -1.0):
        xs = x.copy()
        xs[4] = sign * 0.02  # winch 2 pays out (sign > 0) or reels in
        pw = MODEL.output(crane_plant_rhs(xs, u, P, fk, fp))[3]
        fw = MODEL.output(crane_f(xs, u, P))[3]
        assert sign * (pw - fw) < 0.0


def test_plant_step_is_rk4_and_matches_an_accurate_integrator():
    x0, u = random_states(1, seed=8, rate=0.05)[0]
    fk, fp = friction_arrays(default_winch_friction(smoothing_velocity=0.05))
    dt = 0.01
    # one explicit RK4 step written out
    k1 = crane_plant_rhs(x0, u, P, fk, fp)
    k2 = crane_plant_rhs(x0 + dt / 2 * k1, u, P, fk, fp)
    k3 = crane_plant_rhs(x0 + dt / 2 * k2, u, P, fk, fp)
    k4 = crane_plant_rhs(x0 + dt * k3, u, P, fk, fp)
    np.testing.assert_allclose(
        crane_plant_step(x0, u, P, fk, fp, dt, 1), x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
        rtol=1e-14,
    )
    # fourth order without friction (error ratio about 16 when halving the step)
    ref = solve_ivp(lambda t, x: crane_f(x, u, P), (0, 0.2), x0,
                    rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
    errs = [np.abs(crane_plant_step(x0, u, P, FK0, FP0, 0.2, n) - ref).max() for n in (10, 20)]
    assert errs[1] < 1e-7
    assert 12 < errs[0] / errs[1] < 20
    # with friction (a winch reverses here, the smoothed switch is sharp): fine substeps
    ref = solve_ivp(lambda t, x: crane_plant_rhs(x, u, P, fk, fp), (0, 0.2), x0,
                    rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
    assert np.abs(crane_plant_step(x0, u, P, fk, fp, 0.2, 80) - ref).max() < 1e-7
    np.testing.assert_array_equal(MODEL.plant_step(x0, u, 0.2, 10, default_winch_friction(0.05)),
                                  crane_plant_step(x0, u, P, fk, fp, 0.2, 10))


# ------------------------------------------------------------------------- checks
def test_check_state_reasons():
    assert CRANE_STATE_REASONS == ("geometry_infeasible", "rope_pushing", "rope_slack")
    l = PARAMS.l
    x = MODEL.rest_state((0.15, -0.3))
    u = MODEL.static_input(x)
    assert MODEL.check_state(x) is None and MODEL.check_state(x, u) is None
    bad = x.copy()
    bad[:2] = (0.1, 0.2)  # L1 + L2 < l
    assert MODEL.check_state(bad) == "geometry_infeasible"
    bad[:2] = (0.05, l + 0.06)  # L2 - L1 > l
    assert MODEL.check_state(bad) == "geometry_infeasible"
    bad = x.copy()
    bad[2] = -0.01
    assert MODEL.check_state(bad) == "geometry_infeasible"
    bad = x.copy()
    bad[:2] = (0.2, 0.3)  # triangle exists but L1^2 + L2^2 > l^2
    assert MODEL.check_state(bad) == "rope_pushing"
    uslack = np.array([u[0], -0.05])  # winch 2 pays out faster than the load can fall
    assert MODEL.tensions(x, uslack)[1] < 0
    assert MODEL.check_state(x, uslack) == "rope_slack"
    assert MODEL.check_state(x) is None


def test_rest_state_outside_the_reachable_region_raises():
    for xz in [(0.05, -0.3), (0.25, -0.3), (0.15, 0.2)]:
        with pytest.raises(ValueError, match="cannot be held at rest"):
            MODEL.rest_state(xz)


# ------------------------------------------------------------------------- wrapper
def test_model_metadata_and_output():
    assert (MODEL.nx, MODEL.nu, MODEL.ny) == (6, 2, 4)
    assert len(MODEL.state_names) == 6 and len(MODEL.input_names) == 2
    assert len(MODEL.output_names) == 4
    x = np.array([0.05, 0.33, 0.4, 0.01, -0.02, 0.03])
    np.testing.assert_allclose(MODEL.output(x), [0.05, 0.73, 0.01, 0.01])
    np.testing.assert_allclose(MODEL.output_matrix() @ x, MODEL.output(x))
    assert isinstance(MODEL.params, CraneParams)
    with pytest.raises(TypeError, match="CraneParams"):
        CraneModel(params={"m": 1.0})
    # array-likes in, float64 out
    out = MODEL.f(list(x), (0.005, 0.02))
    assert out.dtype == np.float64 and out.shape == (6,)
    np.testing.assert_array_equal(crane_tensions(x, np.array([0.005, 0.02]), P),
                                  MODEL.tensions(x, [0.005, 0.02]))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: MODEL.f(np.zeros(5), np.zeros(2)), r"x must have shape \(6,\)"),
        (lambda: MODEL.f(np.full(6, np.nan), np.zeros(2)), "x must be finite"),
        (lambda: MODEL.f(np.ones(6), np.zeros(3)), r"u must have shape \(2,\)"),
        (lambda: MODEL.jacobians(np.ones(6), [np.inf, 0.0]), "u must be finite"),
        (lambda: MODEL.rest_state([0.1]), r"load_xz must have shape \(2,\)"),
        (lambda: MODEL.check_state(np.ones((6, 1))), r"x must have shape \(6,\)"),
        (lambda: MODEL.plant_step(np.ones(6), np.zeros(2), dt=-1.0), "dt must be"),
        (lambda: MODEL.plant_step(np.ones(6), np.zeros(2), dt=0.01, n_sub=0), "n_sub"),
        (lambda: MODEL.plant_rhs(np.ones(6), np.zeros(2), LinearFrictionParams.zero(3)),
         "2 joints"),
    ],
)
def test_bad_inputs_raise_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_non_numeric_input_raises_type_error():
    with pytest.raises(TypeError, match="x must hold real numbers"):
        MODEL.f(["a"] * 6, [0.0, 0.0])
    with pytest.raises(TypeError, match="u must"):
        MODEL.f(np.ones(6), [1.0, 2.0j])


# ------------------------------------------------------------------------- generated code
def test_generated_module_is_up_to_date():
    import sympy

    if sympy.__version__ != gen.SYMPY_VERSION:
        pytest.skip(f"generated with sympy {gen.SYMPY_VERSION}, installed {sympy.__version__}")
    env = dict(os.environ, PYTHONHASHSEED="0")
    text = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "generate_crane_model.py"), "--stdout"],
        check=True, capture_output=True, text=True, env=env, cwd=ROOT,
    ).stdout
    assert text == Path(gen.__file__).read_text()


def test_initial_input_accepts_read_only_and_strided_inputs():
    """The compiled initial approximation gets copies: read-only or strided rows and a
    read-only friction array give the same torques as fresh arrays."""
    import gymnasium as gym

    import nmpc_gym  # noqa: F401
    from nmpc_gym.agents.layout import EnvLayout
    from nmpc_gym.models.friction import friction_arrays

    env = gym.make("nmpc_gym/Crane-v0")
    env.reset(seed=0)
    e = env.unwrapped
    spec = e.plant_spec
    cols = EnvLayout.from_env(e).reference_columns
    fk, fp = friction_arrays(spec.controller_friction())
    rows = np.array(e._ref_table[:10])
    ref = spec.feedforward.initial_input(CraneParams(), fk, fp, e.state, rows, cols)
    ro_rows, ro_fp = rows.copy(), fp.copy()
    ro_rows.setflags(write=False)
    ro_fp.setflags(write=False)
    np.testing.assert_array_equal(
        spec.feedforward.initial_input(CraneParams(), fk, ro_fp, e.state, ro_rows, cols), ref)
    strided = np.repeat(rows, 2, axis=0)[::2]
    np.testing.assert_array_equal(
        spec.feedforward.initial_input(CraneParams(), fk, fp, e.state, strided, cols), ref)

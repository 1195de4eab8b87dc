"""Tests of the crane's flatness planner (eq. 8-10) against the polynomial's defining
properties, the forward geometry (12)-(13), finite differences and open-loop simulation
of the dynamic model (16)."""

from __future__ import annotations

import math
from math import factorial

import numpy as np
import pytest

from nmpc_gym.models.friction import no_friction
from nmpc_gym.plants.crane.dynamics import crane_f, crane_plant_step
from nmpc_gym.plants.crane.feedforward import crane_feedforward
from nmpc_gym.plants.crane.kinematics import crane_load_position
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.crane.reference import (
    CRANE_WORKSPACE,
    FLAT_COLUMNS,
    FLATNESS_COEFFICIENTS,
    CraneMove,
    CraneWorkspace,
    flatness_map,
    flatness_polynomial,
    rest_rope_lengths,
)

PARAMS = CraneParams()
P = PARAMS.as_array()
MODEL = CraneModel(PARAMS)
FK0, FP0 = no_friction(2)
START, GOAL, TF = (0.12, -0.35), (0.17, -0.20), 2.0
C = {name: i for i, name in enumerate(FLAT_COLUMNS)}


@pytest.fixture(scope="module")
def move() -> CraneMove:
    return CraneMove(PARAMS, START, GOAL, TF, t_start=0.1)


# ------------------------------------------------------------------------- polynomial
def test_coefficients_sum_to_one():
    assert sum(FLATNESS_COEFFICIENTS) == 1.0
    assert FLATNESS_COEFFICIENTS == (462.0, -1980.0, 3465.0, -3080.0, 1386.0, -252.0)


def test_polynomial_boundary_conditions():
    assert flatness_polynomial(0.0) == 0.0
    assert flatness_polynomial(1.0) == 1.0
    for order in range(1, 6):
        assert flatness_polynomial(0.0, order) == 0.0 and flatness_polynomial(1.0, order) == 0.0
    # from the interior, unclamped: near an end s^(n) ~ c_n eps^(6 - n) with
    # c_n = 2772 * 5! / (6 - n)! (the leading term of 2772 tau^5 differentiated n - 1 times),
    # so the derivatives 1..5 vanish there; tau = 1 by the symmetry s(1 - tau) = 1 - s(tau)
    tau = np.linspace(0, 1, 51)
    np.testing.assert_allclose(
        flatness_polynomial(1 - tau), 1 - flatness_polynomial(tau), atol=1e-13
    )
    for eps in (1e-3, 1e-4):
        rel = 30 * eps  # relative size of the next term
        assert flatness_polynomial(eps) == pytest.approx(462 * eps**6, rel=rel)
        for order in range(1, 6):
            c_n = 2772 * factorial(5) / factorial(6 - order)
            expect = c_n * eps ** (6 - order)
            assert flatness_polynomial(eps, order) == pytest.approx(expect, rel=rel)
            sign = (-1) ** (order + 1)  # s(1 - tau) = 1 - s(tau)
            assert flatness_polynomial(1 - eps, order) == pytest.approx(
                sign * expect, rel=rel, abs=1e-9 * c_n
            )


def test_polynomial_is_the_normalised_integral_of_tau5_one_minus_tau5():
    """s' = tau^5 (1 - tau)^5 / B(6, 6): the unique such degree-11 polynomial."""
    tau = np.linspace(0.0, 1.0, 101)
    beta66 = factorial(5) ** 2 / factorial(11)
    np.testing.assert_allclose(
        flatness_polynomial(tau, 1), tau**5 * (1 - tau) ** 5 / beta66, atol=1e-10
    )
    assert np.all(np.diff(flatness_polynomial(tau)) >= 0)
    np.testing.assert_allclose(flatness_polynomial(0.5), 0.5, atol=1e-15)


def test_polynomial_derivatives_vs_finite_differences():
    tau = np.linspace(0.05, 0.95, 37)
    h = 1e-6
    for order in range(1, 6):
        fd = (flatness_polynomial(tau + h, order - 1) - flatness_polynomial(tau - h, order - 1)) / (
            2 * h
        )
        scale = np.abs(fd).max()
        np.testing.assert_allclose(flatness_polynomial(tau, order), fd, atol=1e-6 * scale)


def test_polynomial_clamps_and_vectorises():
    tau = np.array([[-1.0, -1e-9], [1.0 + 1e-9, 3.0]])
    np.testing.assert_array_equal(flatness_polynomial(tau), [[0.0, 0.0], [1.0, 1.0]])
    for order in range(1, 6):
        out = flatness_polynomial(tau, order)
        assert out.shape == (2, 2) and out.dtype == np.float64
        np.testing.assert_array_equal(out, 0.0)


@pytest.mark.parametrize("order, exc", [(6, ValueError), (-1, ValueError), (1.5, TypeError),
                                        (True, TypeError)])
def test_polynomial_rejects_bad_order(order, exc):
    with pytest.raises(exc, match="order"):
        flatness_polynomial(0.5, order)


def test_polynomial_rejects_nan():
    with pytest.raises(ValueError, match="finite"):
        flatness_polynomial([0.2, np.nan])


# ------------------------------------------------------------------------- flatness map
def test_flatness_map_inverts_the_forward_geometry():
    """(8) -> (L1, L2, L3) -> (12)-(13) gives back the load position and rope angle, also
    with the load accelerating; the tensions satisfy the load's force balance."""
    xs = np.linspace(CRANE_WORKSPACE.x_min, CRANE_WORKSPACE.x_max, 7)
    zs = np.linspace(CRANE_WORKSPACE.z_min, CRANE_WORKSPACE.z_max, 7)
    accs = [(0.0, 0.0), (0.3, 0.0), (-0.3, 0.5), (0.2, -1.0)]
    n_checked = 0
    for ax, az in accs:
        for x in xs:
            for z in zs:
                out = flatness_map(PARAMS, (x, z), (0, 0), (ax, az), (0, 0), (0, 0))
                state = np.array([out["L1"][0], out["L2"][0], out["L3"][0], 0, 0, 0])
                if MODEL.check_state(state) is not None or not out["L3_signed"][0] > 0:
                    continue
                n_checked += 1
                np.testing.assert_allclose(MODEL.load_position(state), (x, z), atol=1e-12)
                theta = MODEL.rope_angle(state)
                assert theta == pytest.approx(out["theta"][0], abs=1e-12)
                # the rope force balances the load: T3 (-S, C) = m (a + g e_z)
                force = PARAMS.m * np.array([ax, az + PARAMS.g])
                np.testing.assert_allclose(
                    out["T3"][0] * np.array([-np.sin(theta), np.cos(theta)]), force,
                    rtol=1e-12, atol=1e-12,
                )
                assert out["T1"][0] == pytest.approx(2 * np.cos(out["gamma"][0]) * out["T3"][0])
    assert n_checked >= 150


def test_flatness_map_broadcasts_and_validates():
    out = flatness_map(None, [[0.12, -0.3], [0.15, -0.2]], (0, 0), (0, 0), (0, 0), (0, 0))
    assert set(out) == set(FLAT_COLUMNS)
    assert out["L1"].shape == (2,)
    with pytest.raises(ValueError, match="shape"):
        flatness_map(PARAMS, np.zeros(3), (0, 0), (0, 0), (0, 0), (0, 0))
    with pytest.raises(ValueError, match="same length"):
        flatness_map(PARAMS, np.zeros((3, 2)), np.zeros((2, 2)), (0, 0), (0, 0), (0, 0))
    with pytest.raises(ValueError, match="finite"):
        flatness_map(PARAMS, (np.nan, 0), (0, 0), (0, 0), (0, 0), (0, 0))
    with pytest.raises(TypeError, match="CraneParams"):
        flatness_map({"m": 1}, (0.1, 0), (0, 0), (0, 0), (0, 0), (0, 0))


# ------------------------------------------------------------------------- workspace
def test_workspace_box_is_physical_at_rest_with_margin():
    ws = CRANE_WORKSPACE
    assert (ws.x_min, ws.x_max, ws.z_min, ws.z_max) == (0.10, 0.19, -0.45, 0.0)
    l = PARAMS.l
    for x in np.linspace(ws.x_min, ws.x_max, 10):
        for z in np.linspace(ws.z_min, ws.z_max, 10):
            s = MODEL.rest_state((x, z))
            l1, l2, l3 = s[:3]
            np.testing.assert_allclose(s[:3], rest_rope_lengths(PARAMS, x, z))
            cos_gamma = (l**2 - l1**2 - l2**2) / (2 * l1 * l2)
            assert cos_gamma > 0.04  # T1 > 0.08 T3
            assert l1 + l2 - l > 0.01 and l - abs(l1 - l2) > 0.01
            assert min(l1, l3) > 0.025 and max(l1, l2, l3) < ws.max_rope_length
            t1, t3 = MODEL.tensions(s, MODEL.static_input(s))
            assert t1 > 0.04 and t3 > 0.9
    # the physical at-rest band is k S_alpha < x < (k + l) S_alpha, a few cm wider
    sa = np.sin(PARAMS.alpha)
    assert PARAMS.k * sa + 0.025 < ws.x_min and ws.x_max < (PARAMS.k + PARAMS.l) * sa - 0.03


def test_workspace_validation():
    assert CRANE_WORKSPACE.contains(0.15, -0.3) and not CRANE_WORKSPACE.contains(0.2, -0.3)
    with pytest.raises(ValueError, match="x_min < x_max"):
        CraneWorkspace(x_min=0.2, x_max=0.1)
    with pytest.raises(ValueError, match="finite"):
        CraneWorkspace(z_min=float("nan"))


# ------------------------------------------------------------------------- moves
def test_move_attributes_and_holds(move):
    assert move.columns == ("x", "z", "L1", "L2", "L3", "dL1", "dL2", "dL3", "ddL1", "ddL2",
                            "ddL3", "ddx", "ddz")
    assert move.start == START and move.goal == GOAL and move.transfer_time == TF
    assert move.duration == pytest.approx(2.1) and move.params is PARAMS
    t = np.array([-1.0, 0.0, 0.1, 2.1, 2.5, 10.0])
    rows = move.sample(t)
    assert rows.shape == (6, 13) and rows.dtype == np.float64
    u = crane_feedforward(PARAMS, rows, move.columns)
    rest0, rest1 = MODEL.rest_state(START), MODEL.rest_state(GOAL)
    for i in range(3):
        np.testing.assert_allclose(rows[i, :2], START, atol=1e-15)
        np.testing.assert_allclose(rows[i, 2:8], rest0, atol=1e-13)
        np.testing.assert_array_equal(rows[i, 8:], 0.0)  # at rest: no accelerations
        np.testing.assert_allclose(u[i], MODEL.static_input(rest0), rtol=1e-12)
    for i in range(3, 6):
        np.testing.assert_allclose(rows[i, :2], GOAL, atol=1e-15)
        np.testing.assert_allclose(rows[i, 2:8], rest1, atol=1e-13)
        np.testing.assert_allclose(rows[i, 8:], 0.0, atol=1e-12)
        np.testing.assert_allclose(u[i], MODEL.static_input(rest1), rtol=1e-12)
    mid = move.sample(1.1)[0]
    np.testing.assert_allclose(mid[:2], np.add(START, GOAL) / 2, atol=1e-15)  # s(1/2) = 1/2
    assert move.sample(0.5).shape == (1, 13)


def test_move_is_a_straight_line(move):
    t = np.linspace(0, 2.2, 301)
    xz = move.sample(t)[:, :2]
    d = np.subtract(GOAL, START)
    cross = (xz[:, 0] - START[0]) * d[1] - (xz[:, 1] - START[1]) * d[0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-15)


def test_planned_rates_vs_finite_differences(move):
    t = np.linspace(0.05, 2.2, 44)
    h = 1e-4
    tab = move.evaluate(t)
    lp, lm, l0 = (move.evaluate(t + s)[:, C["L1"] : C["L3"] + 1] for s in (h, -h, 0.0))
    dl = tab[:, C["dL1"] : C["dL3"] + 1]
    ddl = tab[:, C["ddL1"] : C["ddL3"] + 1]
    np.testing.assert_allclose(dl, (lp - lm) / (2 * h), atol=1e-8 * np.abs(dl).max() + 1e-12)
    np.testing.assert_allclose(ddl, (lp - 2 * l0 + lm) / h**2, atol=2e-5 * np.abs(ddl).max())
    # sample() returns the same L, dL and ddL, and the load's acceleration
    rows = move.sample(t)
    np.testing.assert_array_equal(rows[:, 2:11], tab[:, C["L1"] : C["ddL3"] + 1])
    xz = [move.sample(t + s)[:, :2] for s in (h, -h, 0.0)]
    acc_fd = (xz[0] - 2 * xz[2] + xz[1]) / h**2
    np.testing.assert_allclose(rows[:, 11:13], acc_fd, atol=2e-5 * np.abs(acc_fd).max())
    # rates of x, z are consistent too
    jet = move.load_jet(t)
    xp, xm = move.load_jet(t + h)[:, :2], move.load_jet(t - h)[:, :2]
    np.testing.assert_allclose(jet[:, 2:4], (xp - xm) / (2 * h), atol=1e-8)


def test_feedforward_torques_reproduce_planned_accelerations(move):
    """Feeding planned (L, dL) and (u1, u2) into eq. (16) gives the planned ddL: the
    flatness map (8) and the dynamic model (16) agree."""
    tab = move.evaluate(np.linspace(0.0, 2.2, 89))
    scale = np.abs(tab[:, C["ddL1"] : C["ddL3"] + 1]).max()
    assert scale > 0.01
    for row in tab:
        x = np.ascontiguousarray(row[C["L1"] : C["dL3"] + 1])
        u = np.ascontiguousarray(row[[C["u1"], C["u2"]]])
        ddl = crane_f(x, u, P)[3:]
        np.testing.assert_allclose(ddl, row[C["ddL1"] : C["ddL3"] + 1], atol=1e-9 * scale)
        np.testing.assert_allclose(MODEL.tensions(x, u), row[[C["T1"], C["T3"]]], rtol=1e-8)
        np.testing.assert_allclose(MODEL.load_position(x), row[:2], atol=1e-12)


def _open_loop(move, dt, mode):
    n = int(round(2.5 / dt))
    t = np.arange(n + 1) * dt
    ref = move.sample(t)
    # the flatness torques from the reference rows (the controller's path)
    u_start = crane_feedforward(PARAMS, ref, move.columns)
    u_mid = crane_feedforward(PARAMS, move.sample(t + dt / 2), move.columns)
    x = MODEL.rest_state(move.start)
    err = 0.0
    for i in range(n):
        if mode == "euler":
            x = x + dt * crane_f(x, np.ascontiguousarray(u_start[i]), P)
        else:
            u = u_start[i] if mode == "zoh_start" else u_mid[i]
            x = crane_plant_step(x, np.ascontiguousarray(u), P, FK0, FP0, dt, 1)
        err = max(err, np.abs(x[:3] - ref[i + 1, 2:5]).max())
    return err, crane_load_position(x, P) - np.array(move.goal)


def test_open_loop_flatness_torques_reproduce_rope_lengths(move):
    """The paper's sampling-time check at T = 2 ms (NOTES: a fraction of a millimetre)."""
    err_start, final_start = _open_loop(move, 0.002, "zoh_start")
    err_mid, final_mid = _open_loop(move, 0.002, "zoh_mid")
    err_euler, final_euler = _open_loop(move, 0.002, "euler")
    assert err_start < 1e-3 and err_mid < 1e-3 and err_euler < 1e-3
    assert err_mid < 1e-6  # sampling u at the step midpoint is second-order accurate
    assert err_start < 5e-4 and err_euler < 8e-4
    assert np.abs(final_mid).max() < 1e-6 and np.abs(final_euler).max() < 1e-3


# ------------------------------------------------------------------------- validation
def test_infeasible_fast_move_names_the_condition():
    with pytest.raises(ValueError, match=r"crane move infeasible: rope L1 would push \(T1 <= 0"):
        CraneMove(PARAMS, START, GOAL, 0.5)
    with pytest.raises(ValueError, match=r"at t=\d+\.\d+ s"):
        CraneMove(PARAMS, START, GOAL, 0.5)
    with pytest.raises(ValueError, match=r"faster than gravity \(ddz \+ g <= 0\)"):
        CraneMove(PARAMS, (0.15, -0.05), (0.15, -0.45), 0.2)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(transfer_time=0.0), ValueError, "transfer_time must be at least 1e-09 s"),
        (dict(transfer_time=-1.0), ValueError, "transfer_time must be at least 1e-09 s"),
        # positive, but its 4th power (the load jet divides by it) underflows to zero
        (dict(transfer_time=2.1e-106), ValueError, "transfer_time must be at least 1e-09 s"),
        (dict(transfer_time=float("nan")), ValueError, r"transfer_time.* must be finite"),
        (dict(transfer_time="2"), TypeError, r"transfer_time.* must be a real number"),
        (dict(t_start=float("inf")), ValueError, r"t_start.* must be finite"),
        (dict(start=(0.05, -0.3)), ValueError, "start .* outside the at-rest workspace"),
        (dict(goal=(0.15, 0.1)), ValueError, "goal .* outside the at-rest workspace"),
        (dict(goal=(0.15, np.nan)), ValueError, r"goal.* must be finite"),
        (dict(start=(0.15, -0.3, 0.0)), ValueError, r"start.* must have shape \(2,\)"),
        (dict(params="default"), TypeError, "CraneParams"),
    ],
)
def test_move_rejects_bad_arguments(kwargs, exc, match):
    args = dict(params=PARAMS, start=START, goal=GOAL, transfer_time=TF)
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        CraneMove(**args)


def test_sample_rejects_bad_times(move):
    with pytest.raises(ValueError, match="finite"):
        move.sample([0.0, np.nan])
    with pytest.raises(ValueError, match="1-D"):
        move.sample(np.zeros((2, 2)))


def test_sample_is_fast(move):
    import time

    t = np.arange(1500) * 0.002
    move.sample(t)
    t0 = time.perf_counter()
    move.sample(t)
    assert time.perf_counter() - t0 < 0.05


def test_custom_workspace_and_params():
    pr = CraneParams(m=0.5)
    mv = CraneMove(pr, START, GOAL, TF, workspace=CraneWorkspace(x_min=0.11))
    # torques scale with the load for this (inertia-free part of the) move
    rest = CraneModel(pr).rest_state(START)
    u0 = mv.evaluate(0.0)[0, [C["u1"], C["u2"]]]
    np.testing.assert_allclose(u0, CraneModel(pr).static_input(rest))
    assert math.isclose(u0[1], 0.5 * 9.81 * 0.025)
    np.testing.assert_allclose(crane_feedforward(pr, mv.sample(0.0), mv.columns)[0], u0,
                               rtol=1e-13)
    with pytest.raises(ValueError, match="outside the at-rest workspace"):
        CraneMove(pr, (0.105, -0.3), GOAL, TF, workspace=CraneWorkspace(x_min=0.11))


# ------------------------------------------------------------------------- feedforward
@pytest.mark.parametrize("load", [0.10, 0.16])
def test_feedforward_from_rows_equals_the_flatness_maps_torques(load):
    """``crane_feedforward(params, rows, columns)`` on the geometry-only reference rows
    gives the flatness map's u1, u2 (eq. 8, 11) of a move planned with the same params
    (the flatness kernel, an independent path), and other torques for another load."""
    pr = CraneParams(m=load)
    mv = CraneMove(pr, START, GOAL, TF, t_start=0.1)
    t = np.linspace(0.0, 2.3, 47)
    rows = mv.sample(t)
    expect = mv.evaluate(t)[:, [C["u1"], C["u2"]]]
    u = crane_feedforward(pr, rows, mv.columns)
    assert u.shape == (t.size, 2)
    np.testing.assert_allclose(u, expect, rtol=1e-12, atol=1e-15)
    # the rows are geometry only: a move planned for another load has the same rows ...
    other = CraneParams(m=0.13)
    np.testing.assert_allclose(CraneMove(other, START, GOAL, TF, t_start=0.1).sample(t),
                               rows, rtol=1e-13, atol=1e-15)
    # ... but another load mass needs other torques (T3 scales with m)
    u_other = crane_feedforward(other, rows, mv.columns)
    assert np.all(np.abs(u_other[:, 1] - u[:, 1]) > 1e-3 * np.abs(u[:, 1]))
    # columns are read by name, in any order
    perm = np.random.default_rng(0).permutation(len(mv.columns))
    np.testing.assert_array_equal(
        crane_feedforward(pr, rows[:, perm], [mv.columns[i] for i in perm]), u
    )
    with pytest.raises(ValueError, match="ddx"):
        crane_feedforward(pr, rows[:, :11], mv.columns[:11])


def test_load_jet_is_flatness_polynomial_times_the_move_bit_for_bit():
    """The compiled load jet equals the documented ``y0 + (y1 - y0) s^(n)(tau) / T_F^n``
    evaluated with :func:`flatness_polynomial`, exactly (before, during and after the
    move)."""
    rng = np.random.default_rng(3)
    done = 0
    while done < 12:
        start = rng.uniform([0.1, -0.45], [0.3, -0.2])
        goal = rng.uniform([0.1, -0.45], [0.3, -0.2])
        tf, t0 = rng.uniform(0.8, 4.0), rng.uniform(0.0, 0.5)
        try:
            move = CraneMove(CraneParams(), start, goal, tf, t_start=t0)
        except ValueError:  # an infeasible random move
            continue
        t = np.concatenate([np.linspace(0.0, t0 + tf + 0.5, 997), [t0, t0 + tf]])
        tau = (t - t0) / tf
        expected = np.empty((t.size, 10))
        for n in range(5):
            s = flatness_polynomial(tau, n) / tf**n
            expected[:, 2 * n: 2 * n + 2] = s[:, None] * (np.array(goal) - np.array(start))
        expected[:, :2] += np.array(start)
        np.testing.assert_array_equal(move.load_jet(t), expected)
        done += 1

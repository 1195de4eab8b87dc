"""The CasADi/IPOPT reference problem is the compiled solver's problem: same prediction
model step for step, same optimum (with and without active input bounds)."""

from __future__ import annotations

import numpy as np
import pytest

from nmpc_gym.agents import reference_solver as ref
from nmpc_gym.agents.ocp import settings_for
from nmpc_gym.agents.reference_solver import euler_step_function, solve_ipopt
from nmpc_gym.agents.solver import (
    METHOD_GAUSS_NEWTON,
    PLANT_ARM,
    PLANT_CRANE,
    PLANT_LINEAR,
    PLANT_MOBILE_ROBOT,
    euler_step,
    output_map,
    penalty_residuals,
    simulate,
    solve_ocp,
    total_cost,
)
from nmpc_gym.models.arm import ArmParams, default_arm_friction
from nmpc_gym.models.crane import CraneModel, CraneParams, default_winch_friction
from nmpc_gym.models.friction import LinearFrictionParams
from nmpc_gym.models.mobile_robot import MobileRobotParams, default_drive_friction

PLANTS = ("arm", "crane", "mobile_robot", "linear")
CODES = {"arm": PLANT_ARM, "crane": PLANT_CRANE, "mobile_robot": PLANT_MOBILE_ROBOT,
         "linear": PLANT_LINEAR}
COST_KEYS = ("D", "p", "fp", "T", "Yd", "Xd", "Ur", "q", "s", "r", "qN", "sN", "pen")

CRANE_REST = CraneModel().rest_state((0.15, -0.3))


def _linear_matrices(rng: np.random.Generator, nx: int = 3,
                     nu: int = 2) -> tuple[np.ndarray, np.ndarray]:
    A = 0.5 * rng.standard_normal((nx, nx)) - np.eye(nx)
    B = rng.standard_normal((nx, nu))
    return A, B


def _general_friction(base: LinearFrictionParams, exponent: float,
                      eps: float) -> LinearFrictionParams:
    return LinearFrictionParams(
        base.coulomb_pos, base.coulomb_neg, base.viscous_pos, base.viscous_neg,
        base.stribeck_pos, base.stribeck_neg, base.stribeck_velocity, exponent, eps,
    )


def _random_state(plant: str, rng: np.random.Generator) -> np.ndarray:
    if plant == "arm":
        return np.concatenate([rng.uniform(-1.5, 1.5, 2), rng.uniform(-3.0, 3.0, 2)])
    if plant == "crane":
        x = CRANE_REST.copy()
        x[:3] += rng.uniform(-0.01, 0.01, 3)
        x[3:] = rng.uniform(-0.02, 0.02, 3)
        return x
    if plant == "mobile_robot":
        return np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)])
    return rng.standard_normal(3)


def _random_input(plant: str, rng: np.random.Generator) -> np.ndarray:
    if plant == "arm":
        return rng.uniform(-60.0, 60.0, 2)
    if plant == "crane":
        return CraneModel().static_input(CRANE_REST) + rng.uniform(-2e-3, 2e-3, 2)
    if plant == "mobile_robot":
        return rng.uniform(-1.0, 1.0, 2)
    return rng.standard_normal(2)


def _model_data(plant: str, rng: np.random.Generator,
                friction: str = "default") -> tuple[np.ndarray, np.ndarray, float]:
    """(p, fp, T) of ``plant``; ``friction``: "default" (smoothed, Gaussian Stribeck),
    "general" (exponent 1.5), "exact" (eps = 0)."""
    if plant == "linear":
        A, B = _linear_matrices(rng)
        return np.concatenate([A.ravel(), B.ravel()]), LinearFrictionParams.zero(2).as_array(), \
            0.05
    base, p, T = {
        "arm": (default_arm_friction(0.01), ArmParams().as_array(), 0.025),
        "crane": (default_winch_friction(0.02), CraneParams().as_array(), 0.002),
        "mobile_robot": (default_drive_friction(0.005), MobileRobotParams().as_array(), 0.02),
    }[plant]
    if friction == "general":
        base = _general_friction(base, 1.5, base.smoothing_velocity)
    elif friction == "exact":
        base = _general_friction(base, 2.0, 0.0)
    return p, base.as_array(), T


# --------------------------------------------------------------------------- model step
@pytest.mark.parametrize("friction", ["default", "general", "exact"])
@pytest.mark.parametrize("plant", PLANTS)
def test_casadi_euler_step_equals_compiled_euler_step(plant: str, friction: str) -> None:
    rng = np.random.default_rng(7)
    p, fp, T = _model_data(plant, rng, friction)
    nx = 6 if plant == "crane" else 4 if plant == "arm" else 3
    F = euler_step_function(CODES[plant], nx, 2, fp)
    for _ in range(25):
        x = _random_state(plant, rng)
        u = _random_input(plant, rng)
        d = 0.1 * _random_input(plant, rng) if plant != "crane" else rng.uniform(-1e-3, 1e-3, 2)
        want = euler_step(CODES[plant], x, u, d, p, fp, T)
        got = np.asarray(F(x, u, d, p, fp.ravel(), T)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12 * np.abs(want).max())


def test_casadi_step_covers_the_robot_friction_saturation() -> None:
    """Commands small enough that friction would reverse them are saturated to zero motion
    by both models."""
    rng = np.random.default_rng(3)
    p, fp, T = _model_data("mobile_robot", rng)
    F = euler_step_function(PLANT_MOBILE_ROBOT, 3, 2, fp)
    x = np.array([0.1, -0.2, 0.3])
    for u in (np.array([0.01, -0.02]), np.array([-0.015, 0.03]), np.array([0.5, 0.001])):
        want = euler_step(PLANT_MOBILE_ROBOT, x, u, np.zeros(2), p, fp, T)
        got = np.asarray(F(x, u, np.zeros(2), p, fp.ravel(), T)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- optimum
def _problem(plant: str, seed: int, N: int = 6) -> dict:
    """A random small OCP of ``plant`` near a realistic operating point (penalties of the
    arm and the crane active)."""
    rng = np.random.default_rng(seed)
    p, fp, T = _model_data(plant, rng)
    if plant == "linear":
        ny = 2
        w = {"q": np.array([10.0, 5.0]), "qN": np.array([20.0, 10.0]),
             "s": np.array([0.0, 0.0, 1.0]), "sN": np.array([0.0, 0.0, 2.0]),
             "r": np.array([0.1, 0.2]), "pen": np.array([0.0, 0.0])}
        lo, hi = np.full(2, -5.0), np.full(2, 5.0)
    else:
        w = settings_for(plant).arrays()
        ny = w["q"].shape[0]
        lo, hi = {"arm": (np.array([-200.0, -100.0]), np.array([200.0, 100.0])),
                  "crane": (np.array([-0.025, -0.025]), np.array([0.035, 0.075])),
                  "mobile_robot": (np.array([-1.0, -2.0]), np.array([1.0, 2.0]))}[plant]
    x0 = _random_state(plant, rng)
    if plant == "arm":
        w["pen"] = np.array([1e3, 0.5 * np.abs(x0[2:]).max()])  # speeds beyond it: active
        Ur = np.zeros((N, 2))
        U0 = np.tile(rng.uniform(-20.0, 20.0, 2), (N, 1))
    elif plant == "crane":
        margin = (x0[0] ** 2 + x0[1] ** 2) / CraneParams().l ** 2
        w["pen"] = np.array([1e4, margin - 0.02])  # the pushing-rope margin: active
        Ur = np.tile(CraneModel().static_input(CRANE_REST), (N, 1))
        U0 = Ur + rng.uniform(-1e-3, 1e-3, (N, 2))
    elif plant == "mobile_robot":
        # speeds away from the drives' dead zone |v| < ~F_c (non-smooth and non-convex)
        Ur = rng.choice([-1.0, 1.0], (N, 2)) * rng.uniform(0.2, 0.6, (N, 2))
        U0 = Ur + rng.uniform(-0.05, 0.05, (N, 2))
    else:
        Ur = rng.uniform(-0.5, 0.5, (N, 2))
        U0 = Ur + rng.uniform(-0.1, 0.1, (N, 2))
    X = simulate(CODES[plant], x0, Ur, np.zeros((N, 2)), p, fp, T)
    Xd = X + 0.02 * rng.standard_normal(X.shape)
    if plant == "crane":
        Xd = np.tile(CRANE_REST, (N + 1, 1))
        Yd = np.array([output_map(PLANT_CRANE, xi, p, 2)[0] for xi in X])
        Yd += rng.uniform(-2e-3, 2e-3, Yd.shape)
    else:
        # the robot moves ~1 cm a step: small offsets keep its speeds away from zero
        spread = 1e-3 if plant == "mobile_robot" else 1e-2
        Yd = X[:, :ny] + spread * rng.standard_normal((N + 1, ny))
    D = 0.02 * rng.standard_normal((N, 2)) * (1e-2 if plant == "crane" else 1.0)
    return {"plant": CODES[plant], "x0": x0, "U0": np.clip(U0, lo, hi), "D": D, "p": p,
            "fp": fp, "T": T, "Yd": Yd, "Xd": Xd, "Ur": Ur, **w, "lo": lo, "hi": hi}


def _ours(problem: dict) -> tuple[np.ndarray, float, int]:
    P = problem
    U, status, _, _, _ = solve_ocp(
        P["plant"], METHOD_GAUSS_NEWTON, P["x0"], P["U0"], P["D"], P["p"], P["fp"], P["T"],
        P["Yd"], P["Xd"], P["Ur"], P["q"], P["s"], P["r"], P["qN"], P["sN"], P["pen"],
        P["lo"], P["hi"], 200, 1e-12, 1e-15, 1e-9,
    )
    return U, _cost(P, U), status


def _cost(P: dict, U: np.ndarray) -> float:
    return float(total_cost(P["plant"], P["x0"], np.ascontiguousarray(U),
                            *(P[k] for k in COST_KEYS)))


@pytest.mark.parametrize("plant", PLANTS)
def test_gauss_newton_reaches_ipopts_optimum(plant: str) -> None:
    P = _problem(plant, seed=11)
    res = solve_ipopt(P)
    assert res["success"], res["status"]
    assert res["defect"] < 1e-9
    # the NLP's objective is total_cost: the same cost function
    assert res["nlp_cost"] == pytest.approx(res["cost"], rel=1e-7)
    U, J, _ = _ours(P)
    assert np.isfinite(J)
    assert abs(J - res["cost"]) <= 1e-6 * abs(res["cost"])
    if plant in ("arm", "crane"):  # the penalties took part
        X = simulate(P["plant"], P["x0"], res["U"], P["D"], P["p"], P["fp"], P["T"])
        assert any(np.any(penalty_residuals(P["plant"], x, P["p"], P["pen"])[0] != 0.0)
                   for x in X)


@pytest.mark.parametrize("plant", PLANTS)
def test_gauss_newton_reaches_ipopts_optimum_with_active_bounds(plant: str) -> None:
    P = _problem(plant, seed=23)
    U_free = solve_ipopt(P)["U"]
    span = U_free.max(axis=0) - U_free.min(axis=0)
    P["lo"] = U_free.min(axis=0) + 0.25 * span
    P["hi"] = U_free.max(axis=0) - 0.25 * span
    P["U0"] = np.clip(P["U0"], P["lo"], P["hi"])
    res = solve_ipopt(P)
    assert res["success"], res["status"]
    tol = 1e-9 * (1.0 + np.abs(P["hi"] - P["lo"]))
    at_bound = (res["U"] <= P["lo"] + tol) | (res["U"] >= P["hi"] - tol)
    assert 1 <= at_bound.sum() < at_bound.size
    U, J, _ = _ours(P)
    assert abs(J - res["cost"]) <= 1e-6 * abs(res["cost"])
    ours_at_bound = (U <= P["lo"] + tol) | (U >= P["hi"] - tol)
    assert ours_at_bound.sum() >= 1


def test_nlp_is_built_once_per_structure() -> None:
    P = _problem("mobile_robot", seed=5)
    ref.clear_cache()
    first = solve_ipopt(P)
    n = len(ref._NLP_CACHE)
    Q = _problem("mobile_robot", seed=6)  # other data, same structure
    second = solve_ipopt(Q)
    assert len(ref._NLP_CACHE) == n == 1
    assert second["build_time"] == first["build_time"]
    assert second["solve_time"] > 0.0 and second["wall_time"] >= second["solve_time"] * 0.5
    solve_ipopt(_problem("mobile_robot", seed=5, N=4))  # another horizon: a new NLP
    assert len(ref._NLP_CACHE) == 2


def test_cold_start_reaches_the_same_optimum() -> None:
    P = _problem("arm", seed=2)
    warm = solve_ipopt(P)
    cold = solve_ipopt(P, warm_start=False)
    assert cold["cost"] == pytest.approx(warm["cost"], rel=1e-8)


# --------------------------------------------------------------------------- validation
def test_bad_problems_are_rejected() -> None:
    P = _problem("linear", seed=1)
    with pytest.raises(TypeError, match="dict"):
        solve_ipopt([P])
    with pytest.raises(ValueError, match="lacks"):
        solve_ipopt({k: v for k, v in P.items() if k != "Yd"})
    with pytest.raises(ValueError, match="Yd"):
        solve_ipopt({**P, "Yd": P["Yd"][:-1]})
    with pytest.raises(ValueError, match="plant"):
        solve_ipopt({**P, "plant": 9})
    with pytest.raises(TypeError, match="plant"):
        solve_ipopt({**P, "plant": "arm"})
    with pytest.raises(ValueError, match="lo <= hi"):
        solve_ipopt({**P, "lo": P["hi"] + 1.0})
    with pytest.raises(ValueError, match="finite"):
        solve_ipopt({**P, "x0": np.full(3, np.nan)})
    with pytest.raises(ValueError, match="T"):
        solve_ipopt({**P, "T": -0.1})
    with pytest.raises(ValueError, match="A.ravel"):
        solve_ipopt({**P, "p": P["p"][:-1]})
    arm = _problem("arm", seed=1)
    with pytest.raises(ValueError, match="nx=4"):
        solve_ipopt({**arm, "x0": arm["x0"][:3], "Xd": arm["Xd"][:, :3],
                     "s": arm["s"][:3], "sN": arm["sN"][:3]})
    with pytest.raises(ValueError, match="fp"):
        solve_ipopt({**arm, "fp": arm["fp"][:, :8]})


def test_bad_options_are_rejected() -> None:
    P = _problem("linear", seed=1)
    with pytest.raises(ValueError, match="tol"):
        solve_ipopt(P, tol=0.0)
    with pytest.raises(TypeError, match="max_iter"):
        solve_ipopt(P, max_iter=10.5)
    with pytest.raises(ValueError, match="max_iter"):
        solve_ipopt(P, max_iter=0)
    with pytest.raises(ValueError, match="print_level"):
        solve_ipopt(P, print_level=13)
    with pytest.raises(TypeError, match="warm_start"):
        solve_ipopt(P, warm_start="yes")
    with pytest.raises(ValueError, match="nx=3"):
        euler_step_function(PLANT_MOBILE_ROBOT, 4, 2, P["fp"])
    with pytest.raises(TypeError, match="plant"):
        euler_step_function("arm", 4, 2, P["fp"])

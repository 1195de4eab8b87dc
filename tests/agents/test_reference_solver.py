"""The CasADi/IPOPT reference problem is the compiled solver's problem: same prediction
model step for step, same optimum (with and without active input bounds).

IPOPT on the independently written CasADi form (:mod:`nmpc_gym.plants.casadi_forms`) is the
truth the compiled Gauss-Newton solver is checked against, for the paper's three plants
and for a linear test plant defined here with its own kernels and CasADi form (a
:class:`PlantSpec` passed to the solvers as it is: registering it would add it to every
test that runs over all registered plants).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
import pytest

from nmpc_gym.agents import reference_solver as ref
from nmpc_gym.agents.ocp import settings_for
from nmpc_gym.agents.records import PredictionModel, SolverOptions, problem_records
from nmpc_gym.agents.reference_solver import euler_step_function, solve_ipopt, symbolic_plant
from nmpc_gym.agents.solver import (
    METHOD_GAUSS_NEWTON,
    euler_step,
    ocp_plant,
    output_map,
    penalty_residuals,
    simulate,
    solve_ocp,
    total_cost,
)
from nmpc_gym.models.friction import LinearFrictionParams, linear_joint_friction, ts_joint_friction
from nmpc_gym.models.friction_files import load_shipped_neuro_fuzzy_friction
from nmpc_gym.plants.arm.model import ArmParams, default_arm_friction
from nmpc_gym.plants.casadi_forms import SymbolicPlant
from nmpc_gym.plants.crane.model import CraneModel, CraneParams
from nmpc_gym.plants.crane.params import default_winch_friction
from nmpc_gym.plants.mobile_robot.model import MobileRobotParams, default_drive_friction
from nmpc_gym.plants.parts import Estimation, Feedforward, Safety, Signal
from nmpc_gym.plants.spec import PlantSpec, get_plant
from tests.linear_plant import linear_kernels

# ------------------------------------------------------------------ a linear test plant
LINEAR_NX, LINEAR_NU, LINEAR_NY = 3, 2, 2
LINEAR = "linear"


def _linear_symbolic() -> SymbolicPlant:
    nx, nu = LINEAR_NX, LINEAR_NU

    def rhs(x, ud, p, friction):
        A = ca.reshape(p[: nx * nx], nx, nx).T  # row-major A.ravel()
        B = ca.reshape(p[nx * nx:], nu, nx).T
        return ca.mtimes(A, x) + ca.mtimes(B, ud)

    return SymbolicPlant("reference_test_linear", nx, nu, nx * nx + nx * nu, LINEAR_NY, 1, rhs,
                         track=lambda x, p: x[:LINEAR_NY],
                         penalty=lambda x, p, pen: ca.SX.zeros(1), n_friction=0)


@dataclass(frozen=True)
class _LinearParams:
    def as_array(self) -> np.ndarray:  # the matrices are drawn per test and passed in p
        return np.zeros(LINEAR_NX * LINEAR_NX + LINEAR_NX * LINEAR_NU)


LINEAR_SPEC = PlantSpec(
    name="reference_test_linear",
    params_cls=_LinearParams,
    states=tuple(Signal(n, "-") for n in ("a", "b", "c")),
    inputs=tuple(Signal(n, "-") for n in ("u1", "u2")),
    outputs=tuple(Signal(n, "-") for n in ("a", "b", "c")),
    tracked=tuple(Signal(n, "-") for n in ("a", "b")),
    u_low=(-5.0, -5.0), u_high=(5.0, 5.0),
    kernels=linear_kernels(),
    work_size=1, n_penalty=1,
    plant_friction=lambda: None, controller_friction=lambda: None,
    feedforward=Feedforward(
        lambda params, fk, fp, x0, rows, columns: np.zeros((len(rows), LINEAR_NU))),
    estimation=Estimation(lambda params, y, x_guess=None: np.asarray(y, dtype=np.float64)),
    safety=Safety(lambda params, x: np.zeros(LINEAR_NU)),
    symbolic=f"{__name__}:_linear_symbolic",
)

# ------------------------------------------------------------------------------ data
PLANTS = ("arm", "crane", "mobile_robot", LINEAR)


def _spec(plant: str) -> str | PlantSpec:
    """What a problem names as its plant: a registered name, or the test plant's spec."""
    return LINEAR_SPEC if plant == LINEAR else plant


CRANE_REST = CraneModel().rest_state((0.15, -0.3))


def _linear_matrices(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    A = 0.5 * rng.standard_normal((LINEAR_NX, LINEAR_NX)) - np.eye(LINEAR_NX)
    B = rng.standard_normal((LINEAR_NX, LINEAR_NU))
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
    return rng.standard_normal(LINEAR_NX)


def _random_input(plant: str, rng: np.random.Generator) -> np.ndarray:
    if plant == "arm":
        return rng.uniform(-60.0, 60.0, 2)
    if plant == "crane":
        return CraneModel().static_input(CRANE_REST) + rng.uniform(-2e-3, 2e-3, 2)
    if plant == "mobile_robot":
        return rng.uniform(-1.0, 1.0, 2)
    return rng.standard_normal(LINEAR_NU)


def _model_data(plant: str, rng: np.random.Generator,
                friction: str = "default") -> tuple[np.ndarray, np.ndarray, float]:
    """(p, fp, T) of ``plant``; ``friction``: "default" (smoothed, Gaussian Stribeck),
    "general" (exponent 1.5), "exact" (eps = 0). The friction kernel is the linear one."""
    if plant == LINEAR:
        A, B = _linear_matrices(rng)
        return np.concatenate([A.ravel(), B.ravel()]), \
            LinearFrictionParams.zero(LINEAR_NU).as_array(), 0.05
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
    F = euler_step_function(_spec(plant), fp)
    ocp = ocp_plant(_spec(plant))
    for _ in range(25):
        x = _random_state(plant, rng)
        u = _random_input(plant, rng)
        d = 0.1 * _random_input(plant, rng) if plant != "crane" else rng.uniform(-1e-3, 1e-3, 2)
        want = euler_step(ocp, x, u, d, PredictionModel(p, linear_joint_friction, fp, T))
        got = np.asarray(F(x, u, d, p, fp.ravel(), T)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12 * np.abs(want).max())


def test_casadi_step_covers_the_robot_friction_saturation() -> None:
    """Commands small enough that friction would reverse them are saturated to zero motion
    by both models."""
    rng = np.random.default_rng(3)
    p, fp, T = _model_data("mobile_robot", rng)
    F = euler_step_function("mobile_robot", fp)
    ocp = ocp_plant("mobile_robot")
    x = np.array([0.1, -0.2, 0.3])
    for u in (np.array([0.01, -0.02]), np.array([-0.015, 0.03]), np.array([0.5, 0.001])):
        want = euler_step(ocp, x, u, np.zeros(2),
                          PredictionModel(p, linear_joint_friction, fp, T))
        got = np.asarray(F(x, u, np.zeros(2), p, fp.ravel(), T)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("plant", ["arm", "crane"])
def test_casadi_tracked_output_and_penalty_equal_the_kernels(plant: str) -> None:
    """Tracked output and penalty residuals (active and inactive) of the CasADi form are
    the compiled kernels', for the crane converted from the sympy source."""
    rng = np.random.default_rng(5)
    sym = symbolic_plant(plant)
    x, p, pen = ca.SX.sym("x", sym.nx), ca.SX.sym("p", sym.n_params), ca.SX.sym("pen", 2)
    F = ca.Function("f", [x, p, pen], [sym.track(x, p), sym.penalty(x, p, pen)])
    p_num = _model_data(plant, rng)[0]
    ocp = ocp_plant(plant)
    active = 0
    for _ in range(20):
        xi = _random_state(plant, rng)
        if plant == "arm":
            pen_num = np.array([1e3, rng.uniform(0.0, 3.0)])
        else:
            margin = (xi[0] ** 2 + xi[1] ** 2) / CraneParams().l ** 2
            pen_num = np.array([1e4, margin + rng.uniform(-0.02, 0.02)])
        y, r = (np.asarray(v).ravel() for v in F(xi, p_num, pen_num))
        np.testing.assert_allclose(y, output_map(ocp, xi, p_num, 2)[0], rtol=1e-12,
                                   atol=1e-14)
        want = penalty_residuals(ocp, xi, p_num, pen_num)[0]
        np.testing.assert_allclose(r, want, rtol=1e-12, atol=1e-14)
        active += np.any(want != 0.0)
    assert 0 < active < 20


def test_crane_symbols_are_in_the_kernels_parameter_order() -> None:
    """The generated crane module indexes ``p`` in the order of the sympy symbols."""
    from nmpc_gym.plants.crane.equations import PARAM_NAMES, STATE_NAMES
    from nmpc_gym.plants.crane.model import CRANE_SPEC
    from nmpc_gym.plants.crane.params import CRANE_PARAM_ORDER

    assert PARAM_NAMES == CRANE_PARAM_ORDER
    assert STATE_NAMES == CRANE_SPEC.state_names


# --------------------------------------------------------------------------- optimum
def _problem(plant: str, seed: int, N: int = 6) -> dict:
    """A random small OCP of ``plant`` near a realistic operating point (penalties of the
    arm and the crane active), as ``NMPCPolicy.problem_data`` records it."""
    rng = np.random.default_rng(seed)
    p, fp, T = _model_data(plant, rng)
    ocp = ocp_plant(_spec(plant))
    if plant == LINEAR:
        ny = LINEAR_NY
        w = {"q": np.array([10.0, 5.0]), "qN": np.array([20.0, 10.0]),
             "s": np.array([0.0, 0.0, 1.0]), "sN": np.array([0.0, 0.0, 2.0]),
             "r": np.array([0.1, 0.2]), "pen": np.array([0.0, 0.0])}
    else:
        w = settings_for(plant).arrays()
        ny = w["q"].shape[0]
    spec = get_plant(_spec(plant))
    lo, hi = np.array(spec.u_low), np.array(spec.u_high)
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
    fk = linear_joint_friction
    X = simulate(ocp, x0, Ur, np.zeros((N, 2)), PredictionModel(p, fk, fp, T))
    Xd = X + 0.02 * rng.standard_normal(X.shape)
    if plant == "crane":
        Xd = np.tile(CRANE_REST, (N + 1, 1))
        Yd = np.array([output_map(ocp, xi, p, 2)[0] for xi in X])
        Yd += rng.uniform(-2e-3, 2e-3, Yd.shape)
    else:
        # the robot moves ~1 cm a step: small offsets keep its speeds away from zero
        spread = 1e-3 if plant == "mobile_robot" else 1e-2
        Yd = X[:, :ny] + spread * rng.standard_normal((N + 1, ny))
    D = 0.02 * rng.standard_normal((N, 2)) * (1e-2 if plant == "crane" else 1.0)
    return {"plant": _spec(plant), "x0": x0, "U0": np.clip(U0, lo, hi), "D": D, "p": p, "fk": fk,
            "fp": fp, "T": T, "Yd": Yd, "Xd": Xd, "Ur": Ur, **w, "lo": lo, "hi": hi}


def _ours(problem: dict) -> tuple[np.ndarray, float, int]:
    P = problem
    U, status, _, _, _ = solve_ocp(
        ocp_plant(P["plant"]), P["x0"], P["U0"], P["D"], *problem_records(P),
        SolverOptions(METHOD_GAUSS_NEWTON, 200, 1e-12, 1e-15, 1e-9),
    )
    return U, _cost(P, U), status


def _cost(P: dict, U: np.ndarray) -> float:
    model, ref, weights, _ = problem_records(P)
    return float(total_cost(ocp_plant(P["plant"]), P["x0"], np.ascontiguousarray(U), P["D"],
                            model, ref, weights))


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
        ocp = ocp_plant(plant)
        X = simulate(ocp, P["x0"], res["U"], P["D"], problem_records(P)[0])
        assert any(np.any(penalty_residuals(ocp, x, P["p"], P["pen"])[0] != 0.0) for x in X)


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


def test_exact_friction_switch_reaches_ipopts_optimum() -> None:
    """The exact step of eq. (17) (eps = 0) in the NLP too, away from zero speed."""
    P = _problem("arm", seed=4)
    P["fp"] = _model_data("arm", np.random.default_rng(0), "exact")[1]
    res = solve_ipopt(P)
    assert res["success"], res["status"]
    _, J, _ = _ours(P)
    assert abs(J - res["cost"]) <= 1e-6 * abs(res["cost"])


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
    P = _problem(LINEAR, seed=1)
    with pytest.raises(TypeError, match="dict"):
        solve_ipopt([P])
    with pytest.raises(ValueError, match="lacks"):
        solve_ipopt({k: v for k, v in P.items() if k != "Yd"})
    with pytest.raises(ValueError, match="lacks.*fk"):
        solve_ipopt({k: v for k, v in P.items() if k != "fk"})
    with pytest.raises(ValueError, match="Yd"):
        solve_ipopt({**P, "Yd": P["Yd"][:-1]})
    with pytest.raises(ValueError, match="unknown plant"):
        solve_ipopt({**P, "plant": "no_such_plant"})
    with pytest.raises(TypeError, match="plant"):
        solve_ipopt({**P, "plant": 2})
    with pytest.raises(ValueError, match="lo <= hi"):
        solve_ipopt({**P, "lo": P["hi"] + 1.0})
    with pytest.raises(ValueError, match="finite"):
        solve_ipopt({**P, "x0": np.full(3, np.nan)})
    with pytest.raises(ValueError, match="T"):
        solve_ipopt({**P, "T": -0.1})
    with pytest.raises(ValueError, match=r"'p'.*\(15,\)"):
        solve_ipopt({**P, "p": P["p"][:-1]})
    with pytest.raises(ValueError, match="ny=3"):
        solve_ipopt({**P, "q": np.ones(3), "qN": np.ones(3), "Yd": np.zeros((7, 3))})
    arm = _problem("arm", seed=1)
    with pytest.raises(ValueError, match="nx=4"):
        solve_ipopt({**arm, "x0": arm["x0"][:3], "Xd": arm["Xd"][:, :3],
                     "s": arm["s"][:3], "sN": arm["sN"][:3]})
    with pytest.raises(ValueError, match="fp"):
        solve_ipopt({**arm, "fp": arm["fp"][:, :8]})
    with pytest.raises(ValueError, match="2 friction rows"):
        solve_ipopt({**arm, "fp": arm["fp"][:1]})


def test_only_the_linear_friction_model_is_supported() -> None:
    arm = _problem("arm", seed=1)
    ts = load_shipped_neuro_fuzzy_friction()
    assert ts.kernel is ts_joint_friction
    with pytest.raises(ValueError, match="Takagi-Sugeno"):
        solve_ipopt({**arm, "fk": ts.kernel, "fp": ts.as_array()})
    with pytest.raises(ValueError, match="linear_joint_friction"):
        solve_ipopt({**arm, "fk": None})
    # a Takagi-Sugeno array behind the linear kernel is caught by its marker column
    with pytest.raises(ValueError, match="v_s > 0"):
        solve_ipopt({**arm, "fp": ts.as_array()})


def test_plant_without_a_casadi_form_is_rejected() -> None:
    P = _problem(LINEAR, seed=1)
    bare = replace(LINEAR_SPEC, name="reference_test_bare", symbolic=None)
    with pytest.raises(ValueError, match="no CasADi form"):
        solve_ipopt({**P, "plant": bare})
    with pytest.raises(ValueError, match="no CasADi form"):
        euler_step_function(bare, P["fp"])
    wrong = replace(LINEAR_SPEC, name="reference_test_wrong", symbolic=f"{__name__}:nothing")
    with pytest.raises(ValueError, match="no function"):
        solve_ipopt({**P, "plant": wrong})
    # a CasADi form whose sizes are not the spec's
    other = replace(LINEAR_SPEC, name="reference_test_other",
                    symbolic="nmpc_gym.plants.casadi_forms:arm")
    with pytest.raises(ValueError, match="nx=4, the spec 3"):
        solve_ipopt({**P, "plant": other})


def test_bad_options_are_rejected() -> None:
    P = _problem(LINEAR, seed=1)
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
    with pytest.raises(TypeError, match="plant"):
        euler_step_function(2, P["fp"])
    with pytest.raises(ValueError, match="fp"):
        euler_step_function("arm", P["fp"][:, :8])

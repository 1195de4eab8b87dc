"""The plant descriptions (:mod:`nmpc_gym.plants.spec`): every registered plant's kernels
against finite differences, an independent RK4 and the documented physics; the registry.

Independent truth: central differences of the kernels' own values for every Jacobian, RK4
written out here on the ``rhs`` kernel for ``step``, and the friction torque from the
regressor of eq. (18) (linear models) or the Takagi-Sugeno formula in numpy
(``tests.helpers``), never the compiled friction kernels.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from nmpc_gym.models.friction import (
    LinearFrictionParams,
    TakagiSugenoFriction,
    friction_arrays,
    regressor,
)
from nmpc_gym.plants.arm.model import ARM_SPEC, ArmModel
from nmpc_gym.plants.crane.dynamics import crane_f
from nmpc_gym.plants.crane.model import CRANE_SPEC, CraneModel
from nmpc_gym.plants.mobile_robot.model import MOBILE_ROBOT_SPEC
from nmpc_gym.plants.parts import Estimation, Safety, Signal, Signals
from nmpc_gym.plants.spec import (
    DEFAULT,
    PlantKernels,
    PlantSpec,
    get_plant,
    param_index,
    plant_names,
    register_plant,
)
from tests.helpers import (
    central_difference_jacobian,
    random_takagi_sugeno,
    takagi_sugeno_torque,
)

PAPER_PLANTS = ("arm", "crane", "mobile_robot")

# The example user plant (examples/pendulum.py) registers itself on import; imported here,
# so that the tests parametrised over plant_names() see the same plants whatever test
# module was collected before this one.
ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
try:
    import examples.pendulum  # noqa: F401
except ImportError:  # not a checkout with the examples: the shipped plants only
    pass


# --------------------------------------------------------------------------------------
# per-plant test data (physical states and inputs; the penalty settings that activate it)
# --------------------------------------------------------------------------------------
def _arm_samples(rng, n):
    out = []
    while len(out) < n:
        x = rng.uniform([-np.pi, -np.pi, -3.0, -3.0], [np.pi, np.pi, 3.0, 3.0])
        if np.min(np.abs(x[2:])) < 0.05:  # keep clear of the friction switch
            continue
        out.append((x, rng.uniform([-150.0, -75.0], [150.0, 75.0])))
    return out


def _crane_samples(rng, n):
    model = CraneModel()
    out = []
    while len(out) < n:
        xz = rng.uniform([0.11, -0.42], [0.18, -0.05])
        rest = model.rest_state(xz)
        x = rest.copy()
        x[:3] += rng.uniform(-0.003, 0.003, 3)
        x[3:] = rng.choice([-1.0, 1.0], 3) * rng.uniform(0.005, 0.05, 3)
        u = model.static_input(rest) * rng.uniform(0.9, 1.1, 2)
        if model.check_state(x, u) is None:
            out.append((x, u))
    return out


def _robot_samples(rng, n):
    out = []
    for _ in range(n):
        x = rng.uniform([-2.0, -2.0, -np.pi], [2.0, 2.0, np.pi])
        # commands well above the friction levels (no saturation kink nearby)
        u = rng.choice([-1.0, 1.0], 2) * rng.uniform([0.2, 0.3], [0.9, 1.8])
        out.append((x, u))
    return out


def _pendulum_samples(rng, n):
    """Angles all round, speeds clear of the friction switch (smoothing 0.01-0.05 rad/s),
    torques within the motor's +-10 N*m."""
    out = []
    for _ in range(n):
        omega = rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 5.0)
        out.append((np.array([rng.uniform(-np.pi, np.pi), omega]), rng.uniform(-10.0, 10.0, 1)))
    return out


SAMPLES = {"arm": _arm_samples, "crane": _crane_samples, "mobile_robot": _robot_samples,
           "pendulum": _pendulum_samples}
#: ``pen = (weight, limit)`` that makes the state penalty active at some of the samples
#: (None: the plant has no state penalty).
ACTIVE_PENALTY = {"arm": (1e3, 1.5), "crane": (1e4, 0.5), "mobile_robot": None,
                  "pendulum": (1e2, 2.0)}


def samples(name, n=6, seed=0):
    if name not in SAMPLES:
        pytest.skip(f"no physical-state sampler for the plant {name!r} in this test")
    return SAMPLES[name](np.random.default_rng(seed), n)


def friction_models(spec):
    """The friction models the kernels are tested with: the plant's and the controller's
    defaults and a Takagi-Sugeno model (the kernel is chosen by the model's type)."""
    scale = {"arm": 1.0, "crane": 1e-3, "mobile_robot": 0.01, "pendulum": 0.1}.get(spec.name,
                                                                                   1.0)
    models = {
        "plant": spec.friction_for(DEFAULT, role="plant"),
        "controller": spec.friction_for(DEFAULT, role="controller"),
        "takagi_sugeno": random_takagi_sugeno(seed=1, n_joints=spec.nu, scale=scale, odd=True),
    }
    return {k: v for k, v in models.items() if v is not None}


def friction_value(model, v):
    """Friction torque of ``model`` at ``v`` without the compiled kernels."""
    if model is None:
        return np.zeros_like(np.asarray(v, dtype=np.float64))
    if isinstance(model, LinearFrictionParams):
        return (regressor(np.asarray(v, dtype=np.float64), model) * model.theta()).sum(-1)
    assert isinstance(model, TakagiSugenoFriction)
    return takagi_sugeno_torque(model, v)


def rhs(spec, x, ud, p, fk, fp):
    f = np.empty(spec.nx)
    spec.kernels.rhs(x, ud, p, fk, fp, np.zeros(max(spec.work_size, 1)), f)
    return f


def rhs_jac(spec, x, ud, p, fk, fp):
    f = np.empty(spec.nx)
    Fx = np.full((spec.nx, spec.nx), np.nan)
    Fu = np.full((spec.nx, spec.nu), np.nan)
    spec.kernels.rhs_jac(x, ud, p, fk, fp, np.zeros(max(spec.work_size, 1)), f, Fx, Fu)
    return f, Fx, Fu


def check_jacobian(J, fun, z, rtol=1e-6):
    fd = central_difference_jacobian(fun, z)
    np.testing.assert_allclose(J, fd, rtol=rtol, atol=1e-7 * max(np.abs(fd).max(), 1e-12))


# --------------------------------------------------------------------------------------
# the kernels
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", plant_names())
def test_rhs_jac_matches_central_differences_of_rhs(name):
    spec = get_plant(name)
    p = spec.params_cls().as_array()
    for label, model in friction_models(spec).items():
        fk, fp = friction_arrays(model)
        for x, u in samples(name, seed=1):
            f, Fx, Fu = rhs_jac(spec, x, u, p, fk, fp)
            # the same dynamics (written in another order: equal to rounding)
            np.testing.assert_allclose(f, rhs(spec, x, u, p, fk, fp), rtol=1e-13, atol=1e-15,
                                       err_msg=label)
            check_jacobian(Fx, lambda z, u=u, fk=fk, fp=fp: rhs(spec, z, u, p, fk, fp), x)
            check_jacobian(Fu, lambda w, x=x, fk=fk, fp=fp: rhs(spec, x, w, p, fk, fp), u)


def _independent_rhs(name, x, ud, params, model):
    """The documented plant dynamics with friction, from the frictionless models and the
    friction law written out (module docstrings of the plants)."""
    if name == "arm":
        return ArmModel(params).f(x, ud - friction_value(model, x[2:]))
    if name == "crane":
        omega = np.array([x[3] / params.rho1, (x[4] + x[5]) / params.rho2])
        return crane_f(x, ud + friction_value(model, omega), params.as_array())
    if name == "mobile_robot":
        h = friction_value(model, ud)
        realised = ud - np.clip(h, np.minimum(0.0, ud), np.maximum(0.0, ud))
        return np.array([realised[0] * np.cos(x[2]), realised[0] * np.sin(x[2]), realised[1]])
    pytest.skip(f"no independent model of the plant {name!r} in this test")


@pytest.mark.parametrize("name", PAPER_PLANTS)
def test_rhs_is_the_documented_plant_with_its_friction(name):
    spec = get_plant(name)
    params = spec.params_cls()
    p = params.as_array()
    for label, model in friction_models(spec).items():
        fk, fp = friction_arrays(model)
        for x, u in samples(name, seed=2):
            np.testing.assert_allclose(
                rhs(spec, x, u, p, fk, fp), _independent_rhs(name, x, u, params, model),
                rtol=1e-10, atol=1e-12, err_msg=label,
            )


@pytest.mark.parametrize("name", PAPER_PLANTS)
def test_friction_acting_is_the_models_friction(name):
    spec = get_plant(name)
    params = spec.params_cls()
    p = params.as_array()
    for model in friction_models(spec).values():
        fk, fp = friction_arrays(model)
        for x, u in samples(name, seed=3):
            out = np.empty(spec.nu)
            spec.kernels.friction_acting(x, u, p, fk, fp, out)
            if name == "arm":
                expect = friction_value(model, x[2:])
            elif name == "crane":
                expect = friction_value(model, [x[3] / params.rho1,
                                                (x[4] + x[5]) / params.rho2])
            else:  # the speed the drives lose (never more than commanded)
                h = friction_value(model, u)
                expect = np.clip(h, np.minimum(0.0, u), np.maximum(0.0, u))
            np.testing.assert_allclose(out, expect, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("name", plant_names())
def test_step_is_rk4_on_rhs(name):
    spec = get_plant(name)
    p = spec.params_cls().as_array()
    for model in friction_models(spec).values():
        fk, fp = friction_arrays(model)
        for x, u in samples(name, n=3, seed=4):
            dt, n = 0.01, 3
            h = dt / n
            xr = x.copy()
            for _ in range(n):
                k1 = rhs(spec, xr, u, p, fk, fp)
                k2 = rhs(spec, xr + 0.5 * h * k1, u, p, fk, fp)
                k3 = rhs(spec, xr + 0.5 * h * k2, u, p, fk, fp)
                k4 = rhs(spec, xr + h * k3, u, p, fk, fp)
                xr = xr + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            xn = spec.kernels.step(x, u, p, fk, fp, dt, n)
            np.testing.assert_allclose(xn, xr, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", plant_names())
def test_track_and_measure_jacobians_match_central_differences(name):
    spec = get_plant(name)
    p = spec.params_cls().as_array()
    w = np.zeros(max(spec.work_size, 1))

    def track(x):
        y = np.empty(spec.n_tracked)
        C = np.full((spec.n_tracked, spec.nx), np.nan)
        spec.kernels.track(x, p, w, y, C)
        return y, C

    def measure(x):
        y = np.empty(spec.ny)
        H = np.full((spec.ny, spec.nx), np.nan)
        spec.kernels.measure(x, p, y, H)
        return y, H

    for x, _ in samples(name, seed=5):
        check_jacobian(track(x)[1], lambda z: track(z)[0], x)
        check_jacobian(measure(x)[1], lambda z: measure(z)[0], x)


@pytest.mark.parametrize("name", PAPER_PLANTS)
def test_track_and_measure_are_the_documented_outputs(name):
    spec = get_plant(name)
    params = spec.params_cls()
    p = params.as_array()
    w = np.zeros(max(spec.work_size, 1))
    for x, _ in samples(name, seed=6):
        y = np.empty(spec.n_tracked)
        spec.kernels.track(x, p, w, y, np.empty((spec.n_tracked, spec.nx)))
        ym = np.empty(spec.ny)
        spec.kernels.measure(x, p, ym, np.empty((spec.ny, spec.nx)))
        if name == "arm":
            np.testing.assert_array_equal(y, x[:2])
            np.testing.assert_array_equal(ym, x[:2])
        elif name == "crane":
            model = CraneModel(params)
            np.testing.assert_allclose(y, model.load_position(x), rtol=1e-13)
            np.testing.assert_allclose(ym, [x[0], x[1] + x[2], x[3], x[4] + x[5]], rtol=1e-15)
        else:
            np.testing.assert_array_equal(y, x[:2])
            np.testing.assert_array_equal(ym, x)


@pytest.mark.parametrize("name", plant_names())
def test_penalty_jacobian_matches_central_differences_where_active(name):
    spec = get_plant(name)
    p = spec.params_cls().as_array()
    w = np.zeros(max(spec.work_size, 1))
    pen = ACTIVE_PENALTY.get(name)

    def penalty(x, pen):
        r = np.full(spec.n_penalty, np.nan)
        J = np.full((spec.n_penalty, spec.nx), np.nan)
        spec.kernels.penalty(x, p, np.asarray(pen, dtype=np.float64), w, r, J)
        return r, J

    states = [x for x, _ in samples(name, n=12, seed=7)]
    if pen is None:  # no state penalty: zero residuals whatever the weight
        for x in states:
            r, J = penalty(x, (1e3, 0.0))
            assert not r.any() and not J.any()
        return
    active = 0
    for x in states:
        r, J = penalty(x, pen)
        # a zero weight switches the penalty off
        r0, J0 = penalty(x, (0.0, pen[1]))
        assert not r0.any() and not J0.any()
        if not r.any():
            continue
        active += 1
        check_jacobian(J, lambda z: penalty(z, pen)[0], x)
    assert active >= 2, "the penalty must be active at some samples"


def test_penalties_are_the_documented_residuals():
    """Arm: joint speeds beyond the limit, ``sqrt(w) (|dq| - lim) sign(dq)``; crane: the
    pushing-rope margin ``sqrt(w) ((L1^2 + L2^2) / l^2 - lim)`` beyond zero."""
    w = np.zeros(max(ARM_SPEC.work_size, CRANE_SPEC.work_size))
    r, J = np.empty(2), np.empty((2, 4))
    x = np.array([0.1, 0.2, 3.0, -0.5])
    ARM_SPEC.kernels.penalty(x, ARM_SPEC.params_cls().as_array(), np.array([4.0, 2.0]), w, r, J)
    np.testing.assert_allclose(r, [2.0 * (3.0 - 2.0), 0.0])
    params = CRANE_SPEC.params_cls()
    x = CraneModel(params).rest_state((0.15, -0.3))
    r, J = np.empty(1), np.empty((1, 6))
    CRANE_SPEC.kernels.penalty(x, params.as_array(), np.array([9.0, 0.5]), w, r, J)
    margin = (x[0] ** 2 + x[1] ** 2) / params.l**2
    assert margin > 0.5
    np.testing.assert_allclose(r, [3.0 * (margin - 0.5)], rtol=1e-13)
    CRANE_SPEC.kernels.penalty(x, params.as_array(), np.array([9.0, margin + 0.01]), w, r, J)
    assert r[0] == 0.0 and not J.any()


@pytest.mark.parametrize("name", PAPER_PLANTS)
def test_status_accepts_physical_states(name):
    spec = get_plant(name)
    p = spec.params_cls().as_array()
    fk, fp = friction_arrays(spec.friction_for(DEFAULT, role="plant"))
    limits = {"arm": (8.0,), "crane": (-1.0, 1.0, -1.0, 1.0), "mobile_robot": (0.0,)}[name]
    for x, u in samples(name, seed=8):
        assert spec.kernels.status(x, u, p, fk, fp, np.array(limits, dtype=np.float64)) == 0
    if name == "arm":
        fast = np.array([0.0, 0.0, 9.0, 0.0])
        code = spec.kernels.status(fast, np.zeros(2), p, fk, fp, np.array([8.0]))
        assert spec.safety.termination_reasons[code - 1] == "joint_speed_limit"
    if name == "crane":
        l_ = spec.params_cls().l
        bad = np.array([0.2, 0.3, 0.3, 0.0, 0.0, 0.0])  # L1^2 + L2^2 > l^2
        assert 0.2**2 + 0.3**2 > l_**2
        code = spec.kernels.status(bad, np.zeros(2), p, fk, fp, np.array(limits, float))
        assert spec.safety.termination_reasons[code - 1] == "rope_pushing"


# --------------------------------------------------------------------------------------
# the description's consistency
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", plant_names())
def test_spec_sizes_and_names_are_consistent(name):
    from nmpc_gym.agents.estimation import default_settings, make_estimator
    from nmpc_gym.agents.ocp import settings_for

    spec = get_plant(name)
    assert spec.name == name and get_plant(spec) is spec
    assert (spec.nx, spec.nu, spec.ny, spec.n_tracked) == (
        len(spec.state_names), len(spec.input_names), len(spec.output_names),
        len(spec.tracked_names),
    )
    for group, names in ((spec.states, spec.state_names), (spec.inputs, spec.input_names),
                         (spec.outputs, spec.output_names), (spec.tracked, spec.tracked_names)):
        assert isinstance(group, Signals) and group.names == names
        assert len(group.units) == len(names) and len(set(names)) == len(names)
        assert all(isinstance(u, str) and u for u in group.units)
    assert len(spec.u_low) == len(spec.u_high) == spec.nu
    assert all(lo < hi for lo, hi in zip(spec.u_low, spec.u_high))
    reasons = spec.safety.termination_reasons
    assert len(set(reasons)) == len(reasons)
    assert len(spec.safety.state_bounds) == spec.nx
    assert isinstance(spec.kernels, PlantKernels)
    params = spec.params_cls()
    assert param_index(spec.params_cls) == {
        f.name: i for i, f in enumerate(dataclasses.fields(spec.params_cls))
    }
    p = params.as_array()
    assert p.dtype == np.float64 and p.shape == (len(param_index(spec.params_cls)),)
    np.testing.assert_array_equal(
        p, [getattr(params, f) for f in param_index(spec.params_cls)]
    )
    for role in ("plant", "controller"):
        model = spec.friction_for(DEFAULT, role=role)
        assert model is None or model.n_joints == spec.nu
    assert spec.friction_for(None) is None
    x, _ = samples(name, n=1)[0]
    assert np.asarray(spec.safety.safe_input(params, x)).shape == (spec.nu,)
    # the documented defaults fit the plant's sizes (validated on construction)
    s = settings_for(spec)
    assert (s.nx, s.nu, s.ny) == (spec.nx, spec.nu, spec.n_tracked)
    try:
        est_settings = default_settings(spec)
    except ValueError:  # the plant declares no estimator defaults
        est_settings = None
    if est_settings is not None:
        est = make_estimator(spec, 0.01, settings=est_settings)
        assert est.model.nx == spec.nx and est.dim_y == spec.ny
    assert spec.n_penalty >= 0 and spec.work_size >= 0


def test_the_paper_plants_are_registered_under_their_names():
    assert set(PAPER_PLANTS) <= set(plant_names())
    assert get_plant("arm") is ARM_SPEC
    assert get_plant("crane") is CRANE_SPEC
    assert get_plant("mobile_robot") is MOBILE_ROBOT_SPEC
    assert [get_plant(n).name for n in plant_names()] == list(plant_names())


def test_register_plant_rejects_a_different_spec_under_a_taken_name():
    other = dataclasses.replace(ARM_SPEC, description="another arm")
    assert other is not ARM_SPEC and other.name == "arm"
    with pytest.raises(ValueError, match="already registered as 'arm'"):
        register_plant(other)
    assert get_plant("arm") is ARM_SPEC  # the registry is unchanged
    assert register_plant(ARM_SPEC) is ARM_SPEC  # the same object again: a no-op
    with pytest.raises(TypeError, match="PlantSpec"):
        register_plant("arm")


def test_get_plant_unknown_name_names_the_registered_ones():
    with pytest.raises(ValueError, match="unknown plant 'boat'") as info:
        get_plant("boat")
    for name in plant_names():
        assert repr(name) in str(info.value)
    with pytest.raises(TypeError, match="string"):
        get_plant(3)


@pytest.mark.parametrize(
    "change, exc, match",
    [
        (dict(name="my arm"), ValueError, "identifier"),
        (dict(states=(Signal("q1", "rad"), Signal("q1", "rad/s"))), ValueError,
         r"states: .*repeat a name"),
        (dict(states=("q1", "q2")), TypeError, "Signal"),
        (dict(safety=Safety(ARM_SPEC.safety.safe_input, state_bounds=(1.0,))), ValueError,
         "one bound per state"),
        (dict(estimation=Estimation(ARM_SPEC.estimation.estimate_state,
                                    guess_columns=("q1",))), ValueError, "one column per"),
        (dict(feedforward=None), TypeError, "Feedforward"),
        (dict(u_low=(-1.0,)), ValueError, "u_low and u_high"),
        (dict(u_high=(-300.0, 100.0)), ValueError, "u_high > u_low"),
        (dict(u_high=(math.inf, 100.0)), ValueError, "finite"),
        (dict(work_size=-1), ValueError, "work_size"),
        (dict(kernels=(1, 2)), TypeError, "PlantKernels"),
        (dict(inputs="tau"), TypeError, "tuple of Signal"),
        (dict(kernels=ARM_SPEC.kernels._replace(status=None)), TypeError,
         "kernels.status must be a numba-compiled"),
    ],
)
def test_plant_spec_validates_its_fields(change, exc, match):
    with pytest.raises(exc, match=match):
        dataclasses.replace(ARM_SPEC, **change)


def test_friction_for_resolves_default_none_and_models():
    spec = ARM_SPEC
    assert spec.friction_for(DEFAULT) == spec.controller_friction()
    assert spec.friction_for(DEFAULT, role="plant") == spec.plant_friction()
    assert spec.friction_for(DEFAULT) != spec.friction_for(DEFAULT, role="plant")
    assert spec.friction_for(None) is None
    ts = random_takagi_sugeno(n_joints=2)
    assert spec.friction_for(ts) is ts
    with pytest.raises(ValueError, match="2 joints"):
        spec.friction_for(LinearFrictionParams.zero(3))
    with pytest.raises(TypeError, match="TakagiSugenoFriction"):
        spec.friction_for(True)
    assert isinstance(PlantSpec, type) and repr(DEFAULT) == "DEFAULT"


def test_the_crane_fused_observe_kernel_equals_its_parts():
    """_crane_observe (one pass sharing the kinematics) against the default observe_parts
    built from the crane's status, track, measure and friction kernels."""
    from nmpc_gym.models.friction import friction_arrays
    from nmpc_gym.plants.crane.model import CRANE_SPEC, CraneModel, CraneParams
    from nmpc_gym.plants.spec import observe_parts

    k = CRANE_SPEC.kernels
    p = CraneParams().as_array()
    fk, fp = friction_arrays(CRANE_SPEC.plant_friction())
    limits = np.array([0.07, 0.22, -0.48, 0.03])
    rng = np.random.default_rng(3)
    model = CraneModel()
    for _ in range(20):
        x = model.rest_state([rng.uniform(0.11, 0.18), rng.uniform(-0.4, -0.05)])
        x[3:] = rng.normal(scale=0.05, size=3)
        ud = model.static_input(x) + rng.normal(scale=5e-3, size=2)
        got = [np.empty(2), np.empty((2, 6)), np.empty(4), np.empty((4, 6)), np.empty(2)]
        want = [np.empty(2), np.empty((2, 6)), np.empty(4), np.empty((4, 6)), np.empty(2)]
        c1 = k.observe(k, x, ud, p, fk, fp, limits, np.zeros(65), got[0], got[1], got[2],
                       got[3], got[4])
        c2 = observe_parts(k, x, ud, p, fk, fp, limits, np.zeros(65), want[0], want[1],
                           want[2], want[3], want[4])
        assert c1 == c2
        for i in (0, 2, 4):  # the env reads yt, ym, fr (not the Jacobians)
            np.testing.assert_allclose(got[i], want[i], rtol=1e-12, atol=1e-14)

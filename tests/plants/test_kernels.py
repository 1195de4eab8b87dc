"""The generic compiled RK4 step (:func:`nmpc_gym.plants.kernels.rk4_step`).

Independent truth: RK4 written out in numpy here, on the pendulum's equation of motion
(friction from the regressor of eq. 18, not the compiled kernel) and on the arm's ``rhs``
kernel; the plants' hand-written scalar RK4 steps (the arm's, the crane's, and the
pendulum's as it was before the generic step replaced it, kept here); and numba's on-disk
cache, read back by a second process.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from nmpc_gym.models.friction import friction_arrays, regressor
from nmpc_gym.plants.arm.model import ARM_SPEC, _arm_rhs, arm_plant_step
from nmpc_gym.plants.crane.model import (
    CRANE_SPEC,
    CRANE_WORK,
    CraneModel,
    crane_plant_rhs_into,
    crane_plant_step,
)
from nmpc_gym.plants.kernels import rk4_step
from nmpc_gym.plants.spec import PlantKernels

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.helpers import numpy_rk4  # noqa: E402

pendulum = pytest.importorskip("examples.pendulum")


def pendulum_f(params, model, u):
    """``J ddtheta = u - h_f(omega) - m g l sin(theta)`` (the example's docstring), the
    friction from the regressor of eq. (18)."""
    J = params.m * params.l**2 + params.J0

    def f(x):
        h = float((regressor(np.array([x[1]]), model) * model.theta()).sum())
        return np.array([x[1], (u - h - params.m * params.g * params.l * math.sin(x[0])) / J])

    return f


@njit(cache=True)
def _pendulum_accel(th, om, u, p, fk, fp):
    m, length, j0, g = p[0], p[1], p[2], p[3]
    h = fk(om, fp, 0)[0]
    return (u - h - m * g * length * math.sin(th)) / (m * length * length + j0)


@njit(cache=True)
def handwritten_pendulum_step(x, ud, p, fk, fp, dt, n_sub):
    """The pendulum's RK4 step as the example wrote it by hand, in scalars."""
    th, om = x[0], x[1]
    h = dt / n_sub
    u = ud[0]
    for _ in range(n_sub):
        k1t, k1o = om, _pendulum_accel(th, om, u, p, fk, fp)
        k2t = om + 0.5 * h * k1o
        k2o = _pendulum_accel(th + 0.5 * h * k1t, om + 0.5 * h * k1o, u, p, fk, fp)
        k3t = om + 0.5 * h * k2o
        k3o = _pendulum_accel(th + 0.5 * h * k2t, om + 0.5 * h * k2o, u, p, fk, fp)
        k4t, k4o = om + h * k3o, _pendulum_accel(th + h * k3t, om + h * k3o, u, p, fk, fp)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        om += h / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
    out = np.empty(2)
    out[0], out[1] = th, om
    return out


def _pendulum_cases(seed=0, n=8):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.array([rng.uniform(-np.pi, np.pi), rng.choice([-1, 1]) * rng.uniform(0.3, 5.0)])
        yield x, rng.uniform(-10.0, 10.0, 1)


def test_the_pendulum_gets_the_generic_step():
    spec = pendulum.PENDULUM_SPEC
    assert spec.kernels.step is rk4_step(pendulum.pendulum_rhs, spec.work_size)
    assert not hasattr(pendulum, "pendulum_step")  # the example writes none


@pytest.mark.parametrize("n_sub", [1, 4])
def test_generic_step_is_numpy_rk4_on_the_pendulum_equation(n_sub):
    params = pendulum.PendulumParams()
    p = params.as_array()
    step = pendulum.PENDULUM_SPEC.kernels.step
    for model in (pendulum.pivot_friction(), pendulum.pivot_friction(0.05)):
        fk, fp = friction_arrays(model)
        for x, u in _pendulum_cases():
            x_before = x.copy()
            got = step(x, u, p, fk, fp, 0.02, n_sub)
            np.testing.assert_array_equal(x, x_before)  # the state is not changed
            want = numpy_rk4(pendulum_f(params, model, u[0]), x, 0.02, n_sub)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_generic_step_equals_the_pendulums_hand_written_step():
    p = pendulum.PendulumParams().as_array()
    step = pendulum.PENDULUM_SPEC.kernels.step
    fk, fp = friction_arrays(pendulum.pivot_friction())
    for n_sub in (1, 3, 4):
        for x, u in _pendulum_cases(seed=1):
            got = step(x, u, p, fk, fp, 0.02, n_sub)
            want = handwritten_pendulum_step(x, u, p, fk, fp, 0.02, n_sub)
            # the same operations in the same order: equal to the last bit or two
            np.testing.assert_allclose(got, want, rtol=4e-16, atol=1e-300)


def _arm_cases(seed=2, n=6):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = rng.uniform([-np.pi, -np.pi, -3.0, -3.0], [np.pi, np.pi, 3.0, 3.0])
        yield x, rng.uniform([-150.0, -75.0], [150.0, 75.0])


def test_generic_step_on_the_arm_rhs_is_numpy_rk4_and_the_hand_written_step():
    step = rk4_step(_arm_rhs, ARM_SPEC.work_size)
    p = ARM_SPEC.params_cls().as_array()
    for model in (ARM_SPEC.plant_friction(), ARM_SPEC.controller_friction()):
        fk, fp = friction_arrays(model)
        for x, u in _arm_cases():
            def f(z, u=u, fk=fk, fp=fp):
                out = np.empty(4)
                _arm_rhs(z, u, p, fk, fp, np.zeros(1), out)
                return out

            for n_sub in (1, 5):
                got = step(x, u, p, fk, fp, 0.025, n_sub)
                np.testing.assert_allclose(got, numpy_rk4(f, x, 0.025, n_sub), rtol=1e-12,
                                           atol=1e-13)
                np.testing.assert_allclose(got, arm_plant_step(x, u, p, fk, fp, 0.025, n_sub),
                                           rtol=1e-13, atol=1e-14)


def test_generic_step_passes_the_work_array_to_the_crane_rhs():
    """The crane's rhs uses ``CRANE_WORK`` floats of scratch: the generic step on it is the
    crane's hand-written step."""
    step = rk4_step(crane_plant_rhs_into, CRANE_WORK)
    params = CRANE_SPEC.params_cls()
    p = params.as_array()
    fk, fp = friction_arrays(CRANE_SPEC.plant_friction())
    model = CraneModel(params)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = model.rest_state((rng.uniform(0.11, 0.18), rng.uniform(-0.4, -0.05)))
        x[3:] = rng.normal(scale=0.02, size=3)
        u = model.static_input(x) * rng.uniform(0.95, 1.05, 2)
        np.testing.assert_allclose(step(x, u, p, fk, fp, 0.005, 2),
                                   crane_plant_step(x, u, p, fk, fp, 0.005, 2),
                                   rtol=1e-12, atol=1e-14)


def test_more_substeps_converge_at_fourth_order():
    """The error against a fine solution falls by about 2^4 per halving of the step (a
    swing whose speed stays clear of the friction switch, 8 -> 4.8 rad/s)."""
    p = pendulum.PendulumParams().as_array()
    step = pendulum.PENDULUM_SPEC.kernels.step
    fk, fp = friction_arrays(pendulum.pivot_friction(0.05))
    x, u = np.array([0.5, 8.0]), np.array([0.5])
    fine = step(x, u, p, fk, fp, 0.2, 1024)
    assert fine[1] > 4.0
    errors = [np.abs(step(x, u, p, fk, fp, 0.2, n) - fine).max() for n in (4, 8, 16)]
    for coarse, finer in zip(errors, errors[1:]):
        assert 12.0 < coarse / finer < 24.0


def test_rk4_step_is_one_function_per_rhs_and_work_size_and_checks_its_arguments():
    assert rk4_step(_arm_rhs, 1) is rk4_step(_arm_rhs, 1)
    assert rk4_step(_arm_rhs, 1) is not rk4_step(_arm_rhs, 2)
    with pytest.raises(TypeError, match="numba-compiled"):
        rk4_step(lambda x, ud, p, fk, fp, w, f: None, 1)
    with pytest.raises(ValueError, match="work_size must be >= 0"):
        rk4_step(_arm_rhs, -1)
    with pytest.raises(TypeError, match="work_size must be an int"):
        rk4_step(_arm_rhs, 1.0)


def test_plant_kernels_make_step_and_observe_optional_only():
    k = ARM_SPEC.kernels
    given = dict(rhs=k.rhs, rhs_jac=k.rhs_jac, track=k.track, measure=k.measure,
                 penalty=k.penalty, friction_acting=k.friction_acting, status=k.status)
    bare = PlantKernels(**given)
    assert bare.step is None and bare.observe is k.observe
    assert PlantKernels(*k) == k  # positional: the field order
    assert bare._replace(step=k.step) == k
    with pytest.raises(TypeError, match=r"needs the kernels \['status'\]"):
        PlantKernels(**{n: v for n, v in given.items() if n != "status"})
    with pytest.raises(TypeError, match=r"needs the kernels \['track', 'status'\]"):
        PlantKernels(**{**given, "track": None, "status": None})
    with pytest.raises(TypeError, match="jac"):
        PlantKernels(**given, jac=k.rhs_jac)
    with pytest.raises(TypeError, match="multiple values"):
        PlantKernels(k.rhs, rhs=k.rhs)


_PROBE = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    sys.path.insert(0, sys.argv[1])
    from nmpc_gym.models.friction import friction_arrays
    import examples.pendulum as pe
    step = pe.PENDULUM_SPEC.kernels.step
    fk, fp = friction_arrays(pe.pivot_friction())
    args = (np.array([0.3, 0.5]), np.array([0.2]), pe.PendulumParams().as_array(), fk, fp,
            0.02, 4)
    t0 = time.perf_counter()
    x = step(*args)
    dt = time.perf_counter() - t0
    print(json.dumps({"hits": sum(step.stats.cache_hits.values()),
                      "misses": sum(step.stats.cache_misses.values()),
                      "seconds": dt, "x": x.tolist()}))
""")


def test_generic_step_is_loaded_from_numbas_cache_by_the_next_process(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "NMPC_GYM_COMPILE_NOTICES": "0"}

    def run():
        out = subprocess.run([sys.executable, "-c", _PROBE, str(ROOT)], env=env, check=True,
                             capture_output=True, text=True, timeout=600)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = run(), run()
    assert (first["hits"], first["misses"]) == (0, 1)  # compiled, and written to the cache
    assert (second["hits"], second["misses"]) == (1, 0)  # read back, not compiled
    assert first["x"] == second["x"]

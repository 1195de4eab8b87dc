"""Plants from equations (nmpc_gym.plants.symbolic): the generated arm against the
hand-written arm kernels, every generated Jacobian against finite differences, the CasADi
form against the hand-written one, the cache across processes and the input checks."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

sp = pytest.importorskip("sympy")
ca = pytest.importorskip("casadi")

from nmpc_gym.plants.arm import model as arm  # noqa: E402
from nmpc_gym.plants.arm.equations import generated_arm  # noqa: E402
from nmpc_gym.plants.spec import measure_first_states, track_first_states  # noqa: E402
from nmpc_gym.plants.symbolic import (  # noqa: E402
    Bound,
    PlantEquations,
    generate_plant,
)
from tests.helpers import central_difference_jacobian, numpy_rk4  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
RTOL = 1e-12


FRICTIONS = {
    "smooth": arm.default_arm_friction(0.05),
    "exact": arm.default_arm_friction(0.0),
}


def _fr(name):
    f = FRICTIONS[name]
    return f.kernel, f.as_array()


def _arm_draws(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = rng.uniform([-np.pi, -np.pi, -6, -6], [np.pi, np.pi, 6, 6])
        u = rng.uniform([-200, -100], [200, 100])
        params = arm.ArmParams(*rng.uniform(0.3, 3.0, 8), g=9.81)
        yield x, u, params.as_array()


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a), np.asarray(b)
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * scale)


# ------------------------------------------------------------------- the arm, two ways
@pytest.mark.parametrize("friction", sorted(FRICTIONS))
def test_generated_arm_equals_hand_written(friction):
    g = generated_arm().kernels
    fk, fp = _fr(friction)
    w = np.zeros(1)
    for x, u, p in _arm_draws(200):
        f1, f2 = np.empty(4), np.empty(4)
        arm._arm_rhs(x, u, p, fk, fp, w, f1)
        g.rhs(x, u, p, fk, fp, w, f2)
        _close(f2, f1)
        out1 = [np.empty(4), np.empty((4, 4)), np.empty((4, 2))]
        out2 = [np.empty(4), np.empty((4, 4)), np.empty((4, 2))]
        arm._arm_rhs_jac(x, u, p, fk, fp, w, *out1)
        g.rhs_jac(x, u, p, fk, fp, w, *out2)
        for a, b in zip(out2, out1):
            _close(a, b)
        _close(g.step(x, u, p, fk, fp, 0.01, 4), arm.arm_plant_step(x, u, p, fk, fp, 0.01, 4))
        y1, C1, y2, C2 = np.empty(2), np.empty((2, 4)), np.empty(2), np.empty((2, 4))
        track_first_states(x, p, w, y1, C1)
        g.track(x, p, w, y2, C2)
        np.testing.assert_array_equal(y2, y1)
        np.testing.assert_array_equal(C2, C1)
        measure_first_states(x, p, y1, C1)
        g.measure(x, p, y2, C2)
        np.testing.assert_array_equal(y2, y1)
        np.testing.assert_array_equal(C2, C1)
        for pen in (np.array([1e3, 4.0]), np.array([0.0, 4.0]), np.array([2.0, 0.5])):
            r1, J1, r2, J2 = np.empty(2), np.empty((2, 4)), np.empty(2), np.empty((2, 4))
            arm._arm_penalty(x, p, pen, w, r1, J1)
            g.penalty(x, p, pen, w, r2, J2)
            _close(r2, r1)
            _close(J2, J1)
        a1, a2 = np.empty(2), np.empty(2)
        arm._arm_friction_acting(x, u, p, fk, fp, a1)
        g.friction_acting(x, u, p, fk, fp, a2)
        np.testing.assert_array_equal(a2, a1)
        for lim in (3.0, 5.0, 7.0):
            limits = np.array([lim])
            assert g.status(x, u, p, fk, fp, limits) == arm._arm_status(x, u, p, fk, fp,
                                                                        limits)


def test_generated_arm_spec_fields():
    g = generated_arm()
    spec = arm.ARM_SPEC
    units = dict(zip(spec.state_names, spec.states.units))
    units.update(zip(spec.input_names, spec.inputs.units))
    f = g.spec_fields(units)
    for role in ("states", "inputs", "outputs", "tracked"):
        assert f[role].names == getattr(spec, role).names
        assert f[role].units == getattr(spec, role).units
    described = g.spec_fields({**units, "q1": ("rad", "joint 1 angle")})
    assert described["states"][0].description == "joint 1 angle"
    assert f["n_penalty"] == spec.n_penalty
    assert g.termination_reasons == spec.safety.termination_reasons
    with pytest.raises(ValueError, match=r"no unit for \['dq2'\]"):
        g.spec_fields({k: v for k, v in units.items() if k != "dq2"})


# ---------------------------------------------------------- finite-difference checks
def check_kernels_against_fd(kern, nx, nu, n_track, n_meas, n_pen, draws, fk, fp, pens):
    """Every Jacobian of the generated kernels ``kern`` against central differences of
    their values, at the draws ``(x, u, p)``."""
    w = np.zeros(1)

    def f_of(x, u, p):
        out = np.empty(nx)
        kern.rhs(x, u, p, fk, fp, w, out)
        return out

    for x, u, p in draws:
        f, Fx, Fu = np.empty(nx), np.empty((nx, nx)), np.empty((nx, nu))
        kern.rhs_jac(x, u, p, fk, fp, w, f, Fx, Fu)
        _close(f, f_of(x, u, p))
        Fx_fd = central_difference_jacobian(lambda xx, u=u, p=p: f_of(xx, u, p), x)
        Fu_fd = central_difference_jacobian(lambda uu, x=x, p=p: f_of(x, uu, p), u)
        tol = 1e-6 * max(1.0, np.abs(Fx).max())
        np.testing.assert_allclose(Fx, Fx_fd, rtol=1e-5, atol=tol)
        np.testing.assert_allclose(Fu, Fu_fd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(Fu).max()))
        for n, call in ((n_track, lambda xx, y, C, p=p: kern.track(xx, p, w, y, C)),
                        (n_meas, lambda xx, y, C, p=p: kern.measure(xx, p, y, C))):
            y, C = np.empty(n), np.empty((n, nx))
            call(x, y, C)

            def val(xx, n=n, call=call):
                yy, CC = np.empty(n), np.empty((n, nx))
                call(xx, yy, CC)
                return yy

            np.testing.assert_allclose(C, central_difference_jacobian(val, x), rtol=1e-6,
                                       atol=1e-7)
        for pen in pens:
            r, J = np.empty(n_pen), np.empty((n_pen, nx))
            kern.penalty(x, p, pen, w, r, J)

            def res(xx, pen=pen, p=p):
                rr, JJ = np.empty(n_pen), np.empty((n_pen, nx))
                kern.penalty(xx, p, pen, w, rr, JJ)
                return rr

            np.testing.assert_allclose(J, central_difference_jacobian(res, x), rtol=1e-5,
                                       atol=1e-6)


def test_generated_arm_jacobians_match_finite_differences():
    fk, fp = _fr("smooth")
    draws = [(x, u, p) for x, u, p in _arm_draws(20, seed=3)
             # away from the penalty's kinks at |dq| = limit
             if np.all(np.abs(np.abs(x[2:]) - 4.0) > 1e-3)]
    check_kernels_against_fd(generated_arm().kernels, 4, 2, 2, 2, 2, draws, fk, fp,
                             pens=(np.array([1e3, 4.0]),))


@dataclass(frozen=True)
class ToyParams:
    """Parameters of the toy plants (no units: a test plant)."""

    a: float = 1.3
    b: float = 0.7
    c: float = 2.1


def toy_explicit(s):
    """A unicycle whose drive speeds lose the friction at the commanded speeds (velocity
    of the friction an input), with a non-linear measured output and a one-sided
    penalty on the squared distance."""
    v = s.v - s.friction(0, s.v)
    om = s.om - s.friction(1, s.om * s.b)
    return PlantEquations(
        rhs=[v * sp.cos(s.th), v * sp.sin(s.th), om / s.a],
        measured={"r": sp.sqrt(s.px**2 + s.py**2 + s.c), "th": s.th},
        tracked={"px": s.px + s.b * sp.cos(s.th), "py": s.py + s.b * sp.sin(s.th)},
        penalty=[Bound(s.px**2 + s.py**2, upper=s.limit * s.c)],
        status=[("far", sp.sqrt(s.px**2 + s.py**2))],
    )


def toy_mass3(s):
    """Three coupled coordinates with a 3x3 configuration-dependent mass matrix
    (symmetric, diagonally dominant), friction on two of them."""
    q1, q2, q3, w1, w2, w3 = s.states
    M = [[s.a + 2 + sp.cos(q2), 0.3 * sp.sin(q1), 0.1 * q3],
         [0.3 * sp.sin(q1), s.b + 2, 0.2 * sp.cos(q3)],
         [0.1 * q3, 0.2 * sp.cos(q3), s.c + 1 + q1**2]]
    F = [s.f1 - s.friction(0, w1) - s.a * sp.sin(q1) * w2**2,
         s.f2 - s.friction(1, w2 + w3) - s.b * q2 + w1 * w3,
         -s.c * sp.sin(q3) - w3 * sp.Abs(w3)]
    return PlantEquations(
        rhs=[w1, w2, w3], mass_matrix=M, forces=F,
        measured={"q1": q1, "q23": q2 + q3}, tracked={"tip": sp.cos(q1) + sp.cos(q1 + q2)},
        penalty=[Bound(w1, -s.limit, s.limit), Bound(q3 * s.a, lower=-s.limit)],
    )


def test_generated_explicit_plant_jacobians_match_finite_differences():
    g = generate_plant(toy_explicit, name="toy_explicit", states=("px", "py", "th"),
                       inputs=("v", "om"), params_cls=ToyParams)
    assert g.termination_reasons == ("far",)
    fk, fp = _fr("smooth")
    rng = np.random.default_rng(5)
    p = np.array([1.3, 0.7, 2.1])
    draws = [(rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 2), p) for _ in range(15)]
    check_kernels_against_fd(g.kernels, 3, 2, 2, 2, 1, draws, fk, fp,
                             pens=(np.array([4.0, 0.5]), np.array([4.0, 3.0])))
    # the values themselves, against the equations written out in numpy
    x, u = draws[0][0], draws[0][1]
    f = np.empty(3)
    g.kernels.rhs(x, u, p, fk, fp, np.zeros(1), f)
    v = u[0] - fk(u[0], fp, 0)[0]
    om = u[1] - fk(u[1] * p[1], fp, 1)[0]
    _close(f, [v * math.cos(x[2]), v * math.sin(x[2]), om / p[0]])
    acting = np.empty(2)
    g.kernels.friction_acting(x, u, p, fk, fp, acting)
    _close(acting, [fk(u[0], fp, 0)[0], fk(u[1] * p[1], fp, 1)[0]])
    far = math.hypot(x[0], x[1])
    assert g.kernels.status(x, u, p, fk, fp, np.array([far + 0.1])) == 0
    assert g.kernels.status(x, u, p, fk, fp, np.array([far - 0.1])) == 1


def test_generated_mass_matrix_plant_matches_a_linear_solve_and_finite_differences():
    g = generate_plant(toy_mass3, name="toy_mass3",
                       states=("q1", "q2", "q3", "w1", "w2", "w3"), inputs=("f1", "f2"),
                       params_cls=ToyParams)
    assert g.termination_reasons == ()
    fk, fp = _fr("smooth")
    rng = np.random.default_rng(7)
    p = np.array([1.3, 0.7, 2.1])
    draws = [(rng.uniform(-1.5, 1.5, 6), rng.uniform(-3, 3, 2), p) for _ in range(15)]
    check_kernels_against_fd(g.kernels, 6, 2, 1, 2, 2, draws, fk, fp,
                             pens=(np.array([3.0, 0.4]),))
    for x, u, _ in draws[:5]:
        q1, q2, q3, w1, w2, w3 = x
        a, b, c = p
        M = np.array([[a + 2 + math.cos(q2), 0.3 * math.sin(q1), 0.1 * q3],
                      [0.3 * math.sin(q1), b + 2, 0.2 * math.cos(q3)],
                      [0.1 * q3, 0.2 * math.cos(q3), c + 1 + q1**2]])
        F = np.array([u[0] - fk(w1, fp, 0)[0] - a * math.sin(q1) * w2**2,
                      u[1] - fk(w2 + w3, fp, 1)[0] - b * q2 + w1 * w3,
                      -c * math.sin(q3) - w3 * abs(w3)])
        f = np.empty(6)
        g.kernels.rhs(x, u, p, fk, fp, np.zeros(1), f)
        _close(f, np.concatenate([x[3:], np.linalg.solve(M, F)]), rtol=1e-11)
        # RK4 over one substep, in numpy
        def fx(xx, u=u):
            out = np.empty(6)
            g.kernels.rhs(xx, u, p, fk, fp, np.zeros(1), out)
            return out
        _close(g.kernels.step(x, u, p, fk, fp, 0.01, 1), numpy_rk4(fx, x, 0.01, 1))


# ------------------------------------------------------------------ the CasADi form
def test_casadi_form_equals_the_hand_written_casadi_arm():
    from nmpc_gym.plants.casadi_forms import arm as casadi_arm

    gen, ref = generated_arm().casadi(), casadi_arm()
    assert (gen.nx, gen.nu, gen.n_params, gen.n_tracked, gen.n_penalty, gen.n_friction) == (
        ref.nx, ref.nu, ref.n_params, ref.n_tracked, ref.n_penalty, ref.n_friction)
    x, u, p, pen = (ca.SX.sym(n, k) for n, k in (("x", 4), ("u", 2), ("p", 9), ("pen", 2)))

    def friction(v, j):  # any function of the velocity: the same for both forms
        return (1.5 + j) * ca.tanh(v / 0.05) + 0.7 * v

    fun = ca.Function("f", [x, u, p, pen],
                      [gen.rhs(x, u, p, friction) - ref.rhs(x, u, p, friction),
                       gen.track(x, p) - ref.track(x, p),
                       gen.penalty(x, p, pen) - ref.penalty(x, p, pen)])
    for xv, uv, pv in _arm_draws(50, seed=9):
        for penv in ([1e3, 4.0], [0.0, 4.0]):
            for d in fun(xv, uv, pv, penv):
                assert float(ca.norm_inf(d)) < 1e-9


def test_spec_symbolic_names_the_casadi_builder():
    import importlib

    g = generated_arm()
    module, name = g.symbolic.split(":")
    builder = getattr(importlib.import_module(module), name)
    assert builder().nx == 4
    with pytest.raises(AttributeError, match="no plant 'nothing' was generated"):
        importlib.import_module(module).casadi_nothing  # noqa: B018


# -------------------------------------------------------------------------- the cache
TINY = '''
from dataclasses import dataclass

from nmpc_gym.plants.symbolic import Bound, PlantEquations


@dataclass(frozen=True)
class TinyParams:
    k: float = 2.0


def tiny(s):
    import sympy as sp
    return PlantEquations(rhs=[s.v, (s.F - s.friction(0, s.v) - s.k * sp.sin(s.y))],
                          measured={"y": s.y}, tracked={"y": s.y},
                          penalty=[Bound(s.v, -s.limit, s.limit)])
'''

RUN = '''
import json, sys, time
t0 = time.perf_counter()
import numpy as np
from nmpc_gym.plants.symbolic import generate_plant
from nmpc_gym.models.friction import LinearFrictionParams
import tiny_plant
g = generate_plant(tiny_plant.tiny, name="tiny", states=("y", "v"), inputs=("F",),
                   params_cls=tiny_plant.TinyParams)
fr = LinearFrictionParams((0.1,), (0.1,), (0.2,), (0.2,), (0.0,), (0.0,), (1.0,),
                          smoothing_velocity=0.05)
fk, fp = fr.kernel, fr.as_array()
x, u, p = np.array([0.3, -0.2]), np.array([0.5]), np.array([2.0])
f, Fx, Fu = np.empty(2), np.empty((2, 2)), np.empty((2, 1))
g.kernels.rhs_jac(x, u, p, fk, fp, np.zeros(1), f, Fx, Fu)
x1 = g.kernels.step(x, u, p, fk, fp, 0.01, 2)
stats = [g.kernels.rhs_jac.stats, g.kernels.step.stats]
print(json.dumps({"sympy": "sympy" in sys.modules, "path": str(g.path),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats),
                  "hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "f": f.tolist(), "x1": x1.tolist(), "seconds": time.perf_counter() - t0}))
'''


def _run(tmp_path, script, n=1):
    (tmp_path / "tiny_plant.py").write_text(TINY)
    env = dict(os.environ, NMPC_GYM_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(n)]
    out = []
    for pr in procs:
        stdout, stderr = pr.communicate(timeout=900)
        assert pr.returncode == 0, stderr
        out.append(json.loads(stdout.strip().splitlines()[-1]))
    return out


def test_second_process_neither_runs_sympy_nor_recompiles(tmp_path):
    (first,) = _run(tmp_path, RUN)
    (second,) = _run(tmp_path, RUN)
    assert first["sympy"] and first["misses"] > 0
    assert not second["sympy"], "the cached plant imported sympy"
    assert second["misses"] == 0 and second["hits"] > 0, second
    assert second["path"] == first["path"]
    assert second["f"] == first["f"] and second["x1"] == first["x1"]
    # the tiny plant's equations: dv/dt = F - h_f(v) - k sin(y)
    fr_h = 0.1 * math.tanh(-0.2 / 0.05) + -0.2 * 0.2
    assert second["f"] == pytest.approx([-0.2, 0.5 - fr_h - 2.0 * math.sin(0.3)], rel=1e-12)


def test_processes_generating_at_once_share_one_intact_file(tmp_path):
    gen_only = RUN.split("fr = ")[0] + "print(json.dumps({'path': str(g.path)}))\n"
    results = _run(tmp_path, gen_only, n=3)
    paths = {r["path"] for r in results}
    assert len(paths) == 1
    folder = Path(paths.pop()).parent
    assert [q.name for q in folder.iterdir() if q.suffix != ".py" and q.is_file()] == []
    assert len(list(folder.glob("*.py"))) == 1
    compile(Path(results[0]["path"]).read_text(), "generated", "exec")  # intact source


def test_equations_source_is_the_cache_key(tmp_path):
    g1 = generate_plant(toy_explicit, name="toy_explicit", states=("px", "py", "th"),
                        inputs=("v", "om"), params_cls=ToyParams, cache=tmp_path)
    g2 = generate_plant(toy_explicit, name="toy_explicit", states=("px", "py", "th"),
                        inputs=("v", "om"), params_cls=ToyParams, cache=tmp_path,
                        version="2")
    assert g1.path != g2.path and g1.path.exists() and g2.path.exists()


# ------------------------------------------------------------------------ bad input
def _gen(eq, tmp_path, **kw):
    args = dict(name="bad", states=("px", "py", "th"), inputs=("v", "om"), params_cls=ToyParams,
                cache=tmp_path)
    args.update(kw)
    return generate_plant(eq, **args)


def _eq(**over):
    def eq(s):
        base = dict(rhs=[s.v, s.om, s.th], measured={"px": s.px}, tracked={"px": s.px})
        base.update({k: v(s) for k, v in over.items()})
        return PlantEquations(**base)
    return eq


@pytest.mark.parametrize("kw, exc, match", [
    (dict(states=("px", "px", "th")), ValueError, "repeated"),
    (dict(states=("px", "py", "lambda")), ValueError, "not allowed"),
    (dict(states="pxy"), TypeError, "sequence of names"),
    (dict(inputs=("v", "limit")), ValueError, "not allowed"),
    (dict(params_cls=int), TypeError, "dataclass"),
    (dict(name="not a name"), ValueError, "identifier"),
])
def test_bad_names_are_refused(tmp_path, kw, exc, match):
    with pytest.raises(exc, match=match):
        _gen(_eq(), tmp_path, **kw)


@pytest.mark.parametrize("over, exc, match", [
    (dict(rhs=lambda s: [s.v, s.om]), ValueError, "rhs must have 3 entries"),
    (dict(rhs=lambda s: [s.v, s.om, sp.Symbol("zz")]), ValueError, r"uses \['zz'\]"),
    (dict(measured=lambda s: {"y": s.v}), ValueError, r"measured\['y'\] uses \['v'\]"),
    (dict(tracked=lambda s: {}), TypeError, "non-empty mapping"),
    (dict(rhs=lambda s: [s.v, s.om, s.friction(2, s.v)]), ValueError, "input index in 0..1"),
    (dict(penalty=lambda s: [s.px]), TypeError, "must be Bound"),
    (dict(status=lambda s: [("a", s.px), ("a", s.py)]), ValueError, "must differ"),
    (dict(mass_matrix=lambda s: [[1, 0], [0, 1]], forces=lambda s: [s.v, s.om]), ValueError,
     "rhs gives the first 1"),
    (dict(rhs=lambda s: [s.v], mass_matrix=lambda s: [[1, 0, 0], [0, 1, 0]],
          forces=lambda s: [s.v, s.om]), ValueError, "must be square"),
    (dict(rhs=lambda s: [s.v], mass_matrix=lambda s: [[s.v, 0], [0, 1]],
          forces=lambda s: [s.v, s.om]), ValueError, r"mass_matrix\[0, 0\] uses \['v'\]"),
    (dict(forces=lambda s: [s.v]), ValueError, "forces need a mass_matrix"),
])
def test_bad_equations_are_refused(tmp_path, over, exc, match):
    with pytest.raises(exc, match=match):
        _gen(_eq(**over), tmp_path)


def test_one_friction_term_per_input(tmp_path):
    def eq(s):
        return PlantEquations(rhs=[s.friction(0, s.v), s.friction(0, s.om), s.th],
                              measured={"px": s.px}, tracked={"px": s.px})
    with pytest.raises(ValueError, match="one friction term per input"):
        _gen(eq, tmp_path)


def test_bound_needs_a_side_and_equations_must_be_plant_equations(tmp_path):
    with pytest.raises(ValueError, match="lower or an upper"):
        Bound(sp.Symbol("a"))
    with pytest.raises(TypeError, match="must return a PlantEquations"):
        _gen(lambda s: [s.v], tmp_path)

"""The parts of a plant description (:mod:`nmpc_gym.plants.spec`): signals, feedforward,
estimation, safety and report metric, each checked when it is built, and a
:class:`PlantSpec` built from them (what it requires, what it fills in, how it pickles).
"""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest

from nmpc_gym.plants.arm.model import ARM_SPEC, ArmModel
from nmpc_gym.plants.crane.model import CRANE_SPEC, CraneModel
from nmpc_gym.plants.mobile_robot.model import MOBILE_ROBOT_SPEC, MobileRobotModel
from nmpc_gym.plants.parts import Estimation, Feedforward, ReportMetric, Safety, Signal, Signals
from nmpc_gym.plants.spec import PlantSpec, get_plant


def _safe(params, x, x_hold=None):
    return np.zeros(2)


def _ff(params, fk, fp, x0, rows, columns):
    return np.zeros((len(rows), 2))


def _estimate(params, y, x_guess=None):
    return np.zeros(4)


# --------------------------------------------------------------------------------------
# signals
# --------------------------------------------------------------------------------------
def test_signals_keep_each_name_with_its_unit():
    s = Signals((Signal("q1", "rad", "joint 1"), Signal("dq1", "rad/s")))
    assert s.names == ("q1", "dq1") and s.units == ("rad", "rad/s")
    assert len(s) == 2 and s[1].unit == "rad/s" and [x.name for x in s] == ["q1", "dq1"]
    assert s.index("dq1") == 1 and s[0].description == "joint 1"
    with pytest.raises(ValueError, match=r"no signal 'q2'; the signals are \['q1', 'dq1'\]"):
        s.index("q2")
    assert Signals([Signal("a", "-")]) == Signals((Signal("a", "-"),))  # a list is a tuple
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.signals = ()


@pytest.mark.parametrize("args, exc, match", [
    (("", "rad"), ValueError, "Signal.name must be a non-empty string"),
    ((" q1", "rad"), ValueError, "whitespace"),
    ((1, "rad"), TypeError, "Signal.name must be a string"),
    (("q1", ""), ValueError, r"Signal\('q1'\).unit must be a non-empty string"),
    (("q1", None), TypeError, r"Signal\('q1'\).unit must be a string"),
    (("q1", "rad", 3), TypeError, "description must be a string"),
])
def test_signal_refuses_a_bad_name_unit_or_description(args, exc, match):
    with pytest.raises(exc, match=match):
        Signal(*args)


@pytest.mark.parametrize("value, exc, match", [
    ((), ValueError, "at least one Signal"),
    (("q1", "q2"), TypeError, "tuple of Signal"),
    ((("q1", "rad"),), TypeError, "tuple of Signal"),
    ((Signal("q1", "rad"), Signal("q1", "rad/s")), ValueError, r"repeat a name.*'q1'"),
])
def test_signals_refuse_empty_untyped_or_repeated_groups(value, exc, match):
    with pytest.raises(exc, match=match):
        Signals(value)


@pytest.mark.parametrize("spec, model", [(ARM_SPEC, ArmModel), (CRANE_SPEC, CraneModel),
                                         (MOBILE_ROBOT_SPEC, MobileRobotModel)])
def test_the_paper_plants_signals_are_their_models_names(spec, model):
    assert spec.state_names == model.state_names == spec.states.names
    assert spec.input_names == model.input_names == spec.inputs.names
    assert spec.output_names == model.output_names == spec.outputs.names
    assert (spec.nx, spec.nu, spec.ny, spec.n_tracked) == (
        len(spec.states), len(spec.inputs), len(spec.outputs), len(spec.tracked))
    # the states' units are the paper's: angles and lengths, then their rates
    if spec is ARM_SPEC:
        assert spec.states.units == ("rad", "rad", "rad/s", "rad/s")
    if spec is CRANE_SPEC:
        assert spec.states.units == ("m",) * 3 + ("m/s",) * 3
    if spec is MOBILE_ROBOT_SPEC:
        assert spec.inputs.units == ("m/s", "rad/s")


# --------------------------------------------------------------------------------------
# feedforward, estimation, safety, report
# --------------------------------------------------------------------------------------
def test_feedforward_defaults_and_checks():
    ff = Feedforward(_ff)
    assert ff.kernel is None and ff.columns == () and ff.weight_on_deviation is True
    with pytest.raises(TypeError, match="Feedforward.initial_input must be callable"):
        Feedforward(None)
    with pytest.raises(TypeError, match="Feedforward.kernel must be a numba-compiled"):
        Feedforward(_ff, kernel=_ff)
    with pytest.raises(ValueError, match="give a kernel, or no columns"):
        Feedforward(_ff, columns=("v",))
    with pytest.raises(TypeError, match="weight_on_deviation must be True or False"):
        Feedforward(_ff, weight_on_deviation=1)
    with pytest.raises(ValueError, match="repeat a name"):
        Feedforward(_ff, kernel=MOBILE_ROBOT_SPEC.feedforward.kernel, columns=("v", "v"))
    with pytest.raises(TypeError, match="Feedforward.columns must be a tuple of strings"):
        Feedforward(_ff, kernel=MOBILE_ROBOT_SPEC.feedforward.kernel, columns="v")


def test_estimation_defaults_and_checks():
    assert Estimation(_estimate).guess_columns == ()
    assert Estimation(_estimate, ["a", "b"]).guess_columns == ("a", "b")
    with pytest.raises(TypeError, match="Estimation.estimate_state must be callable"):
        Estimation("x")
    with pytest.raises(ValueError, match=r"guess_columns\[1\] must be a non-empty"):
        Estimation(_estimate, ("a", ""))


def test_safety_defaults_and_checks():
    s = Safety(_safe)
    assert s.termination_reasons == () and s.state_bounds is None
    assert Safety(_safe, state_bounds=(1, math.inf)).state_bounds == (1.0, math.inf)
    with pytest.raises(TypeError, match="Safety.safe_input must be callable"):
        Safety(None)
    with pytest.raises(ValueError, match="Python identifiers"):
        Safety(_safe, termination_reasons=("too fast",))
    with pytest.raises(ValueError, match="the env appends it"):
        Safety(_safe, termination_reasons=("numerical_divergence",))
    with pytest.raises(ValueError, match="repeat a name"):
        Safety(_safe, termination_reasons=("a", "a"))
    with pytest.raises(ValueError, match="state_bounds must be > 0"):
        Safety(_safe, state_bounds=(1.0, 0.0))
    with pytest.raises(ValueError, match="state_bounds must be numbers"):
        Safety(_safe, state_bounds=(1.0, math.nan))


def test_report_metric_is_all_or_nothing():
    none = ReportMetric()
    assert not none.has_constraint and (none.name, none.unit, none.description) == ("",) * 3
    r = ReportMetric("speed", "rad/s", "|w| > 1", lambda params, states, errors: states[:, 0])
    assert r.has_constraint and r.penalty_limit_description == ""
    with pytest.raises(ValueError, match="needs its excess function"):
        ReportMetric("speed", "rad/s", "|w| > 1")
    with pytest.raises(TypeError, match="ReportMetric.excess must be callable"):
        ReportMetric("speed", "rad/s", "|w| > 1", excess=1.0)
    with pytest.raises(ValueError, match="ReportMetric.name must be a Python identifier"):
        ReportMetric("joint speed", "rad/s", "|w| > 1", r.excess)
    with pytest.raises(ValueError, match="ReportMetric.unit must be a non-empty"):
        ReportMetric("speed", "", "|w| > 1", r.excess)
    with pytest.raises(ValueError, match="ReportMetric.description must be a non-empty"):
        ReportMetric("speed", "rad/s", "", r.excess)
    with pytest.raises(TypeError, match="penalty_limit_description must be a string"):
        ReportMetric(penalty_limit_description=None)


def test_parts_are_frozen():
    for part in (Signal("a", "-"), Feedforward(_ff), Estimation(_estimate), Safety(_safe),
                 ReportMetric()):
        with pytest.raises(dataclasses.FrozenInstanceError):
            part.x = 1  # any attribute: frozen dataclasses refuse them all


# --------------------------------------------------------------------------------------
# the spec from its parts
# --------------------------------------------------------------------------------------
def _arm_parts(**change):
    parts = dict(
        name="parts_test_arm", params_cls=ARM_SPEC.params_cls, states=ARM_SPEC.states,
        inputs=ARM_SPEC.inputs, outputs=ARM_SPEC.outputs, tracked=ARM_SPEC.tracked,
        u_low=(-1.0, -1.0), u_high=(1.0, 1.0), kernels=ARM_SPEC.kernels, work_size=1,
        n_penalty=2, plant_friction=lambda: None, controller_friction=lambda: None,
        feedforward=Feedforward(_ff), estimation=Estimation(_estimate),
        safety=Safety(_safe),
    )
    parts.update(change)
    return parts


def test_a_spec_is_built_from_its_parts_and_fills_in_the_defaults():
    spec = PlantSpec(**_arm_parts(states=tuple(ARM_SPEC.states)))  # a tuple of Signal
    assert isinstance(spec.states, Signals) and spec.states == ARM_SPEC.states
    assert spec.safety.state_bounds == (math.inf,) * 4  # None: only non-finite states
    assert spec.report == ReportMetric() and spec.symbolic is None
    assert spec.u_low == (-1.0, -1.0) and isinstance(spec.u_low[0], float)


@pytest.mark.parametrize("missing", ["states", "inputs", "outputs", "tracked", "kernels",
                                     "feedforward", "estimation", "safety", "u_low"])
def test_a_spec_needs_every_required_part(missing):
    parts = _arm_parts()
    del parts[missing]
    with pytest.raises(TypeError, match=missing):
        PlantSpec(**parts)


@pytest.mark.parametrize("flat", [dict(state_names=("q1",)), dict(safe_input=_safe),
                                  dict(initial_input=_ff), dict(constraint_excess=None)])
def test_the_flat_fields_are_gone(flat):
    with pytest.raises(TypeError, match="unexpected keyword"):
        PlantSpec(**_arm_parts(**flat))


@pytest.mark.parametrize("change, exc, match", [
    (dict(name="my arm"), ValueError, "identifier"),
    (dict(params_cls=dict), TypeError, "as_array"),
    (dict(states=()), ValueError, r"states: Signals needs at least one"),
    (dict(u_low=(-1.0,)), ValueError, "need 2 entries"),
    (dict(u_high=(1.0, -2.0)), ValueError, "u_high > u_low"),
    (dict(u_low=(-math.inf, -1.0)), ValueError, "finite"),
    (dict(n_penalty=1.5), TypeError, "n_penalty must be an int"),
    (dict(kernels=ARM_SPEC.kernels._replace(rhs=lambda *a: None)), TypeError,
     "kernels.rhs must be a numba-compiled"),
    (dict(feedforward=_ff), TypeError, "feedforward must be a Feedforward"),
    (dict(estimation=Estimation(_estimate, ("a", "b"))), ValueError, "one column per state"),
    (dict(safety=Safety(_safe, state_bounds=(1.0, 1.0))), ValueError, "one bound per state"),
    (dict(report=None), TypeError, "report must be a ReportMetric"),
    (dict(plant_friction=None), TypeError, "plant_friction must be callable"),
    (dict(symbolic=3), TypeError, "symbolic must be a string"),
])
def test_a_spec_checks_its_parts_against_each_other(change, exc, match):
    with pytest.raises(exc, match=match):
        PlantSpec(**_arm_parts(**change))


def test_a_spec_without_a_step_gets_the_generic_rk4_on_its_rhs():
    from nmpc_gym.plants.kernels import rk4_step

    spec = PlantSpec(**_arm_parts(kernels=ARM_SPEC.kernels._replace(step=None)))
    assert spec.kernels.step is rk4_step(ARM_SPEC.kernels.rhs, 1)
    assert spec.kernels.rhs is ARM_SPEC.kernels.rhs
    # dataclasses.replace keeps the filled-in step
    assert dataclasses.replace(spec, description="x").kernels.step is spec.kernels.step


def test_registered_specs_pickle_by_name_and_read_their_parts():
    for spec in (ARM_SPEC, CRANE_SPEC, MOBILE_ROBOT_SPEC):
        assert pickle.loads(pickle.dumps(spec)) is spec is get_plant(spec.name)
        assert spec.safety.termination_reasons == tuple(spec.safety.termination_reasons)
    assert ARM_SPEC.feedforward.weight_on_deviation is False
    assert MOBILE_ROBOT_SPEC.feedforward.columns == ("v", "omega")
    assert CRANE_SPEC.estimation.guess_columns == CRANE_SPEC.state_names
    assert CRANE_SPEC.safety.termination_reasons[-1] == "load_out_of_workspace"
    assert ARM_SPEC.report.name == "joint_speed" and ARM_SPEC.report.unit == "rad/s"
    assert MOBILE_ROBOT_SPEC.safety.termination_reasons == ()


def test_an_unregistered_spec_pickles_part_by_part():
    spec = PlantSpec(**_arm_parts(plant_friction=ARM_SPEC.plant_friction,
                                  controller_friction=ARM_SPEC.plant_friction))
    back = pickle.loads(pickle.dumps(spec))
    assert back is not spec and back.name == spec.name
    assert back.states == spec.states and back.safety == spec.safety
    assert back.feedforward == spec.feedforward and back.u_low == spec.u_low

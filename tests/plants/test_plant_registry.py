"""The plant registry: one declaration per plant, read by everything that lists plants.

A fourth plant is built here, in this file only (the example pendulum's kernels under
another name, with its own env class and id), and the registry-driven pieces are shown
to pick it up with nothing else edited."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

pendulum = pytest.importorskip("examples.pendulum")

import nmpc_gym  # noqa: E402
from nmpc_gym.agents.estimator_settings import adaptive_settings, default_settings  # noqa: E402
from nmpc_gym.agents.ocp import NMPCSettings, settings_for  # noqa: E402
from nmpc_gym.agents.policy_specs import policy_unavailable  # noqa: E402
from nmpc_gym.agents.registry import make_policy  # noqa: E402
from nmpc_gym.agents.tuning import PlantTuning  # noqa: E402
from nmpc_gym.envs.registry import resolve_env_id  # noqa: E402
from nmpc_gym.evaluation.scenarios import get_scenario, sweep_applies, sweeps  # noqa: E402
from nmpc_gym.plants import (  # noqa: E402
    Baseline,
    Mismatch,
    PlantEnv,
    Sweep,
    Training,
    get_plant,
    plant_info,
    register_plant,
)

FOURTH_ID = "fourth_plant/Fourth-v0"
FOURTH_SPEC = dataclasses.replace(pendulum.PENDULUM_SPEC, name="fourth")


class FourthEnv(pendulum.PendulumEnv):
    """The pendulum's env for the fourth plant."""

    plant = "fourth"


class FourthPD(pendulum.PendulumPD):
    plant = "fourth"


def _plot(time, states, references, inputs, tracking_error, columns, title="", params=None):
    fig = pendulum.plot_pendulum(time, states, references, inputs, tracking_error, columns,
                                 title, params)
    fig.suptitle("fourth plant")
    return fig


MISMATCH = Mismatch(lambda p: replace(p, l=0.6), "pendulum length 0.6 m")
SWEEP = Sweep("fourth_length", "length [m]", (0.4, 0.5, 0.6), 0.5,
              lambda spec, v: {"params": replace(spec.params_cls(), l=v)})
TUNING = replace(pendulum.TUNING)
DECLARATION = dict(
    env=PlantEnv(FOURTH_ID, FourthEnv, max_episode_steps=40),
    baseline=Baseline("fourth-pd", FourthPD.for_env),
    plot=_plot, mismatch=MISMATCH, sweeps=(SWEEP,), tuning=TUNING,
    training=Training(episode_steps=40, steps_per_s={"ppo": 123.0}),
)
register_plant(FOURTH_SPEC, **DECLARATION)


# ------------------------------------------------------------------------ picked up
def test_the_fourth_plant_is_declared_and_its_env_registered():
    assert get_plant("fourth") is FOURTH_SPEC
    info = plant_info("fourth")
    assert info.spec is FOURTH_SPEC and info.env.id == FOURTH_ID and info.module == __name__
    assert FOURTH_ID in gym.registry
    assert gym.spec(FOURTH_ID).max_episode_steps == 40
    assert resolve_env_id("fourth") == FOURTH_ID  # the short names come from it too
    assert FOURTH_ID not in nmpc_gym.ENV_IDS  # not a shipped plant


def test_the_native_vector_env_steps_like_the_single_envs():
    n, seed = 3, 5
    vec = gym.make_vec(FOURTH_ID, num_envs=n, vectorization_mode="vector_entry_point")
    assert type(vec.unwrapped).__name__ == "TrackingVectorEnv"
    singles = [gym.make(FOURTH_ID) for _ in range(n)]
    obs_v, _ = vec.reset(seed=seed)
    obs_s = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs_v, np.stack(obs_s))
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs_v, r_v, *_ = vec.step(a)
        for i, e in enumerate(singles):
            o, r, *_ = e.step(a[i])
            np.testing.assert_array_equal(obs_v[i], o)
            assert r_v[i] == r


def test_baseline_plot_tuning_mismatch_and_sweep_are_read_from_the_declaration():
    env = gym.make(FOURTH_ID)
    assert policy_unavailable("baseline", "fourth") is None
    policy = make_policy("baseline", env)
    assert isinstance(policy, FourthPD)
    from nmpc_gym.evaluation.plots import plot_episode

    t = np.arange(5) * 0.02
    fig = plot_episode(FOURTH_SPEC, t, np.zeros((5, 2)), np.zeros((5, 3)), np.zeros((4, 1)),
                       np.zeros((5, 1)), ("theta", "omega", "alpha"))
    assert fig._suptitle.get_text() == "fourth plant"
    assert settings_for("fourth") is TUNING.nmpc
    assert default_settings("fourth") is TUNING.estimator
    assert adaptive_settings("fourth") == TUNING.estimator  # no adaptive part: the plain EKF
    assert policy_unavailable("nmpc-adaptive", "fourth") is not None
    kwargs = get_scenario("mismatch").make_kwargs(FOURTH_ID)
    assert kwargs["params"].l == 0.6 and kwargs["params"].m == FOURTH_SPEC.params_cls().m
    assert "fourth_length" in sweeps() and sweep_applies("fourth_length", FOURTH_ID)
    assert not sweep_applies("fourth_length", "nmpc_gym/Arm-v0")
    assert get_scenario("fourth_length@0.4").make_kwargs(FOURTH_ID)["params"].l == 0.4
    from nmpc_gym.training.sweep import steps_per_s

    assert steps_per_s("ppo", FOURTH_ID) == 123.0


# ------------------------------------------------------------------------ re-registering
def test_registering_the_same_declaration_again_is_a_no_op():
    assert register_plant(FOURTH_SPEC, **DECLARATION) is FOURTH_SPEC
    assert register_plant(FOURTH_SPEC) is FOURTH_SPEC  # the spec alone: it is registered


def test_a_different_declaration_under_a_taken_name_is_refused():
    with pytest.raises(ValueError, match="already registered as 'fourth'"):
        register_plant(FOURTH_SPEC, **{**DECLARATION, "training": Training(episode_steps=41)})
    with pytest.raises(ValueError, match="already registered as 'fourth'"):
        register_plant(dataclasses.replace(FOURTH_SPEC, description="other"))
    assert plant_info("fourth").training.episode_steps == 40  # unchanged


# ------------------------------------------------------------------------ bad declarations
def _spec(name):
    return dataclasses.replace(pendulum.PENDULUM_SPEC, name=name)


def test_a_wrong_length_weight_is_refused_naming_the_plant_and_the_field():
    bad = PlantTuning(nmpc=NMPCSettings(
        ny=1, nx=3, nu=1, output_weight=1.0, terminal_output_weight=1.0,
        state_weight=(1.0, 1.0, 1.0), terminal_state_weight=1.0, input_weight=1.0))
    with pytest.raises(ValueError, match=r"plant 'bad_w'.*nx is 3.*2 states.*state_weight"):
        register_plant(_spec("bad_w"), tuning=bad)
    est = replace(pendulum.TUNING.estimator, r=(1e-3, 1e-3))
    with pytest.raises(ValueError, match=r"plant 'bad_r'.*estimator\.r has 2 entries"):
        register_plant(_spec("bad_r"), tuning=PlantTuning(nmpc=pendulum.TUNING.nmpc,
                                                          estimator=est))
    with pytest.raises(ValueError, match="unknown plant 'bad_w'"):
        get_plant("bad_w")  # nothing was registered


def test_bad_parts_are_type_errors_naming_the_part():
    with pytest.raises(TypeError, match="env must be a PlantEnv"):
        register_plant(_spec("bad_env"), env=FOURTH_ID)
    with pytest.raises(TypeError, match="baseline must be a Baseline"):
        register_plant(_spec("bad_b"), baseline=FourthPD.for_env)
    with pytest.raises(TypeError, match="plot must be a figure function"):
        register_plant(_spec("bad_p"), plot=3)
    with pytest.raises(TypeError, match="tuning must be a tuning object"):
        register_plant(_spec("bad_t"), tuning={"horizon": 10})
    with pytest.raises(TypeError, match="sweeps must hold Sweep"):
        register_plant(_spec("bad_s"), sweeps=("m2",))
    with pytest.raises(TypeError, match="unexpected keyword argument 'nmpc_defaults'"):
        register_plant(_spec("bad_k"), nmpc_defaults={})  # an unknown field
    with pytest.raises(TypeError, match="PlantSpec or a 'module:attribute'"):
        register_plant("fourth")
    with pytest.raises(ValueError, match="needs name="):
        register_plant("examples.pendulum:PENDULUM_SPEC")


def test_a_mismatch_that_returns_no_params_is_refused():
    with pytest.raises(TypeError, match="must return a PendulumParams, got dict"):
        register_plant(_spec("bad_m"), mismatch=Mismatch(lambda p: {"m": 2.0}, "m x2"))
    with pytest.raises(ValueError, match="mismatch params function raised"):
        register_plant(_spec("bad_m2"), mismatch=Mismatch(lambda p: replace(p, m=-1.0),
                                                          "negative mass"))


def test_conflicting_env_ids_and_sweep_names_are_refused():
    with pytest.raises(ValueError, match="declared by the plant 'fourth'"):
        register_plant(_spec("bad_id"), env=PlantEnv(FOURTH_ID, FourthEnv))
    with pytest.raises(ValueError, match="declared by the plant 'fourth'"):
        register_plant(_spec("bad_sw"), sweeps=(SWEEP,))
    with pytest.raises(ValueError, match="shared by every plant"):
        register_plant(_spec("bad_sh"), sweeps=(replace(SWEEP, name="noise"),))


def test_part_values_are_checked():
    with pytest.raises(ValueError, match="must hold the nominal value"):
        Sweep("x", "x", (1.0, 2.0), 3.0, lambda spec, v: {})
    with pytest.raises(ValueError, match="max_episode_steps"):
        PlantEnv("a/B-v0", FourthEnv, max_episode_steps=0)
    with pytest.raises(ValueError, match="steps_per_s"):
        Training(episode_steps=10, steps_per_s={"ppo": -1.0})
    with pytest.raises(ValueError, match="adaptive may change only"):
        PlantTuning(nmpc=pendulum.TUNING.nmpc, estimator=pendulum.TUNING.estimator,
                    adaptive=replace(pendulum.TUNING.estimator, n_sub=3))


# ------------------------------------------------------------------------ shipped plants
@pytest.mark.parametrize("name", ("arm", "crane", "mobile_robot"))
def test_the_shipped_declarations_resolve_and_check(name):
    info = plant_info(name)  # imports every lazy part and checks it against the spec
    assert info.spec is get_plant(name) and info.env.id in nmpc_gym.ENV_IDS
    assert callable(info.baseline.factory) and callable(info.plot)
    s = settings_for(name)
    assert (s.ny, s.nx, s.nu) == (info.spec.n_tracked, info.spec.nx, info.spec.nu)


def test_import_nmpc_gym_is_light_and_registers_the_shipped_envs():
    code = ("import sys, nmpc_gym, gymnasium as gym; "
            "assert all(i in gym.registry for i in nmpc_gym.ENV_IDS); "
            "print(len(nmpc_gym.ENV_IDS), 'numba' in sys.modules, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.split()
    assert out == ["3", "False", "False"]


def test_plugins_of_the_entry_point_group_are_imported(monkeypatch, tmp_path):
    from importlib import metadata

    from nmpc_gym.plants import registry

    (tmp_path / "plugin_plant_mod.py").write_text("IMPORTED = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = metadata.EntryPoint("plugin", "plugin_plant_mod", registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(metadata, "entry_points",
                        lambda group=None: [ep] if group == registry.ENTRY_POINT_GROUP else [])
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    assert registry.load_plugins() == ("plugin_plant_mod",)
    assert sys.modules["plugin_plant_mod"].IMPORTED
    broken = metadata.EntryPoint("broken", "no_such_plugin_module", registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(metadata, "entry_points", lambda group=None: [broken])
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    with pytest.warns(RuntimeWarning, match="'broken'"):
        assert registry.load_plugins() == ()

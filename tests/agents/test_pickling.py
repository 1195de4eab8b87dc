"""Envs, the NMPC + EKF policy, its estimator and the baselines go to another process by
value (``pickle``, ``cloudpickle``): the copy of one that has run a few steps continues bit
for bit like the original, in this process and in a fresh one."""

import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym
from nmpc_gym.agents.estimation import make_estimator
from nmpc_gym.agents.estimator_settings import adaptive_settings
from nmpc_gym.agents.nmpc import NMPCPolicy
from nmpc_gym.plants.arm.baseline import ComputedTorquePD
from nmpc_gym.plants.crane.baseline import FlatnessFeedforward
from nmpc_gym.plants.mobile_robot.baseline import ReferenceFeedforward
from nmpc_gym.plants.spec import get_plant

ENV_IDS = nmpc_gym.ENV_IDS
BASELINES = {
    "nmpc_gym/Arm-v0": ComputedTorquePD,
    "nmpc_gym/Crane-v0": FlatnessFeedforward,
    "nmpc_gym/MobileRobot-v0": ReferenceFeedforward,
}
PICKLERS = [pytest.param(pickle, id="pickle")]
try:
    import cloudpickle

    PICKLERS.append(pytest.param(cloudpickle, id="cloudpickle"))
except ImportError:  # cloudpickle is optional
    pass


def _copy(obj, pickler=pickle):
    return pickle.loads(pickler.dumps(obj))


def _same(a, b, what: str) -> None:
    """``a`` and ``b`` equal bit for bit (nested dicts, tuples, arrays, floats)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), what
        for k in a:
            _same(a[k], b[k], f"{what}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), what
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{what}[{i}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=what, strict=True)
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (what, a, b)


def _actions(env, n: int, seed: int) -> list[np.ndarray]:
    """Random actions, small enough to keep the plants in their episodes for a while."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(-0.2, 0.2, env.action_space.shape).astype(np.float32)
            for _ in range(n)]


def _run(env, actions) -> list:
    """The step results of ``actions`` (up to the end of the episode)."""
    out = []
    for a in actions:
        res = env.step(a)
        out.append(res)
        if res[2] or res[3]:
            break
    return out


@pytest.mark.parametrize("pickler", PICKLERS)
@pytest.mark.parametrize("kwargs", [{}, {"control_steps": 3, "action": "residual"}],
                         ids=["plain", "held-residual"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_an_env_copy_continues_bit_for_bit(env_id, kwargs, pickler):
    env = gym.make(env_id, **kwargs)
    fresh = _copy(env, pickler)  # before any reset: a copy that needs one too
    with pytest.raises(gym.error.ResetNeeded):
        fresh.unwrapped.step(np.zeros(env.action_space.shape, dtype=np.float32))
    env.reset(seed=4)
    assert len(_run(env, _actions(env, 5, seed=1))) == 5  # the episode goes on
    copy = _copy(env, pickler)
    assert copy.unwrapped is not env.unwrapped
    actions = _actions(env, 8, seed=2)
    _same(_run(copy, actions), _run(env, actions), f"{env_id}: steps after the copy")
    # the generator travels too: the next (unseeded) episode is the same
    _same(copy.reset(), env.reset(), f"{env_id}: unseeded reset")
    _same(copy.reset(seed=9), env.reset(seed=9), f"{env_id}: seeded reset")
    env.close()
    copy.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_native_vector_env_copy_continues_bit_for_bit(env_id):
    vec = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", threads=1)
    vec.reset(seed=[1, 2, 3])
    for a in _actions(vec, 4, seed=0):
        vec.step(a)
    copy = _copy(vec)
    actions = _actions(vec, 6, seed=1)
    _same([copy.step(a) for a in actions], [vec.step(a) for a in actions],
          f"{env_id}: vector steps after the copy")
    # each sub-env's constants are the batch's again: a reset of one sub-env reaches both
    mask = np.array([False, True, False])
    _same(copy.reset(seed=[None, 7, None], options={"reset_mask": mask}),
          vec.reset(seed=[None, 7, None], options={"reset_mask": mask}), f"{env_id}: reset")
    _same([copy.step(a) for a in actions], [vec.step(a) for a in actions],
          f"{env_id}: vector steps after a masked reset")
    vec.close()
    copy.close()


def test_a_rendered_env_copy_renders_the_same_frame():
    env = gym.make("nmpc_gym/Arm-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    copy = _copy(env)
    a = np.full(2, 0.3, dtype=np.float32)
    env.step(a)
    copy.step(a)
    np.testing.assert_array_equal(copy.render(), env.render())
    env.close()
    copy.close()


def _policy_run(env, policy, obs, n: int, start: bool) -> list:
    """``n`` closed-loop steps: the actions, the policy's stats without the solve time
    (a measured duration) and the env's step results."""
    out = []
    for _ in range(n):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        stats = [{k: v for k, v in s.items() if k != "solve_time"}
                 for s in getattr(policy, "last_stats", [])]
        res = env.step(action)
        obs = res[0]
        out.append((action, stats, res))
    return out


def _continues_like_its_copy(env_id, make_policy, pickler, steps_before=3, steps_after=3):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=2)
    policy = make_policy(env)
    before = _policy_run(env, policy, obs, steps_before, start=True)
    obs = before[-1][2][0]
    env_copy, policy_copy = _copy((env, policy), pickler)
    assert policy_copy is not policy
    _same(_policy_run(env_copy, policy_copy, obs.copy(), steps_after, start=False),
          _policy_run(env, policy, obs, steps_after, start=False),
          f"{env_id}: closed loop after the copy")
    env.close()


@pytest.mark.parametrize("pickler", PICKLERS)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_an_nmpc_policy_copy_continues_bit_for_bit(env_id, pickler):
    _continues_like_its_copy(env_id, NMPCPolicy.for_env, pickler)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled-setup", "python-setup"])
def test_an_adaptive_nmpc_policy_copy_continues_bit_for_bit(compiled):
    # estimated parameters: the estimator's own bound measurement and fused step
    def make(env):
        policy = NMPCPolicy.for_env(env, estimator=adaptive_settings("arm"))
        policy.compiled_setup = compiled
        return policy

    _continues_like_its_copy("nmpc_gym/Arm-v0", make, pickle)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_baseline_copy_continues_bit_for_bit(env_id):
    for pickler in PICKLERS:
        _continues_like_its_copy(env_id, BASELINES[env_id].for_env, pickler.values[0])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_an_estimator_copy_continues_bit_for_bit(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    plant = env.unwrapped.plant_spec
    settings = adaptive_settings(plant) if plant.name != "mobile_robot" else None
    est = make_estimator(plant, env.unwrapped.dt, settings=settings)
    x = env.unwrapped.state
    est.reset(np.concatenate([x, np.zeros(est.model.nd), est.model.nominal_theta()]),
              est.P0)
    u0 = plant.safety.safe_input(plant.params_cls(), x)
    y0, _ = est.model.measurement(est.x)

    def steps(e, seed):
        r = np.random.default_rng(seed)
        out = []
        for _ in range(3):
            u = u0 + 1e-3 * r.standard_normal(plant.nu) * (np.array(plant.u_high) - u0)
            y = y0 + 1e-5 * r.standard_normal(y0.shape[0])
            e.predict(u)  # the two-step path: the model's bound transition
            out.append((e.update(y).status, e.x, e.P))
            out.append((e.step(u, y).status, e.x, e.P))  # the fused step
        return out

    steps(est, 1)
    copy = _copy(est)
    _same(steps(copy, 5), steps(est, 5), f"{plant.name}: estimator after the copy")
    env.close()


def test_a_registered_plant_spec_unpickles_as_the_registered_object():
    for name in ("arm", "crane", "mobile_robot"):
        spec = get_plant(name)
        assert _copy(spec) is spec


ROOT = Path(__file__).resolve().parents[2]


def _go_on(env, policy, obs, actions):
    """``(action, step result)`` of each of ``actions`` (the policy's own where there is
    one) from ``obs``: what the copy and the original are compared on."""
    run = []
    for a in actions:
        if policy is not None:
            a, _ = policy.predict(obs, episode_start=np.array([False]))
        res = env.step(a)
        obs = res[0]
        run.append((a, res))
    return run


_CHILD = """
import pickle, sys
from tests.agents.test_pickling import _go_on
payloads = pickle.load(sys.stdin.buffer)
pickle.dump([_go_on(*pickle.loads(p)) for p in payloads], sys.stdout.buffer)
"""


def test_copies_continue_bit_for_bit_in_a_fresh_process():
    """What a process pool does: the objects by value into a new interpreter, which
    imports nmpc_gym (and its plants) while unpickling."""
    payloads, local = [], []
    for env_id in ENV_IDS:
        for kind in ("env", "baseline", "nmpc"):
            env = gym.make(env_id)
            obs, _ = env.reset(seed=3)
            policy = None
            if kind == "env":
                obs = _run(env, _actions(env, 3, seed=0))[-1][0]
            else:
                policy = (BASELINES[env_id] if kind == "baseline" else NMPCPolicy).for_env(env)
                obs = _policy_run(env, policy, obs, 2, start=True)[-1][2][0]
            actions = _actions(env, 3, seed=1)
            payloads.append(pickle.dumps((env, policy, obs, actions)))
            local.append(_go_on(env, policy, obs, actions))  # the originals go on here
    proc = subprocess.run([sys.executable, "-c", _CHILD], input=pickle.dumps(payloads),
                          capture_output=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr.decode()[-3000:]
    _same(pickle.loads(proc.stdout), local, "in a fresh process")

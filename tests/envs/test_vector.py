"""The native vector env (nmpc_gym.envs.vector) against Gymnasium's SyncVectorEnv of
single envs: bit-identical results, autoreset and time limits included."""

import gymnasium as gym
import numba
import numpy as np
import pytest
from numba import njit

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.envs._kernels import tracking_env_step_batch
from nmpc_gym.envs.vector import TrackingVectorEnv
from nmpc_gym.plants.arm.env import ArmEnv

N = 16


def _equal(a, b, what):
    if isinstance(a, np.ndarray) and a.dtype == object:
        assert b.dtype == object, what
        assert a.shape == b.shape and all(x == y for x, y in zip(a, b)), what
    else:
        np.testing.assert_array_equal(a, b, err_msg=what, strict=True)


def _same_infos(vi, si, what):
    assert list(vi) == list(si), what
    for key in si:
        _equal(vi[key], si[key], f"{what}: info[{key!r}]")


def _run(env_id, steps, scale=1.0, dtype=np.float32, seed=3, **kwargs):
    vec = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)
    ref = gym.make_vec(env_id, num_envs=N, vectorization_mode="sync", **kwargs)
    assert isinstance(vec.unwrapped, TrackingVectorEnv)
    try:
        ov, iv = vec.reset(seed=seed)
        os_, is_ = ref.reset(seed=seed)
        _equal(ov, os_, "reset obs")
        _same_infos(iv, is_, "reset")
        rng = np.random.default_rng(seed)
        ended = {"terminated": 0, "truncated": 0, "table_rows": 0}
        for t in range(steps):
            a = (scale * rng.uniform(-1, 1, size=vec.action_space.shape)).astype(dtype)
            rv = vec.step(a)
            rs = ref.step(a.copy())
            for name, x, y in zip(("obs", "reward", "terminated", "truncated"), rv, rs):
                _equal(x, y, f"step {t}: {name}")
            _same_infos(rv[4], rs[4], f"step {t}")
            ended["terminated"] += int(rs[2].sum())
            ended["truncated"] += int(rs[3].sum())
            ended["table_rows"] = max(ended["table_rows"], int(vec.unwrapped._table_lens.max()))
        return ended
    finally:
        vec.close()
        ref.close()


@pytest.mark.parametrize("env_id", nmpc_gym.ENV_IDS)
def test_bit_identical_with_time_limit(env_id):
    ended = _run(env_id, 300, max_episode_steps=50)
    assert ended["truncated"] > 0


def test_arm_terminations():
    ended = _run("nmpc_gym/Arm-v0", 300)
    assert ended["terminated"] > 0


@pytest.mark.parametrize("env_id", ["nmpc_gym/Crane-v0", "nmpc_gym/MobileRobot-v0"])
def test_bit_identical_small_float64_actions(env_id):
    # long episodes: noise blocks redrawn and reference tables grown mid-episode
    _run(env_id, 300, scale=0.2, dtype=np.float64)


def test_kwargs_reach_the_sub_envs():
    vec = gym.make_vec("nmpc_gym/Crane-v0", num_envs=3, vectorization_mode="vector_entry_point",
                       measurement_noise=False, preview_steps=4)
    env = vec.unwrapped
    assert env.max_episode_steps == 1500
    assert all(not e.measurement_noise_enabled and e.preview_steps == 4 for e in env.envs)
    assert vec.observation_space.shape[0] == 3


def test_any_tracking_env_subclass_and_reset_mask():
    vec = TrackingVectorEnv(ArmEnv, num_envs=4, max_episode_steps=5, autoreset_mode="Disabled")
    singles = [gym.wrappers.TimeLimit(ArmEnv(), 5) for _ in range(4)]
    obs, _ = vec.reset(seed=10)
    for i, e in enumerate(singles):
        np.testing.assert_array_equal(obs[i], e.reset(seed=10 + i)[0])
    a = np.zeros((4, 2), dtype=np.float32)
    for _ in range(5):
        obs, r, term, trunc, _ = vec.step(a)
    assert trunc.all()
    with pytest.raises(gym.error.ResetNeeded):
        vec.step(a)
    mask = np.array([True, False, True, False])
    obs2, info = vec.reset(options={"reset_mask": mask})
    assert info["_state"].tolist() == mask.tolist()
    np.testing.assert_array_equal(obs2[1], obs[1])


def test_non_finite_action_is_refused():
    vec = gym.make_vec("nmpc_gym/Arm-v0", num_envs=2, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    a = np.zeros((2, 2), dtype=np.float32)
    a[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        vec.step(a)
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 2)))


def test_example_plant_subclass_matches_single_envs():
    """Any TrackingEnv subclass (the example pendulum) against its single envs."""
    pendulum = pytest.importorskip("examples.pendulum")
    vec = TrackingVectorEnv(pendulum.PendulumEnv, num_envs=4, max_episode_steps=30)
    singles = [gym.wrappers.TimeLimit(pendulum.PendulumEnv(), 30) for _ in range(4)]
    ov, _ = vec.reset(seed=7)
    obs = [e.reset(seed=7 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(ov, np.stack(obs))
    rng = np.random.default_rng(0)
    pending = [False] * 4
    for t in range(100):
        a = rng.uniform(-1, 1, size=vec.action_space.shape).astype(np.float32)
        ov, rv, tv, trv, iv = vec.step(a)
        for i, e in enumerate(singles):
            if pending[i]:
                o, info = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = e.step(a[i])
            pending[i] = te or tr
            np.testing.assert_array_equal(ov[i], o, err_msg=f"step {t} env {i}")
            assert (rv[i], tv[i], trv[i]) == (r, te, tr), f"step {t} env {i}"
            np.testing.assert_array_equal(iv["state"][i], info["state"])
            assert iv["termination"][i] == info["termination"]


def _raise(*args):
    raise ZeroDivisionError("float division by zero")


def test_a_model_singularity_falls_back_to_each_envs_own_step():
    kw = dict(num_envs=4, max_episode_steps=40)
    vec = gym.make_vec("nmpc_gym/Arm-v0", vectorization_mode="vector_entry_point", **kw)
    ref = gym.make_vec("nmpc_gym/Arm-v0", vectorization_mode="sync", **kw)
    _equal(vec.reset(seed=1)[0], ref.reset(seed=1)[0], "reset")
    rng = np.random.default_rng(2)
    f32 = np.dtype(np.float32)
    for t in range(60):
        a = (0.3 * rng.uniform(-1, 1, size=vec.action_space.shape)).astype(np.float32)
        if t == 5:  # the batch kernel fails, and so does sub-env 1's own step
            vec.unwrapped._batch_kernels[f32] = _raise
            vec.unwrapped.envs[1]._step_kernels = {f32: _raise}
            ref.envs[1].unwrapped._step_kernels = {f32: _raise}
        if t == 20:  # all kernels work again
            del vec.unwrapped._batch_kernels[f32]
            vec.unwrapped.envs[1]._step_kernels = {}
            ref.envs[1].unwrapped._step_kernels = {}
        rv, rs = vec.step(a), ref.step(a.copy())
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), rv, rs):
            _equal(x, y, f"step {t}: {name}")
        _same_infos(rv[4], rs[4], f"step {t}")
        if t == 5:
            assert rv[4]["termination"][1] == "numerical_divergence"


def test_threads_do_not_change_the_results_and_are_checked():
    """The parallel batch step (numba threads) against the serial one, bit for bit."""
    runs = []
    for threads in (1, 2):
        vec = gym.make_vec("nmpc_gym/Crane-v0", num_envs=N,
                           vectorization_mode="vector_entry_point", threads=threads)
        assert vec.unwrapped.threads == min(threads, numba.config.NUMBA_NUM_THREADS)
        rng = np.random.default_rng(0)
        out = [vec.reset(seed=4)[0]]
        for _ in range(40):
            out.extend(vec.step(rng.uniform(-1, 1, vec.action_space.shape))[:4])
        runs.append(out)
        vec.close()
    for x, y in zip(*runs):
        np.testing.assert_array_equal(x, y, strict=True)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads must be a positive integer"):
            TrackingVectorEnv(ArmEnv, num_envs=2, threads=bad)


@njit
def _step_dividing(x, u, p, fk, fp, dt, n_sub):
    """A plant step that divides by zero for the env whose ``x[0]`` is ``p[0]`` and
    otherwise returns ``x`` (a float division by zero raises in numba's scalar code)."""
    r = 1.0 / (x[0] - p[0])
    y = x.copy()
    if r == 0.0:  # never: only there to use r
        y[0] = 0.0
    return y


@pytest.mark.parametrize("parallel", [False, True])
def test_a_singularity_inside_the_batch_kernel_raises(parallel):
    """A division by zero in one sub-env's step raises from the batch kernel (numba's
    parallel loop itself swallows exceptions) and advances no sub-env."""
    vec = TrackingVectorEnv(ArmEnv, num_envs=8, measurement_noise=False, disturbance=False)
    vec.reset(seed=0)
    vec._prepare(vec._all_active)
    statics = vec._statics.copy()
    statics[:, -len(vec.envs[0]._p)] = vec._states[5, 0]  # p[0] := env 5's x[0]
    kern = vec._kern._replace(step=_step_dividing)
    states, ks, z_rows = vec._states.copy(), vec._ks.copy(), vec._z_rows.copy()
    args = (kern, vec._states, np.zeros((8, 2)), vec._z_blocks, vec._z_rows, vec._ks,
            vec._tables, vec._table_lens, statics, vec._fk, vec._fp, vec._scratch,
            vec._all_active, 0, vec._feat, vec._mems, vec._fstat, parallel)
    with pytest.raises(ZeroDivisionError):
        tracking_env_step_batch(*args)
    np.testing.assert_array_equal(vec._states, states)
    np.testing.assert_array_equal(vec._ks, ks)
    np.testing.assert_array_equal(vec._z_rows, z_rows)
    statics[:, -len(vec.envs[0]._p)] = 1e300  # no env divides by zero: all are stepped
    fields = tracking_env_step_batch(*args)[0]
    np.testing.assert_array_equal(fields[0], states)  # the step returned x itself


def test_bit_identical_while_the_reference_tables_grow():
    """700 steps of zero actions: the sub-envs' reference tables grow several times
    (the batch copies only their new rows)."""
    ended = _run("nmpc_gym/Crane-v0", 700, scale=0.0, seed=5, observation="raw")
    assert ended["table_rows"] > 600  # grown more than once

"""Numerical helpers for the tests (independent of the package)."""

import numpy as np


def numpy_rk4(f, x, dt, n_sub):
    """Classical RK4 in numpy, written out: ``n_sub`` substeps of ``dt / n_sub`` of
    ``dx/dt = f(x)`` (the reference the compiled steps are checked against)."""
    h = dt / n_sub
    x = np.array(x, dtype=np.float64)
    for _ in range(n_sub):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def central_difference_jacobian(fun, x, eps=1e-6):
    """d fun / d x by central differences with a relative step."""
    x = np.asarray(x, dtype=np.float64)
    f0 = np.asarray(fun(x))
    J = np.empty((f0.size, x.size))
    for j in range(x.size):
        h = eps * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        J[:, j] = (np.asarray(fun(xp)) - np.asarray(fun(xm))) / (2 * h)
    return J


def check_augmented_jacobians(model, z, u):
    """An augmented EKF model's ``F`` (discrete map), ``A`` (continuous rhs) and ``H``
    (measurement) against central differences at ``(z, u)``; returns ``F``."""
    _, F = model.transition(z, u)
    F_fd = central_difference_jacobian(lambda zz: model.transition(zz, u)[0], z)
    np.testing.assert_allclose(F, F_fd, rtol=1e-6, atol=1e-7 * np.abs(F).max())
    _, A = model.rhs(z, u)
    A_fd = central_difference_jacobian(lambda zz: model.rhs(zz, u)[0], z)
    np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7 * max(1.0, np.abs(A).max()))
    _, H = model.measurement(z)
    H_fd = central_difference_jacobian(lambda zz: model.measurement(zz)[0], z)
    np.testing.assert_allclose(H, H_fd, atol=1e-8)
    return F


def takagi_sugeno_torque(model, v):
    """Friction of a :class:`~nmpc_gym.models.friction.TakagiSugenoFriction` per joint at
    the velocities ``v`` (n_joints,), written out from the model's definition in numpy
    (normalised Gaussian firing strengths, consequents ``a + b v + g tanh(v / eps_t)``),
    independent of the compiled kernel::

        w_r = exp(-((v - c_r) / sigma_r)^2 / 2),   h = sum_r w_r y_r / sum_r w_r
    """
    v = np.asarray(v, dtype=np.float64)
    c = np.asarray(model.centres)
    s = np.asarray(model.widths)
    th = np.asarray(model.consequents)
    w = np.exp(-0.5 * ((v[:, None] - c) / s) ** 2)
    vv = v[:, None]
    y = th[..., 0] + th[..., 1] * vv + th[..., 2] * np.tanh(vv / model.tanh_velocity)
    return (w * y).sum(1) / w.sum(1)


def random_takagi_sugeno(seed=0, n_joints=2, n_rules=4, scale=1.0, eps=0.05, odd=False):
    """A Takagi-Sugeno friction model with random rules (centres in [-1, 1]); ``odd``:
    consequents without offset (``a = 0``, ``b, g >= 0``), so the friction has the sign of
    the velocity."""
    from nmpc_gym.models.friction import TakagiSugenoFriction

    rng = np.random.default_rng(seed)
    c = np.sort(rng.uniform(-1, 1, size=(n_joints, n_rules)), axis=1)
    w = rng.uniform(0.2, 1.0, size=(n_joints, n_rules))
    th = scale * np.abs(rng.normal(size=(n_joints, n_rules, 3)))
    if odd:
        th[..., 0] = 0.0
    return TakagiSugenoFriction(c, w, th, eps)


def rl_zoo3_module(module="rl_zoo3"):
    """The rl_zoo3 module ``module`` (the test is skipped without rl_zoo3), imported the
    way the package imports it: without rl_zoo3's process-wide patch of Gymnasium's
    ``TimeLimit``, which would change every later test's envs in this process."""
    import importlib.util

    import pytest

    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed")
    from nmpc_gym.agents.store import import_rl_zoo3

    return import_rl_zoo3(module)


def single_env_episodes(env_id, make_policy, seeds):
    """``(length, return)`` of one episode per seed, each on its own ``gym.make(env_id)``
    reset with that seed and a fresh ``make_policy(env)``: what a vector env of
    ``len(seeds)`` copies seeded ``seeds[0]`` (``make_vec_env(..., seed=seeds[0])``)
    gives per copy for its first episode."""
    import gymnasium as gym

    out = []
    for seed in seeds:
        env = gym.make(env_id)
        policy = make_policy(env)
        obs, _ = env.reset(seed=seed)
        total, steps, start, done = 0.0, 0, True, False
        while not done:
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            start = False
            obs, reward, terminated, truncated, _ = env.step(action)
            total, steps = total + float(reward), steps + 1
            done = terminated or truncated
        env.close()
        out.append((steps, total))
    return out

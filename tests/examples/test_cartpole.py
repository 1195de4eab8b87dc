"""The plant written as equations outside the package (examples/cartpole.py): generated
kernels checked against the equations and finite differences, and the machinery (NMPC +
EKF, evaluation, leaderboard) controls it with no other code."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

pytest.importorskip("sympy")
cartpole = pytest.importorskip("examples.cartpole")

from nmpc_gym.agents import NMPCPolicy  # noqa: E402
from nmpc_gym.plants.spec import get_plant  # noqa: E402
from tests.helpers import central_difference_jacobian  # noqa: E402

#: Tracking RMS [m] the NMPC + EKF stays below (friction, disturbance and noise on).
RMS_BOUND = 0.01


def test_declares_its_own_id_and_plant():
    assert cartpole.ENV_ID in gym.registry
    assert get_plant("cartpole") is cartpole.CARTPOLE_SPEC
    spec = cartpole.CARTPOLE_SPEC
    assert spec.state_names == ("x", "theta", "v", "omega")
    assert spec.safety.termination_reasons == ("rail_end", "pole_overspeed")


def _dynamics(P, x, F, h):
    """The cart-pole's equations of the module docstring, solved with numpy."""
    _, th, v, om = x
    M = np.array([[P.M + P.m, P.m * P.l * math.cos(th)],
                  [P.m * P.l * math.cos(th), P.J + P.m * P.l**2]])
    rhs = np.array([F - h + P.m * P.l * math.sin(th) * om**2,
                    -P.m * P.g * P.l * math.sin(th) - P.b * om])
    return np.concatenate([[v, om], np.linalg.solve(M, rhs)])


def test_generated_kernels_follow_the_equations_and_their_jacobians_the_differences():
    spec = cartpole.CARTPOLE_SPEC
    k = spec.kernels
    P = cartpole.CartPoleParams()
    p = P.as_array()
    fr = spec.controller_friction()
    fk, fp = fr.kernel, fr.as_array()
    w = np.zeros(1)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.uniform([-1, -3, -2, -6], [1, 3, 2, 6])
        u = rng.uniform(-20, 20, 1)
        f = np.empty(4)
        k.rhs(x, u, p, fk, fp, w, f)
        np.testing.assert_allclose(f, _dynamics(P, x, u[0], fk(x[2], fp, 0)[0]), rtol=1e-11,
                                   atol=1e-12)

        def fx(xx, u=u):
            out = np.empty(4)
            k.rhs(xx, u, p, fk, fp, w, out)
            return out

        def fu(uu, x=x):
            out = np.empty(4)
            k.rhs(x, uu, p, fk, fp, w, out)
            return out

        f2, Fx, Fu = np.empty(4), np.empty((4, 4)), np.empty((4, 1))
        k.rhs_jac(x, u, p, fk, fp, w, f2, Fx, Fu)
        np.testing.assert_allclose(Fx, central_difference_jacobian(fx, x), rtol=1e-5,
                                   atol=1e-6 * np.abs(Fx).max())
        np.testing.assert_allclose(Fu, central_difference_jacobian(fu, u), rtol=1e-5,
                                   atol=1e-8)
        y, H = np.empty(2), np.empty((2, 4))
        k.measure(x, p, y, H)
        np.testing.assert_array_equal(y, x[:2])
        np.testing.assert_array_equal(H, np.eye(2, 4))
        r, J = np.empty(1), np.empty((1, 4))
        k.penalty(x, p, np.array([4.0, 0.5]), w, r, J)
        assert r[0] == pytest.approx(2.0 * (x[0] - math.copysign(0.5, x[0]))
                                     if abs(x[0]) > 0.5 else 0.0)
        assert J[0, 0] == (2.0 if abs(x[0]) > 0.5 else 0.0) and not J[0, 1:].any()


def test_energy_is_conserved_without_friction_damping_and_input():
    """The generated RK4 step of the frictionless, undamped, unforced cart-pole keeps its
    energy (kinetic from the mass matrix + potential of the pole)."""
    from dataclasses import replace

    from nmpc_gym.models.friction import no_friction

    P = replace(cartpole.CartPoleParams(), b=1e-12)
    p = P.as_array()
    fk, fp = no_friction(1)

    def energy(x):
        _, th, v, om = x
        kin = 0.5 * (P.M + P.m) * v**2 + P.m * P.l * math.cos(th) * v * om \
            + 0.5 * (P.J + P.m * P.l**2) * om**2
        return kin - P.m * P.g * P.l * math.cos(th)

    x = np.array([0.0, 1.2, 0.3, 0.0])
    e0 = energy(x)
    for _ in range(400):
        x = cartpole.CARTPOLE_SPEC.kernels.step(x, np.zeros(1), p, fk, fp, 0.01, 2)
    assert abs(energy(x) - e0) < 1e-6 * abs(e0)


def test_check_env_accepts_it():
    env = gym.make(cartpole.ENV_ID)
    with pytest.warns(UserWarning, match="Box observation space"):  # unbounded obs box only
        check_env(env.unwrapped, skip_render_check=True)


def test_reference_is_rest_to_rest():
    ref = cartpole.RestToRest(start=-0.3, end=0.5, duration=2.0, delay=0.5)
    rows = ref.sample(np.array([0.0, 0.5, 1.5, 2.5, 4.0]))
    np.testing.assert_allclose(rows[[0, 1], 0], -0.3)
    np.testing.assert_allclose(rows[[3, 4], 0], 0.5)
    assert rows[2, 0] == pytest.approx(0.1)  # halfway
    np.testing.assert_allclose(rows[[0, 1, 3, 4]][:, [2, 4]], 0.0, atol=1e-12)
    t = np.linspace(0.6, 2.4, 50)
    h = 1e-6
    np.testing.assert_allclose(ref.sample(t)[:, 2],
                               (ref.sample(t + h)[:, 0] - ref.sample(t - h)[:, 0]) / (2 * h),
                               rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(ref.sample(t)[:, 4],
                               (ref.sample(t + h)[:, 2] - ref.sample(t - h)[:, 2]) / (2 * h),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="usable part"):
        cartpole.RestToRest(start=-1.5)
    with pytest.raises(ValueError, match="duration > 0"):
        cartpole.RestToRest(duration=0.0)


def _episode(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    errors, states = [], []
    start = True
    while True:
        if policy is None:
            action = np.zeros(1, dtype=np.float32)
        else:
            action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        states.append(env.unwrapped.state.copy())
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"][0])
        if terminated or truncated:
            return np.asarray(errors), info, np.asarray(states)


def test_nmpc_ekf_controls_it_far_better_than_the_zero_policy():
    env = gym.make(cartpole.ENV_ID)
    policy = NMPCPolicy.for_env(env)
    assert policy.plant == "cartpole"
    for seed in (1, 2):
        e_nmpc, info, states = _episode(env, policy, seed)
        e_zero, _, _ = _episode(env, None, seed)
        assert info["termination"] is None and e_nmpc.size == env.unwrapped.default_episode_steps
        rms_nmpc = float(np.sqrt(np.mean(e_nmpc**2)))
        rms_zero = float(np.sqrt(np.mean(e_zero**2)))
        assert rms_nmpc < RMS_BOUND
        assert rms_nmpc < rms_zero / 20
        assert np.abs(states[:, 1]).max() < 0.6  # the pole swings but stays low


def test_ekf_estimate_converges():
    """The EKF starts at the measured positions with the reference's speeds; within the
    episode its estimate of the whole state (speeds unmeasured) approaches the truth."""
    env = gym.make(cartpole.ENV_ID)
    policy = NMPCPolicy.for_env(env)
    obs, _ = env.reset(seed=3)
    start, err = True, []
    for _ in range(env.unwrapped.default_episode_steps):
        action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        x_hat = np.asarray(policy._memory[0]["est"].x_hat)[:4]
        err.append(np.abs(x_hat - env.unwrapped.state))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    err = np.asarray(err)
    late = err[-40:].max(axis=0)
    assert late[0] < 1e-3 and late[1] < 1e-2  # position [m], angle [rad]
    assert late[2] < 0.2 and late[3] < 0.4  # speeds [m/s], [rad/s] (not measured)


def test_evaluate_and_leaderboard_run_in_process(tmp_path):
    from nmpc_gym.commands import main

    out = tmp_path / "results.jsonl"
    rc = main(["evaluate", "--import", "examples.cartpole", "--env", cartpole.ENV_ID,
               "--policy", "nmpc", "--policy", "zero", "--episodes", "2", "--workers", "0",
               "--out", str(out), "--no-progress"])
    assert rc in (0, None)
    records = [json.loads(line) for line in out.read_text().splitlines() if line.strip()]
    by = {}
    for r in records:
        by.setdefault(r["policy"] if "policy" in r else r["agent"], []).append(r)
    assert len(records) == 4 and len(by) == 2
    board = tmp_path / "board"
    rc = main(["leaderboard", "--import", "examples.cartpole", "--env", cartpole.ENV_ID,
               "--policy", "nmpc", "--policy", "zero", "--scenario", "default",
               "--episodes", "2", "--quick", "--workers", "0", "--out", str(board),
               "--results", str(tmp_path / "board.jsonl"), "--no-progress"])
    assert rc in (0, None)
    assert any(board.iterdir())


def test_package_does_not_mention_the_example():
    pkg = ROOT / "nmpc_gym"
    for path in pkg.rglob("*.py"):
        text = path.read_text()
        assert "cartpole" not in text.lower(), path

"""The plant written outside the package (examples/pendulum.py): the machinery controls it
with no other code."""

from __future__ import annotations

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

pendulum = pytest.importorskip("examples.pendulum")

from nmpc_gym.agents import NMPCPolicy  # noqa: E402
from nmpc_gym.agents.augmented import make_augmented_model  # noqa: E402
from nmpc_gym.plants.spec import get_plant  # noqa: E402


def test_registers_its_own_id_and_plant():
    assert pendulum.ENV_ID in gym.registry
    assert not pendulum.ENV_ID.startswith("nmpc_gym/")
    assert get_plant("pendulum") is pendulum.PENDULUM_SPEC


def test_check_env_accepts_it():
    env = gym.make(pendulum.ENV_ID)
    with pytest.warns(UserWarning, match="Box observation space"):  # unbounded obs box only
        check_env(env.unwrapped, skip_render_check=True)


def test_rhs_jacobians_match_finite_differences():
    spec = pendulum.PENDULUM_SPEC
    p = pendulum.PendulumParams().as_array()
    fk, fp = spec.controller_friction().kernel, spec.controller_friction().as_array()
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = rng.uniform([-2, -3], [2, 3])
        u = rng.uniform(-5, 5, 1)
        f, Fx, Fu = np.empty(2), np.empty((2, 2)), np.empty((2, 1))
        spec.kernels.rhs_jac(x, u, p, fk, fp, np.zeros(1), f, Fx, Fu)
        h = 1e-6
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            fa, fb = np.empty(2), np.empty(2)
            spec.kernels.rhs(x + e, u, p, fk, fp, np.zeros(1), fa)
            spec.kernels.rhs(x - e, u, p, fk, fp, np.zeros(1), fb)
            np.testing.assert_allclose(Fx[:, j], (fa - fb) / (2 * h), rtol=1e-6, atol=1e-6)
        fa, fb = np.empty(2), np.empty(2)
        spec.kernels.rhs(x, u + h, p, fk, fp, np.zeros(1), fa)
        spec.kernels.rhs(x, u - h, p, fk, fp, np.zeros(1), fb)
        np.testing.assert_allclose(Fu[:, 0], (fa - fb) / (2 * h), rtol=1e-6, atol=1e-8)


def test_energy_is_conserved_without_friction_and_input():
    """RK4 step of the frictionless, unforced pendulum keeps m g l (1 - cos) + J w^2 / 2."""
    spec = pendulum.PENDULUM_SPEC
    P = pendulum.PendulumParams()
    p = P.as_array()
    from nmpc_gym.models.friction import no_friction

    fk, fp = no_friction(1)
    J = P.m * P.l**2 + P.J0
    x = np.array([1.0, 0.0])
    energy = lambda x: P.m * P.g * P.l * (1 - math.cos(x[0])) + 0.5 * J * x[1] ** 2  # noqa
    e0 = energy(x)
    for _ in range(500):
        x = spec.kernels.step(x, np.zeros(1), p, fk, fp, 0.02, 4)
    assert abs(energy(x) - e0) < 1e-6 * e0


def test_ekf_model_is_built_from_the_spec():
    model = make_augmented_model("pendulum", 0.02)
    assert model.nx == 2 and model.nu == 1 and model.nz == 3
    z_next, F = model.transition(np.array([0.3, 0.1, 0.2]), np.array([1.0]))
    h = 1e-7
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        zp, _ = model.transition(np.array([0.3, 0.1, 0.2]) + e, np.array([1.0]))
        zm, _ = model.transition(np.array([0.3, 0.1, 0.2]) - e, np.array([1.0]))
        np.testing.assert_allclose(F[:, j], (zp - zm) / (2 * h), rtol=1e-5, atol=1e-7)


def _episode(env, policy, seed, steps=300):
    obs, _ = env.reset(seed=seed)
    start = True
    errors = []
    for _ in range(steps):
        if policy is None:
            action = np.zeros(1, dtype=np.float32)
        else:
            action, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        errors.append(info["tracking_error"][0])
        if terminated or truncated:
            break
    return np.asarray(errors), info


def test_nmpc_tracks_far_better_than_the_zero_policy():
    env = gym.make(pendulum.ENV_ID)
    policy = NMPCPolicy.for_env(env)
    assert policy.plant == "pendulum"
    e_nmpc, info = _episode(env, policy, seed=1)
    e_zero, _ = _episode(env, None, seed=1)
    assert info["termination"] is None and e_nmpc.size == 300
    rms_nmpc = float(np.sqrt(np.mean(e_nmpc[50:] ** 2)))
    rms_zero = float(np.sqrt(np.mean(e_zero[50:] ** 2)))
    assert rms_nmpc < 0.01  # rad, with friction, disturbance and noise on
    assert rms_nmpc < rms_zero / 50


def test_package_does_not_mention_the_example():
    pkg = ROOT / "nmpc_gym"
    for path in pkg.rglob("*.py"):
        text = path.read_text()
        assert "pendulum_example" not in text and "examples.pendulum" not in text, path


# ------------------------------------------------------------------------ declared parts
def test_declares_everything_the_shipped_plants_offer():
    from nmpc_gym.plants import plant_info

    info = plant_info("pendulum")
    assert info.env.id == pendulum.ENV_ID and info.env.vector
    assert info.baseline.name == "pd-gravity" and info.plot is pendulum.plot_pendulum
    assert info.mismatch.params(pendulum.PendulumParams()).m == pytest.approx(1.3)
    assert [w.name for w in info.sweeps] == ["bob_mass"]
    assert info.tuning is pendulum.TUNING
    env = gym.make(pendulum.ENV_ID, observation="relative")
    assert env.unwrapped.feature_names[-1] == "a_prev1"


def test_relative_features_follow_their_definition():
    env = gym.make(pendulum.ENV_ID, observation="relative", measurement_noise=False)
    obs, _ = env.reset(seed=3)
    base = env.unwrapped
    feats = obs[base.feature_slice]
    names = base.feature_names
    row = base.reference.sample(0.0)[0]
    theta = base.state[0]
    bound = lambda v: 10.0 * math.tanh(v / 10.0)  # noqa: E731
    assert feats[names.index("e_theta[0]")] == pytest.approx(bound((row[0] - theta) / 0.05),
                                                              rel=1e-5)
    assert feats[names.index("sin_theta")] == pytest.approx(math.sin(theta), rel=1e-5)
    assert feats[names.index("omega_d")] == pytest.approx(bound(row[1] / 5.0), rel=1e-5)


def test_the_baseline_tracks_the_swing():
    from nmpc_gym.agents.registry import make_policy

    env = gym.make(pendulum.ENV_ID)
    e_pd, info = _episode(env, make_policy("baseline", env), seed=2)
    e_zero, _ = _episode(env, None, seed=2)
    assert info["termination"] is None
    assert np.sqrt(np.mean(e_pd[50:] ** 2)) < np.sqrt(np.mean(e_zero[50:] ** 2)) / 5


def test_evaluates_with_the_mismatch_scenario(tmp_path):
    from nmpc_gym.commands import main

    results = tmp_path / "runs.jsonl"
    main(["evaluate", "--import", "examples.pendulum", "--env", pendulum.ENV_ID, "--policy",
          "nmpc", "--scenario", "mismatch", "--episodes", "2", "--workers", "0",
          "--out", str(results), "--max-episode-steps", "60", "--no-progress"])
    import json

    records = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    assert len(records) == 2 and {r["scenario"] for r in records} == {"mismatch"}
    assert all(r["env_id"] == pendulum.ENV_ID for r in records)


def test_runs_in_a_robustness_sweep(tmp_path):
    from nmpc_gym.evaluation.robustness import main

    report = main(["--import", "examples.pendulum", "--env", "pendulum", "--sweep",
                   "bob_mass", "--policy", "baseline", "--episodes", "1", "--quick",
                   "--workers", "0", "--results", str(tmp_path / "r.jsonl"),
                   "--out", str(tmp_path)])
    values = sorted(p["value"] for p in report["points"])
    assert values == [0.5, 2.0]  # the grid's end points (--quick)
    assert all(p["env"] == pendulum.ENV_ID for p in report["points"])


def test_the_native_vector_env_steps_like_the_single_envs_row_by_row():
    n = 4
    vec = gym.make_vec(pendulum.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point")
    singles = [gym.make(pendulum.ENV_ID) for _ in range(n)]
    obs_v, _ = vec.reset(seed=11)
    obs_s = np.stack([e.reset(seed=11 + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs_v, r_v, term_v, trunc_v, _ = vec.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, _ = e.step(a[i])
            np.testing.assert_array_equal(obs_v[i], o)
            assert (r_v[i], term_v[i], trunc_v[i]) == (r, term, trunc)

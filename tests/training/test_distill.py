"""Tests of the distilled NMPC (DAgger from NMPC + adaptive EKF, ``python -m train.distill``)
on tiny runs of the arm (a few short episodes, seconds)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("yaml", reason="the distilled NMPC needs the rl extra")
torch = pytest.importorskip("torch", reason="the distilled NMPC needs the rl extra")
pytest.importorskip("stable_baselines3", reason="the distilled NMPC needs the rl extra")

import nmpc_gym  # noqa: E402,F401
from nmpc_gym.agents import store  # noqa: E402
from nmpc_gym.agents.distilled import (  # noqa: E402
    NumpyActor,
    distilled_runs,
    distilled_zoo,
    make_distilled_policy,
)
from nmpc_gym.agents.registry import make_policy  # noqa: E402
from nmpc_gym.evaluation.leaderboard import DEFAULT_EPISODES  # noqa: E402
from nmpc_gym.training import distill  # noqa: E402
from nmpc_gym.training.distill import (  # noqa: E402
    BOARD_SEEDS,
    DAggerConfig,
    actor_mean,
    collect_round,
    data_seed,
    fit_student,
    make_student,
    run_dagger,
    train_distilled,
)

ARM = "nmpc_gym/Arm-v0"
STEPS = 60  # samples per data episode in these tests
TINY = {"rounds": 3, "episodes_per_round": 6, "episode_steps": STEPS, "n_envs": 6,
        "epochs": 60, "patience": 10, "beta": 0.5}


class CountSteps(gym.Wrapper):
    """Counts the ``step`` calls of the env it wraps."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


#: env steps counted by :class:`CountSteps` in the run of the fixture ``run``
COUNTED: list[CountSteps] = []


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """One tiny distilled run of the arm (training seed 1), written in the zoo layout; the
    envs it steps count their steps (:data:`COUNTED`)."""
    torch.set_num_threads(1)
    zoo = tmp_path_factory.mktemp("zoo")
    make = gym.make

    def counting_make(*args, **kwargs):
        env = CountSteps(make(*args, **kwargs))
        COUNTED.append(env)
        return env

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(distill.gym, "make", counting_make)
        return train_distilled(DAggerConfig(ARM, seed=1, **TINY), zoo)


# ---------------------------------------------------------------------------- seeds
def test_data_seeds_are_disjoint_from_the_board():
    board = set(range(DEFAULT_EPISODES)) | set(BOARD_SEEDS)
    assert board == set(range(16))
    for seed in range(5):
        seeds = {data_seed(seed, i) for i in range(distill._MAX_EPISODES)}
        assert len(seeds) == distill._MAX_EPISODES  # one seed per episode
        assert not seeds & board
    # the training seeds' ranges do not overlap each other
    assert data_seed(0, distill._MAX_EPISODES - 1) < data_seed(1, 0)


def test_run_records_its_data_seeds(run):
    record = json.loads((run / "config.json").read_text())
    seeds = [s for lo, hi in record["data_seeds"] for s in range(lo, hi + 1)]
    n = TINY["rounds"] * TINY["episodes_per_round"]
    assert seeds == [data_seed(1, i) for i in range(n)]
    assert not set(seeds) & set(range(16))
    assert record["data_episodes"] == n


# ---------------------------------------------------------------------------- env steps
def test_collect_round_counts_every_step_taken():
    envs = [CountSteps(gym.make(ARM)) for _ in range(2)]
    experts = [distill._expert(e) for e in envs]
    model = make_student(gym.make(ARM), 0)
    vecnorm = distill._normaliser(gym.make(ARM), np.zeros((2, envs[0].observation_space
                                                           .shape[0]), np.float32) + [[0], [1]])
    student = distill._student_fn(model, vecnorm)
    rng = np.random.default_rng(0)
    data = collect_round(envs, experts, [2000, 2001, 2002], 0, student, 0.5, rng,
                         episode_steps=25)
    taken = sum(e.steps for e in envs)
    assert data.env_steps == taken == len(data.obs) == len(data.act) == 3 * 25
    assert sorted(set(data.episode.tolist())) == [0, 1, 2]
    assert data.seeds == [2000, 2001, 2002]
    assert np.all(np.abs(data.act) <= 1.0)
    # a step budget stops the round after exactly that many steps
    for e in envs:
        e.steps = 0
    cut = collect_round(envs, experts, [2003, 2004, 2005], 3, None, 0.0, rng,
                        episode_steps=25, step_budget=30)
    assert cut.env_steps == sum(e.steps for e in envs) == len(cut.obs) == 30


def test_run_counts_env_steps(run):
    record = json.loads((run / "config.json").read_text())
    n = sum(e.steps for e in COUNTED)  # every step the collection took
    assert 0 < n <= TINY["rounds"] * TINY["episodes_per_round"] * STEPS
    assert record["env_steps"] == record["num_timesteps_done"] == n
    assert sum(r["env_steps"] for r in record["dagger"]["per_round"]) == n
    assert record["complete"] is True and record["dagger"]["rounds"] == TINY["rounds"]
    assert record["wall_time_s"] > 0


def test_max_env_steps_caps_the_data():
    cfg = DAggerConfig(ARM, rounds=3, episodes_per_round=2, episode_steps=30,
                       max_env_steps=70, n_envs=2, epochs=2, patience=1)
    result = run_dagger(cfg)
    assert result.env_steps == 70
    assert sum(len(r.obs) for r in result.rounds) == 70
    assert [r.env_steps for r in result.rounds] == [60, 10]


# ---------------------------------------------------------------------------- imitation
def test_fit_student_recovers_a_known_policy():
    """Labels that are a smooth function of the observation are fit far below the constant
    predictor's error (the labels' variance)."""
    env = gym.make(ARM)
    dim = env.observation_space.shape[0]
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(3000, dim)).astype(np.float32) * 2.0 + 1.0
    W = rng.normal(size=(dim, 2)) / np.sqrt(dim)
    act = np.tanh((obs - 1.0) / 2.0 @ W).astype(np.float32)
    is_val = np.arange(len(obs)) >= 2400
    model = make_student(env, 0)
    vecnorm = distill._normaliser(env, obs)
    cfg = DAggerConfig(ARM, epochs=80, patience=10)
    fit = fit_student(model, vecnorm, obs, act, is_val, cfg, rng)
    assert fit.val_mse < 0.05 * fit.val_mse_constant
    assert fit.val_mse_constant == pytest.approx(float(np.mean(
        (act[~is_val].mean(axis=0) - act[is_val]) ** 2)), rel=1e-4)


def test_student_imitates_the_expert(run):
    """After every refit the student's error to the expert's labels is far below the
    constant predictor's (the labels' spread), on the held-out episodes below it too; the
    student drives better from round to round; on a new episode (the expert driving) its
    error to the expert is far below an untrained student's."""
    record = json.loads((run / "config.json").read_text())
    rounds = record["dagger"]["per_round"]
    for r in rounds:
        assert r["train_mse"] < 0.25 * r["val_mse_constant"]
    assert rounds[-1]["val_mse"] < 0.5 * rounds[-1]["val_mse_constant"]
    assert rounds[-1]["val_mse"] < rounds[0]["val_mse"]
    # tracking RMSE of the student-driven rounds (a new student drives each round)
    assert rounds[2]["driver_rmse_median"] < rounds[1]["driver_rmse_median"]
    # the loaded student against fresh expert labels on a new (non-board) episode
    env = gym.make(ARM)
    agent = make_distilled_policy(env, zoo=run.parent.parent)
    expert = distill._expert(gym.make(ARM))
    untrained = make_student(gym.make(ARM), 7)
    obs, _ = env.reset(seed=data_seed(1, 500))
    err, err0 = [], []
    for t in range(STEPS):
        label, _ = expert.predict(obs, episode_start=np.array([t == 0]))
        a, _ = agent.predict(obs, deterministic=True)
        x = torch.as_tensor(agent.vecnormalize.normalize_obs(obs[None]), dtype=torch.float32)
        with torch.no_grad():
            a0 = actor_mean(untrained.policy, x).clamp(-1, 1).numpy()[0]
        err.append((a - label) ** 2)
        err0.append((a0 - label) ** 2)
        obs, *_ = env.step(label)  # the expert drives
    assert np.mean(err) < 0.5 * np.mean(err0)


# ---------------------------------------------------------------------------- the run
def test_run_loads_through_the_store(run):
    zoo = run.parent.parent
    runs = store.zoo_runs("ppo", ARM, root=zoo)
    assert [r.seed for r in runs] == [1] and runs[0].folder == run
    assert runs[0].n_timesteps == json.loads((run / "config.json").read_text())["env_steps"]
    assert distilled_runs(ARM, zoo)[0].folder == run
    assert distilled_zoo(zoo) == zoo
    env = gym.make(ARM)
    agent = make_distilled_policy(env, seed=1, zoo=zoo)
    via_registry = make_policy(f"ppo:{run}", env)
    obs, _ = env.reset(seed=2500)
    batch = np.stack([obs, obs * 0.5, obs * 2.0])
    a, _ = agent.predict(obs, deterministic=True)
    b, _ = agent.predict(batch, deterministic=True)
    assert a.shape == (2,) and b.shape == (3, 2)
    assert np.all(np.abs(b) <= 1.0) and np.allclose(b[0], a)
    assert np.allclose(via_registry.predict(batch, deterministic=True)[0], b)
    # the prediction is the actor's mean of the normalised observation, clipped
    vn = agent.vecnormalize
    z = np.clip((batch - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon),
                -vn.clip_obs, vn.clip_obs)
    with torch.no_grad():
        mean = actor_mean(agent.model.policy, torch.as_tensor(z, dtype=torch.float32))
    assert np.allclose(np.clip(mean.numpy(), -1, 1), b, atol=1e-5)
    assert not vn.norm_reward and vn.norm_obs


def test_numpy_actor_matches_the_agent(run):
    env = gym.make(ARM)
    agent = make_distilled_policy(env, zoo=run.parent.parent)
    fast = NumpyActor(agent)
    rng = np.random.default_rng(11)
    obs, _ = env.reset(seed=2600)
    batch = obs + rng.normal(size=(64, obs.size)).astype(np.float32) * 3.0
    want, _ = agent.predict(batch, deterministic=True)
    got, _ = fast.predict(batch)
    assert got.shape == want.shape == (64, 2) and got.dtype == np.float32
    assert np.allclose(got, want, atol=1e-5)
    assert np.allclose(fast.predict(obs)[0], agent.predict(obs, deterministic=True)[0],
                       atol=1e-5)
    with pytest.raises(TypeError, match="MlpPolicy"):
        NumpyActor(object())


def test_statistics_are_those_of_the_data():
    env = gym.make(ARM)
    rng = np.random.default_rng(5)
    obs = rng.normal(size=(500, env.observation_space.shape[0])) * 3.0 - 2.0
    vn = distill._normaliser(env, obs)
    assert np.allclose(vn.obs_rms.mean, obs.mean(axis=0))
    assert np.allclose(vn.obs_rms.var, obs.var(axis=0))


def test_resume_continues_after_the_last_round(tmp_path):
    cfg2 = DAggerConfig(ARM, rounds=2, episodes_per_round=2, episode_steps=20, n_envs=2,
                        epochs=3, patience=2)
    first = run_dagger(cfg2, tmp_path)
    cfg3 = DAggerConfig(ARM, rounds=3, episodes_per_round=2, episode_steps=20, n_envs=2,
                        epochs=3, patience=2)
    more = run_dagger(cfg3, tmp_path)
    assert len(more.rounds) == 3
    for a, b in zip(first.rounds, more.rounds[:2]):
        assert np.array_equal(a.obs, b.obs) and np.array_equal(a.act, b.act)
    assert more.rounds[2].seeds == [data_seed(0, 4), data_seed(0, 5)]


def test_an_existing_run_is_not_overwritten(run):
    with pytest.raises(FileExistsError, match="overwrite"):
        train_distilled(DAggerConfig(ARM, seed=1, **TINY), run.parent.parent)
    assert distill.main(["--env", ARM, "--seed", "1", "-f", str(run.parent.parent),
                         "--quiet"]) == 2


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, error, match", [
    ({"env_id": "nmpc_gym/Nope-v0"}, ValueError, "registered env id"),
    ({"env_id": 3}, ValueError, "registered env id"),
    ({"rounds": 0}, ValueError, "rounds must be an integer >= 1"),
    ({"rounds": 2.0}, TypeError, "rounds must be an integer"),
    ({"episodes_per_round": 1}, ValueError, "episodes_per_round must be an integer >= 2"),
    ({"seed": -1}, ValueError, "seed must be an integer >= 0"),
    ({"seed": True}, TypeError, "seed must be an integer"),
    ({"beta": 1.5}, ValueError, r"beta must be a number in \[0.0, 1.0\]"),
    ({"beta": "0.1"}, TypeError, "beta must be a number"),
    ({"max_env_steps": 0}, ValueError, "max_env_steps"),
    ({"episode_steps": 0}, ValueError, "episode_steps"),
    ({"val_fraction": 0.0}, ValueError, "val_fraction"),
    ({"learning_rate": float("nan")}, ValueError, "learning_rate"),
    ({"rounds": 1000, "episodes_per_round": 10}, ValueError, "at most 8000"),
])
def test_bad_settings_are_refused(kwargs, error, match):
    args = {"env_id": ARM, **kwargs}
    with pytest.raises(error, match=match):
        DAggerConfig(**args)


def test_bad_calls_are_refused(tmp_path):
    env = gym.make(ARM)
    with pytest.raises(TypeError, match="seed must be a training seed"):
        make_distilled_policy(env, seed=-1, zoo=tmp_path)
    with pytest.raises(TypeError, match="seed must be a training seed"):
        make_distilled_policy(env, seed="0", zoo=tmp_path)
    with pytest.raises(FileNotFoundError, match="python -m train.distill --env"):
        make_distilled_policy(env, zoo=tmp_path)
    with pytest.raises(TypeError, match="zoo must be a path"):
        distilled_zoo(3)
    with pytest.raises(TypeError, match="DAggerConfig"):
        run_dagger({"env_id": ARM})
    with pytest.raises(TypeError, match="folder must be a path"):
        train_distilled(DAggerConfig(ARM), 3)
    with pytest.raises(ValueError, match="episode"):
        data_seed(0, distill._MAX_EPISODES)
    with pytest.raises(TypeError, match="train_seed"):
        data_seed(0.5, 1)
    assert distill.main(["--env", "nmpc_gym/Nope-v0", "-f", str(tmp_path), "--quiet"]) == 2


def test_the_command_takes_a_short_env_name(tmp_path, monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(distill, "train_distilled",
                        lambda cfg, folder, **kw: seen.append(cfg.env_id) or {})
    distill.main(["--env", "arm", "-f", str(tmp_path), "--quiet"])
    assert seen == [ARM]
    assert distill.main(["--env", "nosuch", "-f", str(tmp_path), "--quiet"]) == 2
    assert "unknown env 'nosuch'" in capsys.readouterr().err


def test_missing_seed_names_the_seeds_there(run):
    env = gym.make(ARM)
    with pytest.raises(FileNotFoundError, match=r"training seeds there: \[1\]"):
        make_distilled_policy(env, seed=0, zoo=run.parent.parent)

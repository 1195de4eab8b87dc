"""RL on top of the NMPC: the residual wrapper, the NMPC's known-disturbance hook, the
policy pair and the ``nmpc-residual`` kind."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import nmpc_gym  # registers the envs
from nmpc_gym.agents import NMPCPolicy, store, zoo_layout
from nmpc_gym.agents.registry import make_policy, parse_policy
from nmpc_gym.agents.residual_nmpc import (
    NMPCResidualPolicy,
    NMPCResidualWrapper,
    residual_settings,
)
from nmpc_gym.scaling import action_to_input

ARM = "nmpc_gym/Arm-v0"
NU = 2
QUIET = {"disturbance": False, "measurement_noise": False}


def _plain(**kwargs):
    return gym.make(ARM, **kwargs)


class _ElementwiseAgent:
    """A deterministic stand-in for a trained agent on the wrapper's observations: a
    residual from elementwise operations (the same numbers per row, batched or not)."""

    def __init__(self, nu: int = NU):
        self.nu = nu
        self.seen = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float32)
        self.seen.append(obs.copy())
        rho = np.tanh(3.0 * obs[..., :self.nu] - 2.0 * obs[..., -self.nu:] + 0.3)
        return rho.astype(np.float32), state


# ---------------------------------------------------------------------------- spaces
@pytest.mark.parametrize("mode", ["action", "ocp"])
def test_the_wrapper_has_the_residual_spaces_and_passes_the_env_checker(mode):
    base = _plain()
    env = NMPCResidualWrapper(base, mode=mode)
    n_obs = base.observation_space.shape[0]
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (NU,), dtype=np.float32)
    assert env.observation_space.shape == (n_obs + NU,)
    assert env.observation_space.dtype == np.float32
    assert np.all(env.observation_space.low[-NU:] == -1.0)
    assert np.all(env.observation_space.high[-NU:] == 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the env's unbounded observations are warned of
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=1000)
    assert obs in env.observation_space
    # the observation carries the NMPC's action, the info its action and stats
    np.testing.assert_array_equal(obs[-NU:], info["nmpc_action"])
    assert info["nmpc_stats"]["status"] in ("converged", "max_iterations", "stalled")
    obs2, _, _, _, info2 = env.step(np.zeros(NU, dtype=np.float32))
    np.testing.assert_array_equal(obs2[-NU:], info2["nmpc_action"])
    # a zero residual applies the NMPC's own action in both modes
    np.testing.assert_array_equal(info2["applied_action"], info["nmpc_action"])
    assert "solve_time" not in info2["nmpc_stats"]


def test_the_observation_is_the_env_s_with_the_nmpc_action_appended():
    plain = _plain()
    nmpc = NMPCPolicy.for_env(plain)
    env = NMPCResidualWrapper(_plain(), estimator="plain")
    obs, _ = env.reset(seed=1001)
    ref, _ = plain.reset(seed=1001)
    a, _ = nmpc.predict(ref, episode_start=np.array([True]))
    np.testing.assert_array_equal(obs[:-NU], ref)
    np.testing.assert_array_equal(obs[-NU:], a)


# ---------------------------------------------------------------------------- arguments
def test_bad_arguments_raise_clear_errors():
    with pytest.raises(TypeError, match="Gymnasium env"):
        NMPCResidualWrapper("nmpc_gym/Arm-v0")
    with pytest.raises(ValueError, match=r"mode must be one of \['action', 'ocp'\]"):
        NMPCResidualWrapper(_plain(), mode="input")
    with pytest.raises(ValueError, match=r"scale must be in \(0, 1\]"):
        NMPCResidualWrapper(_plain(), scale=0.0)
    with pytest.raises(ValueError, match=r"scale must be in \(0, 1\]"):
        NMPCResidualWrapper(_plain(), scale=float("nan"))
    with pytest.raises(TypeError, match="scale must be a number"):
        NMPCResidualWrapper(_plain(), scale="0.1")
    with pytest.raises(TypeError, match="scale must be a number"):
        NMPCResidualWrapper(_plain(), scale=True)
    with pytest.raises(ValueError, match="estimator must be one of"):
        NMPCResidualWrapper(_plain(), estimator="kalman")
    env = NMPCResidualWrapper(_plain())
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(NU))
    env.reset(seed=1000)
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="2 finite numbers"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(TypeError, match="nmpc must be an NMPCPolicy"):
        NMPCResidualPolicy("nmpc", _ElementwiseAgent())
    with pytest.raises(TypeError, match="callable predict"):
        NMPCResidualPolicy(env.nmpc, object())
    with pytest.raises(ValueError, match="mode must be one of"):
        NMPCResidualPolicy(env.nmpc, _ElementwiseAgent(), mode="both")
    with pytest.raises(ValueError, match="no env_wrapper"):
        residual_settings({"policy": "MlpPolicy"})
    with pytest.raises(ValueError, match="unknown arguments"):
        residual_settings({"env_wrapper": [{"nmpc_gym.agents.residual_nmpc."
                                            "NMPCResidualWrapper": {"gain": 2}}]})


def test_the_known_disturbance_hook_checks_its_input():
    env = _plain()
    policy = NMPCPolicy.for_env(env)
    with pytest.raises(ValueError, match="call predict"):
        policy.set_known_disturbance(np.zeros(NU))
    obs, _ = env.reset(seed=1000)
    policy.predict(obs, episode_start=np.array([True]))
    with pytest.raises(ValueError, match="2 finite numbers"):
        policy.set_known_disturbance(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        policy.set_known_disturbance(np.array([np.inf, 0.0]))
    with pytest.raises(TypeError, match="must be an int"):
        policy.set_known_disturbance(np.zeros(NU), i=0.5)
    policy.set_known_disturbance(np.array([0.5, 0.0]))
    np.testing.assert_array_equal(policy.known_disturbance(), [0.5, 0.0])
    policy.set_known_disturbance(np.zeros(NU))  # zeros clear it
    assert policy.known_disturbance() is None
    policy.set_known_disturbance(np.array([0.5, 0.0]))
    policy.predict(obs, episode_start=np.array([True]))  # a new episode forgets it
    assert policy.known_disturbance() is None


# ---------------------------------------------------------------------------- the hook
def _lockstep(policies, env_kwargs, steps, r_at):
    """Run one env per policy from the same seed; ``r_at(k)`` gives each step's known
    disturbance per policy (None: none). Returns each policy's actions."""
    envs = [_plain(**env_kwargs) for _ in policies]
    obs = [e.reset(seed=1002)[0] for e in envs]
    out = [[] for _ in policies]
    for k in range(steps):
        for j, (p, e) in enumerate(zip(policies, envs)):
            a, _ = p.predict(obs[j], episode_start=np.array([k == 0]))
            r = r_at(k)[j]
            if r is not None:
                p.set_known_disturbance(r)
            out[j].append(a.copy())
            obs[j] = e.step(a)[0]
    return [np.array(a) for a in out]


def test_a_zero_known_disturbance_keeps_the_solves_bit_for_bit():
    base, zero = NMPCPolicy.for_env(_plain()), NMPCPolicy.for_env(_plain())
    a, b = _lockstep([base, zero], QUIET, 40, lambda k: [None, np.zeros(NU)])
    np.testing.assert_array_equal(a, b)


def test_the_compiled_and_python_set_ups_add_the_known_disturbance_alike():
    r = np.array([0.6, -0.4])  # N*m
    compiled, python = NMPCPolicy.for_env(_plain()), NMPCPolicy.for_env(_plain())
    python.compiled_setup = False
    a, b = _lockstep([compiled, python], QUIET, 40, lambda k: [r, r])
    np.testing.assert_array_equal(a, b)
    # and the hook changed the closed loop (r entered both problems)
    base = NMPCPolicy.for_env(_plain())
    (c,) = _lockstep([base], QUIET, 40, lambda k: [None])
    assert np.abs(a - c).max() > 1e-3


def test_a_batch_with_known_disturbances_gives_each_row_s_single_env_result():
    r = [np.array([0.6, -0.4]), np.array([-0.3, 0.2])]
    envs = [_plain(**QUIET), _plain(**QUIET)]
    batch = NMPCPolicy.for_env(envs[0])
    singles = [NMPCPolicy.for_env(e) for e in envs]
    obs = np.stack([envs[0].reset(seed=1003)[0], envs[1].reset(seed=1004)[0]])
    twins = [_plain(**QUIET), _plain(**QUIET)]
    tobs = [twins[0].reset(seed=1003)[0], twins[1].reset(seed=1004)[0]]
    for k in range(30):
        start = np.full(2, k == 0)
        a, _ = batch.predict(obs, episode_start=start)
        for i in range(2):
            b, _ = singles[i].predict(tobs[i], episode_start=start[:1])
            np.testing.assert_array_equal(a[i], b)
            if k >= 5:
                batch.set_known_disturbance(r[i], i)
                singles[i].set_known_disturbance(r[i])
            tobs[i] = twins[i].step(b)[0]
        obs = np.stack([envs[i].step(a[i])[0] for i in range(2)])


def _mean_estimates(mode, rho, steps=200, estimator="adaptive"):
    """Run the wrapper on the quiet arm with the constant residual ``rho``: the mean
    disturbance estimate over the second half, and the applied and NMPC actions."""
    env = NMPCResidualWrapper(_plain(**QUIET), mode=mode, estimator=estimator)
    env.reset(seed=1005)
    d_hat, applied, planned = [], [], []
    for k in range(steps):
        _, _, term, trunc, info = env.step(np.asarray(rho, dtype=np.float32))
        applied.append(info["applied_action"])
        planned.append(info["nmpc_action"])
        if k >= steps // 2:
            d_hat.append(env.nmpc.estimator().d_hat.copy())
        assert not term
    return np.mean(d_hat, axis=0), np.array(applied), np.array(planned)


def _mean_estimate_without_the_wrapper(offset=None, r=None, steps=200):
    """The contrasts of the wrapper's bookkeeping, with the wrapper's NMPC alone on the
    same episode: the residual action ``offset`` applied but the EKF not told, or the
    known disturbance ``r`` given to the problem and (wrongly) to the EKF as an input."""
    env = _plain(**QUIET)
    nmpc = NMPCResidualWrapper(env).nmpc
    lo, hi = nmpc.layout.u_low, nmpc.layout.u_high
    obs, _ = env.reset(seed=1005)
    d_hat = []
    for k in range(steps):
        a, _ = nmpc.predict(obs, episode_start=np.array([k == 0]))
        if offset is not None:
            a = np.clip(a + offset, -1.0, 1.0)
        if r is not None:
            nmpc.set_known_disturbance(r)
            nmpc.set_applied_input(action_to_input(a, lo, hi) + r)
        obs, *_ = env.step(a.astype(np.float32))
        if k >= steps // 2:
            d_hat.append(nmpc.estimator().d_hat.copy())
    return np.mean(d_hat, axis=0)


def test_a_constant_residual_in_action_mode_does_not_move_the_disturbance_estimate():
    rho = np.array([0.8, -0.8])
    env = _plain()
    lo, hi = env.unwrapped.plant_spec.u_low, env.unwrapped.plant_spec.u_high
    r = action_to_input(0.1 * rho, lo, hi) - action_to_input(np.zeros(NU), lo, hi)  # N*m
    base, *_ = _mean_estimates("action", np.zeros(NU))
    told, applied, planned = _mean_estimates("action", rho)
    # the residual reaches the plant (no saturation on this episode) ...
    assert np.abs(applied[1:] - planned[:-1] - 0.1 * rho).max() < 1e-6
    # ... and the told EKF does not take it for a disturbance
    assert np.all(np.abs(told - base) < 0.1 * np.abs(r)), (told - base, r)
    # an untold one explains the residual as a disturbance of its size
    untold = _mean_estimate_without_the_wrapper(offset=0.1 * rho)
    assert np.all(np.abs((untold - base) - r) < 0.3 * np.abs(r)), (untold - base, r)


def test_a_constant_r_in_ocp_mode_moves_the_plan_by_minus_r_and_not_the_estimate():
    rho = np.array([0.5, -0.5])
    w1, w2 = (NMPCResidualWrapper(_plain(**QUIET), mode="ocp") for _ in range(2))
    o1, _ = w1.reset(seed=1006)
    o2, _ = w2.reset(seed=1006)
    for _ in range(20):  # the same closed loop so far
        o1, *_ = w1.step(np.zeros(NU))
        o2, *_ = w2.step(np.zeros(NU))
    np.testing.assert_array_equal(o1, o2)
    o1, _, _, _, i1 = w1.step(rho.astype(np.float32))
    o2, _, _, _, i2 = w2.step(np.zeros(NU, dtype=np.float32))
    # the plant got the NMPC's own input in both: the same measurement, the same EKF step
    np.testing.assert_array_equal(i1["applied_action"], i2["applied_action"])
    np.testing.assert_array_equal(o1[:-NU], o2[:-NU])
    np.testing.assert_array_equal(w1.nmpc.estimator().d_hat, w2.nmpc.estimator().d_hat)
    # the plan with d_hat + r is the plan without it moved by about -r (inside the limits;
    # the first half of the horizon: the arm's R weighs |u|^2, not |u - u_r|^2, which
    # the tail of the horizon trades against the terminal cost)
    r = 0.1 * rho * 0.5 * (w1.nmpc.layout.u_high - w1.nmpc.layout.u_low)
    half = w1.nmpc.settings.horizon // 2
    U1, U2 = w1.nmpc.planned_inputs()[:half], w2.nmpc.planned_inputs()[:half]
    lo, hi = w1.nmpc.layout.u_low, w1.nmpc.layout.u_high
    free = np.all((U1 > lo + 1e-6) & (U1 < hi - 1e-6) & (U2 > lo + 1e-6) & (U2 < hi - 1e-6),
                  axis=1)
    assert free.sum() >= len(free) // 2
    shift = U1[free] - U2[free]
    np.testing.assert_allclose(shift, np.broadcast_to(-r, shift.shape),
                               atol=0.2 * np.abs(r).max())
    # over an episode the EKF estimates the same disturbance as without r
    base, *_ = _mean_estimates("ocp", np.zeros(NU))
    with_r, applied, planned = _mean_estimates("ocp", rho)
    np.testing.assert_array_equal(applied[1:], planned[:-1])  # the NMPC's own input
    assert np.all(np.abs(with_r - base) < 0.1 * np.abs(r)), (with_r - base, r)
    # an EKF told u + r converges to d - r (and so cancels r)
    wrong = _mean_estimate_without_the_wrapper(r=r)
    assert np.all(np.abs((wrong - base) + r) < 0.3 * np.abs(r)), (wrong - base, r)


# ---------------------------------------------------------------------------- the pair
@pytest.mark.parametrize("mode", ["action", "ocp"])
def test_the_policy_pair_reproduces_the_wrapper_s_episode(mode):
    steps = 120
    agent = _ElementwiseAgent()
    env = NMPCResidualWrapper(_plain(), mode=mode)
    obs, _ = env.reset(seed=1007)
    wrapped = []
    for _ in range(steps):
        rho, _ = agent.predict(obs)
        obs, _, _, _, info = env.step(rho)
        wrapped.append(info["applied_action"])
    plain = _plain()
    policy = NMPCResidualPolicy(NMPCResidualWrapper(plain, mode=mode).nmpc,
                                _ElementwiseAgent(), mode=mode)
    obs, _ = plain.reset(seed=1007)
    paired = []
    for k in range(steps):
        a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        assert a.dtype == np.float32 and np.all(np.abs(a) <= 1.0)
        obs, *_ = plain.step(a)
        paired.append(a)
    np.testing.assert_array_equal(np.array(paired), np.array(wrapped))
    # the residual mattered: the NMPC alone applies something else on that episode
    alone_env = _plain()
    alone = NMPCResidualWrapper(alone_env, mode=mode).nmpc
    obs, _ = alone_env.reset(seed=1007)
    actions = []
    for k in range(steps):
        a, _ = alone.predict(obs, episode_start=np.array([k == 0]))
        obs, *_ = alone_env.step(a)
        actions.append(a)
    assert np.abs(np.array(wrapped) - np.array(actions)).max() > 1e-3


def test_the_policy_tells_its_nmpc_the_action_the_plant_got():
    """What a real-time plant reports (a plan row, a held input) reaches the NMPC's EKF:
    the next action is the one of an NMPC told the same directly, not the untold one."""
    def pair():
        env = _plain()
        policy = NMPCResidualPolicy(NMPCResidualWrapper(env).nmpc, _ElementwiseAgent())
        obs, _ = env.reset(seed=1010)
        policy.predict(obs, episode_start=np.array([True]))
        obs, *_ = env.step(np.array([0.3, -0.7], dtype=np.float32))
        return policy, obs

    told, obs = pair()
    told.set_applied_action(np.array([0.3, -0.7]))
    direct, _ = pair()
    direct.nmpc.set_applied_action(np.array([0.3, -0.7]))
    untold, _ = pair()
    actions = [p.predict(obs, episode_start=np.array([False]))[0]
               for p in (told, direct, untold)]
    np.testing.assert_array_equal(actions[0], actions[1])
    assert np.abs(actions[0] - actions[2]).max() > 1e-6


def test_the_policy_runs_rows_of_a_batch_as_separate_episodes():
    steps, seeds = 40, (1008, 1009)
    envs = [_plain() for _ in seeds]
    batch = NMPCResidualPolicy(NMPCResidualWrapper(envs[0]).nmpc, _ElementwiseAgent())
    obs = np.stack([e.reset(seed=s)[0] for e, s in zip(envs, seeds)])
    got = []
    for k in range(steps):
        a, _ = batch.predict(obs, episode_start=np.full(2, k == 0))
        got.append(a)
        obs = np.stack([e.step(a[i])[0] for i, e in enumerate(envs)])
    for i, s in enumerate(seeds):
        env = _plain()
        single = NMPCResidualPolicy(NMPCResidualWrapper(env).nmpc, _ElementwiseAgent())
        o, _ = env.reset(seed=s)
        for k in range(steps):
            a, _ = single.predict(o, episode_start=np.array([k == 0]))
            np.testing.assert_array_equal(a, got[k][i])
            o, *_ = env.step(a)


# ---------------------------------------------------------------------------- the kind
def _shipped_runs():
    runs = store.zoo_runs(parse_policy("nmpc-residual").agent, ARM)
    if not runs:
        pytest.skip("no shipped nmpc-residual agent in agents_zoo/")
    return runs


def test_the_kind_parses_to_the_store_s_agent():
    spec = parse_policy("nmpc-residual")
    assert spec.is_rl and spec.is_shipped and spec.mix == "nmpc-residual"
    # the shipped mode's variant (mode "ocp")
    assert (spec.kind, spec.variant, spec.agent) == ("ppo", "nmpc-residual-ocp",
                                                     "ppo-nmpc-residual-ocp")
    assert store.VARIANT_HYPERPARAMS[spec.variant]["env_wrapper"][0][
        "nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper"]["mode"] == "ocp"
    assert "residual" in spec.label()
    assert parse_policy("ppo").mix is None and parse_policy("nmpc-adaptive").mix is None
    # the mixes are not plain agents of the env
    assert not {"ppo-nmpc-residual", "ppo-nmpc-residual-ocp"} & set(store.agent_names())


def test_the_kind_loads_every_shipped_training_seed():
    from nmpc_gym.agents.learned import agent_runs

    runs = _shipped_runs()
    found = agent_runs("nmpc-residual", ARM)
    assert [r.train_seed for r in found] == [r.seed for r in runs]
    env = _plain()
    for run in found:
        policy = make_policy("nmpc-residual", env, run=run)
        assert isinstance(policy, NMPCResidualPolicy)
        kwargs = residual_settings(zoo_layout.read_yaml(
            zoo_layout.run_files(run.folder, ARM)["config_yml"]))
        assert (policy.mode, policy.scale) == (kwargs["mode"], kwargs["scale"])
    # the loaded pair reproduces the wrapper around the same trained model
    policy = make_policy("nmpc-residual", env)
    wrapper = NMPCResidualWrapper(_plain(), mode=policy.mode, scale=policy.scale)
    obs_w, _ = wrapper.reset(seed=1010)
    obs, _ = env.reset(seed=1010)
    for k in range(60):
        a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        rho, _ = policy.agent.predict(obs_w, deterministic=True)
        obs_w, _, _, _, info = wrapper.step(rho)
        np.testing.assert_array_equal(a, info["applied_action"])
        obs, *_ = env.step(a)
    # ALGO:PATH of such a run is loaded as the mix too
    user = make_policy(f"ppo:{found[0].folder}", env)
    assert isinstance(user, NMPCResidualPolicy)


def test_an_env_without_a_shipped_residual_agent_says_so(tmp_path):
    env = gym.make("nmpc_gym/MobileRobot-v0")
    (tmp_path / "zoo").mkdir()
    with pytest.raises(FileNotFoundError,
                       match=r"no shipped ppo-nmpc-residual-ocp agent for "
                             r"nmpc_gym/MobileRobot-v0.*--variant nmpc-residual-ocp"):
        make_policy("nmpc-residual", env, zoo=tmp_path / "zoo")


def test_the_training_seeds_are_disjoint_from_the_board_s():
    from nmpc_gym.evaluation.leaderboard import DEFAULT_EPISODES
    from nmpc_gym.training.rl import EVAL_SEED_OFFSET

    board = set(range(DEFAULT_EPISODES))
    assert board == set(range(16))
    _shipped_runs()
    runs = [r for variant in zoo_layout.NMPC_VARIANTS if variant.startswith("nmpc-residual")
            for env_id in nmpc_gym.ENV_IDS
            for r in store.zoo_runs(f"ppo-{variant}", env_id)]  # both modes', every env
    for run in runs:
        config = json.loads((run.folder / "config.json").read_text())
        seed, n_envs = int(config["seed"]), int(config["n_envs"])
        # the training envs are seeded seed + i, the evaluation env seed + offset
        used = {*range(seed, seed + n_envs), int(config["eval"]["seed"])}
        assert int(config["eval"]["seed"]) == seed + EVAL_SEED_OFFSET
        assert not used & board, (run.folder, sorted(used & board))
        assert seed >= 1000


# ---------------------------------------------------------------------------- training
def test_the_training_program_trains_the_variant_in_rl_zoo3_s_layout(tmp_path):
    pytest.importorskip("stable_baselines3", reason="training needs the rl extra")
    from nmpc_gym.training.rl import main
    from tests.training.test_rl import tiny_argv, tiny_hyperparams

    hp = tiny_hyperparams(tmp_path, "ppo")
    zoo = tmp_path / "store"
    config = main(tiny_argv(zoo, "ppo", hp, "--variant", "nmpc-residual-ocp", "--seed",
                            "1000"))
    folder = zoo / "nmpc-residual" / "ocp" / "ppo" / "nmpc_gym-Arm-v0_1001"
    assert config["folder"] == str(folder) and config["agent"] == "ppo-nmpc-residual-ocp"
    saved = zoo_layout.read_yaml(zoo_layout.run_files(folder, ARM)["config_yml"])
    # rl_zoo3's env_wrapper, so that rl_zoo3.enjoy rebuilds the same env stack
    assert residual_settings(saved) == {"mode": "ocp", "scale": 0.1, "estimator": "adaptive"}
    (run,) = store.zoo_runs("ppo-nmpc-residual-ocp", ARM, root=zoo)
    assert run.env_kwargs == {} and run.seed == 1000
    # the run loads as the mix for the plain env, in the run's mode
    policy = make_policy(f"ppo:{folder}", _plain())
    assert isinstance(policy, NMPCResidualPolicy) and policy.mode == "ocp"
    obs, _ = _plain().reset(seed=1011)
    a, _ = policy.predict(obs, episode_start=np.array([True]))
    assert a.shape == (NU,) and np.all(np.abs(a) <= 1.0)


def test_an_env_wrapper_outside_the_variants_is_refused(tmp_path):
    pytest.importorskip("stable_baselines3", reason="training needs the rl extra")
    import yaml

    from nmpc_gym.training.rl_hyperparams import prepare_hyperparams
    from tests.training.test_rl import tiny_hyperparams

    hp = tiny_hyperparams(tmp_path, "ppo")
    table = yaml.safe_load(hp.read_text())
    table[ARM]["env_wrapper"] = "nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper"
    hp.write_text(yaml.safe_dump(table))
    with pytest.raises(ValueError, match="env_wrapper is only supported as a variant's"):
        prepare_hyperparams("ppo", ARM, hp)


class _ZeroAgent:
    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation)
        return np.zeros(obs.shape[:-1] + (NU,), dtype=np.float32), state


@pytest.mark.parametrize("mode", ["action", "ocp"])
def test_a_zero_residual_is_nmpc_adaptive(mode):
    env, ref_env = _plain(), _plain()
    policy = NMPCResidualPolicy(NMPCResidualWrapper(env, mode=mode).nmpc, _ZeroAgent(), mode)
    reference = make_policy("nmpc-adaptive", ref_env)
    obs, _ = env.reset(seed=1012)
    ref_obs, _ = ref_env.reset(seed=1012)
    for k in range(80):
        a, _ = policy.predict(obs, episode_start=np.array([k == 0]))
        b, _ = reference.predict(ref_obs, episode_start=np.array([k == 0]))
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
        ref_obs, *_ = ref_env.step(b)

"""The policy registry: every kind parses, evaluates in ``nmpc-gym evaluate`` and runs in
the real-time runner; models of any SB3 / sb3-contrib algorithm (``ALGO:PATH``),
``module:factory`` and user-registered kinds, checked against the models run by hand."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents import policy_specs
from nmpc_gym.agents.policy_specs import PolicySpec, unregister_policy_kind
from nmpc_gym.agents.registry import (
    make_policy,
    parse_policy,
    policy_env_kwargs,
    register_policy_kind,
)
from nmpc_gym.evaluation import run as evaluate
from nmpc_gym.evaluation.episodes import make_env, run_episode

sb3 = pytest.importorskip("stable_baselines3")
sb3_contrib = pytest.importorskip("sb3_contrib")

ARM = "nmpc_gym/Arm-v0"
ROBOT = "nmpc_gym/MobileRobot-v0"
STEPS = 20
#: The tiny models: rl_zoo3 name -> constructor (trained 64 steps, saved with model.save).
_ALGOS = {
    "a2c": lambda env: sb3.A2C("MlpPolicy", env, n_steps=8, seed=0,
                               policy_kwargs={"net_arch": [8]}),
    "tqc": lambda env: sb3_contrib.TQC("MlpPolicy", env, buffer_size=200, learning_starts=32,
                                       batch_size=16, seed=0,
                                       policy_kwargs={"net_arch": [8], "n_critics": 2}),
    "ppo_lstm": lambda env: sb3_contrib.RecurrentPPO(
        "MlpLstmPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0,
        policy_kwargs={"net_arch": [8], "lstm_hidden_size": 8}),
}


@pytest.fixture(scope="session")
def tiny_models(tmp_path_factory) -> dict[str, dict[str, str]]:
    """``{env_id: {algo: model zip}}``: tiny models trained here with SB3 / sb3-contrib."""
    root = tmp_path_factory.mktemp("tiny_models")
    out: dict[str, dict[str, str]] = {}
    for env_id in (ARM, ROBOT):
        out[env_id] = {}
        for algo, make in _ALGOS.items():
            env = gym.make(env_id)
            model = make(env)
            model.learn(64)
            path = root / f"{env_id.split('/')[-1]}_{algo}.zip"
            model.save(path)
            env.close()
            out[env_id][algo] = str(path)
    return out


def _load(algo: str, path: str):
    cls = {"a2c": sb3.A2C, "tqc": sb3_contrib.TQC, "ppo_lstm": sb3_contrib.RecurrentPPO}[algo]
    return cls.load(path, device="cpu")


def _by_hand(predict, seed: int) -> tuple[float, int]:
    """``(return, steps)`` of one evaluation episode with ``predict`` called here, the
    recurrent state carried and ``episode_start`` set at the first step."""
    env = make_env(ARM, "default", STEPS)
    obs, _ = env.reset(seed=seed)
    state, start, total, n = None, True, 0.0, 0
    while True:
        action, state = predict(obs, state=state, episode_start=np.array([start]),
                                deterministic=True)
        start = False
        obs, reward, terminated, truncated, _ = env.step(np.asarray(action, np.float64))
        total, n = total + float(reward), n + 1
        if terminated or truncated:
            return total, n


def _evaluate(tmp_path, spec: str, *extra: str) -> list[dict]:
    out = tmp_path / "results.jsonl"
    evaluate.main(["--policy", spec, "--env", ARM, "--episodes", "2", "--seed", "3",
                   "--max-episode-steps", str(STEPS), "--workers", "0", "--no-progress",
                   "--out", str(out), *extra])
    return [json.loads(line) for line in out.read_text().splitlines()]


class Constant:
    """A policy of ``module:factory``: always ``value`` (no other methods)."""

    def __init__(self, nu: int, value: float) -> None:
        self.action = np.full(nu, value, dtype=np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.action.copy(), state


def constant_factory(env: gym.Env) -> Constant:
    """``module:factory`` of the tests: a constant action of 0.25."""
    return Constant(int(env.action_space.shape[0]), 0.25)


def no_predict_factory(env: gym.Env) -> object:
    return object()


# ---------------------------------------------------------------------------- parsing
def test_the_one_parser_tells_algo_path_from_module_factory():
    assert parse_policy("a2c:model.zip") == PolicySpec("a2c:model.zip", "a2c", "model.zip")
    assert parse_policy("ppo_lstm:runs/x").kind == "ppo_lstm"
    tqc = parse_policy("TQC:m.zip")
    assert (tqc.kind, tqc.is_rl, tqc.is_shipped, tqc.label()) == ("tqc", True, False,
                                                                   "TQC (m.zip)")
    f = parse_policy("mypkg.mod:make_policy")
    assert (f.is_factory, f.is_rl, f.path) == (True, False, "mypkg.mod:make_policy")
    shipped = parse_policy("sac-stack")
    assert (shipped.kind, shipped.variant, shipped.is_shipped) == ("sac", "stack", True)
    for name in ("nmpc", "nmpc-pe", "baseline", "random", "zero"):
        assert parse_policy(name).kind == name and not parse_policy(name).is_rl


@pytest.mark.parametrize("spec, message", [
    ("mpc", "unknown policy 'mpc'; known: nmpc, nmpc-cg"),
    ("a2c", "a2c needs a model: a2c:PATH"),
    ("nmpc:x.zip", "takes no path"),
    ("tqc:", "needs a model path"),
    ("not a module:f", "neither ALGO:PATH"),
    ("", "empty policy spec"),
])
def test_an_unknown_spec_lists_the_kinds(spec, message):
    with pytest.raises(ValueError, match=message) as info:
        parse_policy(spec)
    if "known" in message:
        for kind in (*policy_specs.policy_kinds(), "ALGO:PATH", "module:factory", "ppo_lstm"):
            assert kind in str(info.value)


# ---------------------------------------------------------------------------- shipped agents
def test_a_shipped_agent_needs_its_training_env_kwargs():
    """The README's quick start: ``make_policy("ppo", env)`` on an env made with the
    agent's kwargs; a plain env is refused with an error naming them."""
    crane = "nmpc_gym/Crane-v0"
    kwargs = policy_env_kwargs("ppo", crane)
    assert kwargs == {"control_steps": 10}
    with pytest.raises(ValueError, match=r"gym.make\('nmpc_gym/Crane-v0', control_steps=10\)"):
        make_policy("ppo", gym.make(crane))
    env = gym.make(crane, **kwargs)
    policy = make_policy("ppo", env)
    obs, _ = env.reset(seed=0)
    action, _ = policy.predict(obs, episode_start=np.array([True]))
    assert action.shape == env.action_space.shape
    assert policy_env_kwargs("nmpc", crane) == {}


# ---------------------------------------------------------------------------- ALGO:PATH
@pytest.mark.parametrize("algo", list(_ALGOS))
def test_any_sb3_algorithm_evaluates_as_its_own_predict(algo, tiny_models, tmp_path):
    path = tiny_models[ARM][algo]
    records = _evaluate(tmp_path, f"{algo}:{path}")
    assert [r["seed"] for r in records] == [3, 4]
    model = _load(algo, path)
    for r in records:
        assert r["agent"] == f"{algo}:{path}" and r["label"] == f"{algo.upper()} ({path})"
        ret, steps = _by_hand(model.predict, r["seed"])
        assert r["env_steps"] == steps == STEPS
        assert r["return"] == pytest.approx(ret, rel=1e-9, abs=1e-9)


def test_a_recurrent_policy_starts_each_episode_afresh(tiny_models):
    """The LSTM state is carried within an episode (the by-hand run carries it too) and
    reset at each episode's start: the same episode twice gives the same return."""
    path = tiny_models[ARM]["ppo_lstm"]
    env = make_env(ARM, "default", STEPS)
    policy = make_policy(f"ppo_lstm:{path}", env)
    first = run_episode(env, policy, seed=5)
    again = run_episode(env, policy, seed=5)
    ret, _ = _by_hand(_load("ppo_lstm", path).predict, 5)
    assert first["return"] == pytest.approx(ret, rel=1e-9, abs=1e-9)
    assert again["return"] == pytest.approx(ret, rel=1e-9, abs=1e-9)
    # and the state matters: dropping it at every step acts differently
    model = _load("ppo_lstm", path)
    forgetful, _ = _by_hand(lambda o, state, episode_start, deterministic:
                            model.predict(o, state=None, episode_start=np.array([True]),
                                          deterministic=deterministic), 5)
    assert forgetful != pytest.approx(ret, rel=1e-9, abs=1e-9)


def test_a_model_for_another_env_is_an_error_naming_it(tiny_models):
    env = gym.make(ROBOT)
    with pytest.raises(ValueError, match="observations of shape"):
        make_policy(f"a2c:{tiny_models[ARM]['a2c']}", env)


# ---------------------------------------------------------------------------- factories
def test_module_factory_evaluates(tmp_path):
    spec = f"{__name__}:constant_factory"
    records = _evaluate(tmp_path, spec)
    for r in records:
        ret, steps = _by_hand(constant_factory(gym.make(ARM)).predict, r["seed"])
        assert r["label"] == spec and r["env_steps"] == steps
        assert r["return"] == pytest.approx(ret, rel=1e-9, abs=1e-9)


def test_a_bad_factory_is_a_clear_error():
    env = gym.make(ARM)
    with pytest.raises(TypeError, match="has no callable predict"):
        make_policy(f"{__name__}:no_predict_factory", env)
    with pytest.raises(ValueError, match="has no attribute 'nothing'"):
        make_policy(f"{__name__}:nothing", env)
    with pytest.raises(SystemExit, match="cannot import 'no_such_module_xyz'"):
        evaluate.main(["--policy", "no_such_module_xyz:f", "--env", ARM, "--episodes", "1",
                       "--workers", "0", "--no-progress", "--out", "unused.jsonl"])


# ---------------------------------------------------------------------------- registering
def test_a_registered_kind_evaluates_end_to_end(tmp_path):
    made = []

    def factory(env, spec):
        made.append(spec.spec)
        return Constant(int(env.action_space.shape[0]), -0.5)

    register_policy_kind("minus-half", factory, label="constant -0.5",
                         unavailable=lambda plant: None if plant.name == "arm" else "arm only")
    try:
        assert "minus-half" in policy_specs.policy_kinds()
        assert "minus-half" in policy_specs.policy_kinds_help()
        records = _evaluate(tmp_path, "minus-half")
        assert made and made[0] == "minus-half"
        for r in records:
            ret, _ = _by_hand(Constant(2, -0.5).predict, r["seed"])
            assert r["label"] == "constant -0.5"
            assert r["return"] == pytest.approx(ret, rel=1e-9, abs=1e-9)
        with pytest.raises(ValueError, match="arm only"):
            make_policy("minus-half", gym.make(ROBOT))
    finally:
        unregister_policy_kind("minus-half")
    with pytest.raises(ValueError, match="unknown policy"):
        parse_policy("minus-half")


def test_registering_checks_its_arguments():
    with pytest.raises(ValueError, match="built-in policy kind or algorithm"):
        register_policy_kind("nmpc", lambda env, spec: None)
    with pytest.raises(ValueError, match="built-in policy kind or algorithm"):
        register_policy_kind("a2c", lambda env, spec: None)
    with pytest.raises(ValueError, match="letters, digits"):
        register_policy_kind("my:kind", lambda env, spec: None)
    with pytest.raises(TypeError, match="must be callable"):
        register_policy_kind("mine", 3)
    with pytest.raises(TypeError, match="2 positional"):
        register_policy_kind("mine", lambda env: None)
    with pytest.raises(ValueError, match="not a registered policy kind"):
        unregister_policy_kind("nmpc")
    assert "mine" not in policy_specs.policy_kinds()


# ---------------------------------------------------------------------------- real time
def _realtime(tmp_path, policy: str):
    from nmpc_gym.realtime.logger import read_log
    from nmpc_gym.realtime.runner import RunConfig, run

    report = run(RunConfig(ROBOT, duration=1.0, policy=policy, catch_up=1000,
                           log_path=tmp_path / "rt.jsonl"))
    c = report.controller
    assert report.ok and c["policy_errors"] == 0 and c["commands_sent"] > 10, report.format()
    return read_log(report.log_path), c


def _replay(log, predict) -> int:
    """Check every logged command against ``predict`` run here on the logged
    measurements in order (state carried, reset at episode starts); returns how many."""
    commands = {m["seq"]: m["action"] for m in log.of_kind("command")}
    state, checked = None, 0
    for m in log.of_kind("measurement"):
        start = bool(m["episode_start"]) or m["seq"] == 0
        action, state = predict(np.asarray(m["obs"], np.float32),
                                state=None if start else state,
                                episode_start=np.array([start]), deterministic=True)
        if m["seq"] in commands:
            np.testing.assert_allclose(commands[m["seq"]], np.ravel(action), rtol=1e-5,
                                       atol=1e-6)
            checked += 1
    return checked


@pytest.mark.parametrize("algo", ["a2c", "tqc", "ppo_lstm"])
def test_any_sb3_algorithm_runs_in_real_time(algo, tiny_models, tmp_path):
    pytest.importorskip("zmq")
    path = tiny_models[ROBOT][algo]
    log, c = _realtime(tmp_path, f"{algo}:{path}")
    assert c["skipped_measurements"] == 0  # every measurement reached predict, in order
    assert _replay(log, _load(algo, path).predict) == c["commands_sent"]


def test_module_factory_runs_in_real_time(tmp_path):
    pytest.importorskip("zmq")
    log, c = _realtime(tmp_path, f"{__name__}:constant_factory")
    policy = constant_factory(gym.make(ROBOT))
    assert _replay(log, policy.predict) == c["commands_sent"]


def test_the_runner_refuses_an_agent_acting_every_few_samples():
    from nmpc_gym.realtime.controller import check_policy
    from nmpc_gym.realtime.runner import RunConfig

    with pytest.raises(ValueError, match="control_steps=10.*cannot hold one action"):
        check_policy("ppo", "nmpc_gym/Crane-v0")
    with pytest.raises(ValueError, match="control_steps=10"):
        RunConfig("nmpc_gym/Crane-v0", duration=1.0, policy="ppo")
    assert RunConfig(ROBOT, duration=1.0, policy="zero").plant_settings().env_kwargs == {}


def test_a_shipped_agent_without_any_zoo_says_how_to_give_one(monkeypatch, tmp_path):
    """An installation without the checkout's agents_zoo/ and without NMPC_GYM_ZOO: asking
    for a shipped agent names --zoo and the environment variable, not a folder that is
    not there."""
    from nmpc_gym.agents import registry, zoo_layout

    monkeypatch.delenv(zoo_layout.ZOO_ENV_VAR, raising=False)
    monkeypatch.setattr(zoo_layout, "AGENTS_ZOO", tmp_path / "absent")
    assert zoo_layout.default_zoo() is None
    env = gym.make("nmpc_gym/Crane-v0", control_steps=10)
    with pytest.raises(FileNotFoundError, match=r"no zoo of shipped agents.*--zoo PATH.*"
                                                r"NMPC_GYM_ZOO"):
        registry.make_policy("ppo", env)


def test_a_policy_spec_that_is_not_a_string_is_a_type_error():
    from nmpc_gym.agents.registry import parse_policy

    for bad in (5, None, ["nmpc"]):
        with pytest.raises(TypeError, match="a policy spec is a string"):
            parse_policy(bad)


def test_a_zoo_that_is_a_file_is_refused_by_the_evaluation(tmp_path):
    from nmpc_gym.evaluation.run import main as evaluate

    not_a_folder = tmp_path / "agents.zip"
    not_a_folder.write_bytes(b"")
    with pytest.raises(SystemExit, match="is a file: a zoo is a folder of runs"):
        evaluate(["--env", "crane", "--policy", "ppo", "--zoo", str(not_a_folder),
                  "--episodes", "1", "--workers", "0", "--out", str(tmp_path / "r.jsonl")])
    from nmpc_gym.evaluation.leaderboard import main as leaderboard

    with pytest.raises(SystemExit):  # a usage error, before anything runs
        leaderboard(["--quick", "--zoo", str(not_a_folder), "--out", str(tmp_path / "lb")])
    assert not (tmp_path / "lb").exists()

"""Learning the NMPC's model from closed-loop data: the ``nmpc-learned`` agent's model.

    nmpc-gym learn --env nmpc_gym/Arm-v0 --scenario unmodelled [--rounds 3]
        [--episodes 6] [--model mlp|neuro-fuzzy] [--hidden 8] [--rules 6] [--seed 3000]
        [--zoo agents_zoo]

The controllers' friction model is the paper's linear one (eq. 17); where the plant's
friction has another shape (the ``unmodelled`` scenarios), the EKF's input-disturbance
estimate ``d_hat`` carries what the model lacks. With the friction entering the plant as
``u + d + s h(v)`` (``s`` the plant's declared ``friction_sign``), the EKF explains the
plant by ``d_hat + s h_model(v) = d + s h_true(v)``, so each sample of a closed-loop
episode gives a sample of the missing friction::

    h_true(v) - h_nominal(v) = r_model(v) + s (d_hat - d)

(``r_model`` the residual the controller already had; ``d``, the true input disturbance,
is a zero-mean offset and drift per episode, :mod:`nmpc_gym.envs.disturbance`, so it
averages out over episodes; ``v`` from the EKF's estimate, the plant's declared
``friction_velocity``). The estimate lags the friction by a few samples, so
``d_hat`` is taken ``lag`` samples later (``lag="auto"``: the lag whose quick fit explains
the held-out samples best).

The rounds (:func:`learn`): round 0 collects ``episodes`` episodes with the NMPC + EKF of
the nominal model; each round fits the model to all samples so far (warm-started from the
last round), exports it into the controller's model, and collects the next round with that
controller. Two model forms (``model``):

- ``"mlp"`` (agent ``nmpc-learned``): :class:`~nmpc_gym.models.friction_residual.
  FrictionResidualNet`, a residual on the nominal model, exported as ``h_nominal + r``, a
  :class:`~nmpc_gym.models.friction.ResidualFriction`;
- ``"neuro-fuzzy"`` (agent ``nmpc-learned-nf``): the paper's section-6 proposal, a
  Takagi-Sugeno model (:class:`~nmpc_gym.models.neuro_fuzzy.NeuroFuzzyFriction`, ``rules``
  per joint, its Coulomb regressor as wide as the nominal model's smooth switch) of the
  whole friction, fitted to ``h_nominal(v) + target`` (outside the data's range it is
  pulled to the nominal model's shape) and exported as a
  :class:`~nmpc_gym.models.friction.TakagiSugenoFriction`; it replaces the nominal model.
  Its rounds' ``target_rms`` is that of the whole friction (the residual network's: of
  the residual); the errors mean the same for both.

The compiled NMPC and EKF evaluate either with its exact derivative. Every env step of
the collection counts (``env_steps``); the data episodes use seeds ``seed + i`` (default
from 3000, disjoint from the board's 0-15, the tuning's 1000-1015 and the RL evaluation's
10000); the first ``warmup`` samples of each episode (the EKF's transient) are not used.

The result is written as JSON (no pickle) to ``<zoo>/nmpc-learned/<EnvName>/<scenario>.json``
(:func:`learned_path`): the model of every round, the data and fit figures, seeds,
versions and wall time; :func:`load_learned` reads it back.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nmpc_gym.agents.learned_friction import LEARNED_KINDS, learned_path, model_to_record
from nmpc_gym.evaluation.scenarios import get_scenario
from nmpc_gym.models.friction import LinearFrictionParams, ResidualFriction
from nmpc_gym.validation import check_int, check_number

__all__ = ["LearningSettings", "collect", "learn", "main", "samples_from_episodes"]

#: Candidate lags of ``lag="auto"`` [samples].
AUTO_LAGS = (0, 1, 2, 3, 4, 6, 8)
#: The board's episode seeds (never used for data).
BOARD_SEEDS = range(0, 16)


@dataclass(frozen=True)
class LearningSettings:
    """How :func:`learn` collects and fits (see the module docstring)."""

    rounds: int = 3
    """Collect-and-fit rounds (>= 1)."""
    episodes: int = 6
    """Episodes collected per round (>= 1)."""
    model: str = "mlp"
    """The model form: ``"mlp"`` (a residual network, agent ``nmpc-learned``) or
    ``"neuro-fuzzy"`` (a Takagi-Sugeno model of the whole friction, ``nmpc-learned-nf``)."""
    hidden: int = 8
    """Tanh units per joint of the residual network (``model="mlp"``)."""
    rules: int = 6
    """Rules per joint of the neuro-fuzzy model (``model="neuro-fuzzy"``; even, >= 2). 6:
    on the unmodelled robot (development seeds 5000-5007, not the board's) 4 rules tracked
    to 3.54 mm, 6 to 3.41 mm (the residual network 3.38)."""
    lag: int | str = "auto"
    """Samples between a velocity and the disturbance estimate paired with it, or "auto"."""
    seed: int = 3000
    """First data seed (episode i of the collection uses ``seed + i``)."""
    warmup: int = 20
    """Samples at each episode's start left out (the EKF's transient)."""
    weight_decay: float = 1e-4
    """Weight decay of the residual network's fit (on its output weights; the neuro-fuzzy
    fit keeps :func:`~nmpc_gym.models.friction_residual.fit_neuro_fuzzy_friction`'s)."""
    iterations: int = 300
    """L-BFGS iterations per fit."""
    max_episode_steps: int | None = None
    """Cut of the data episodes (None: the env's registered length)."""
    disturbance_speed: float = 20.0
    """The data-collecting EKF's disturbance random-walk densities (``q_disturbance``,
    ``q_disturbance_rate``) times this (> 0): a faster disturbance estimate lags the
    friction less (its noise averages out in the fit); the controller evaluated keeps its
    own."""

    def __post_init__(self):
        check_int("rounds", self.rounds, minimum=1)
        check_int("episodes", self.episodes, minimum=1)
        check_int("hidden", self.hidden, minimum=1)
        check_int("rules", self.rules, minimum=2)
        if self.rules % 2:
            raise ValueError(f"rules must be even (half for each direction), got {self.rules}")
        if self.model not in LEARNED_KINDS:
            raise ValueError(f"model must be one of {sorted(LEARNED_KINDS)}, got "
                             f"{self.model!r}")
        check_int("warmup", self.warmup, minimum=0)
        check_int("seed", self.seed, minimum=0)
        check_number("disturbance_speed", self.disturbance_speed, minimum=0.0,
                     exclusive_minimum=True, finite=True)
        if self.lag != "auto":
            check_int("lag", self.lag, minimum=0)
        last = self.seed + self.rounds * self.episodes
        if self.seed < BOARD_SEEDS.stop and last > BOARD_SEEDS.start:
            raise ValueError(f"data seeds {self.seed}..{last - 1} overlap the board's episode "
                             f"seeds {BOARD_SEEDS.start}..{BOARD_SEEDS.stop - 1}: choose "
                             f"seed >= {BOARD_SEEDS.stop}")

    @property
    def kind(self) -> str:
        """The agent (and zoo folder) of the model form."""
        return LEARNED_KINDS[self.model]

    def data_seeds(self) -> list[int]:
        """Every episode seed the collection uses, round by round."""
        return [self.seed + i for i in range(self.rounds * self.episodes)]


def _effect(spec):
    from nmpc_gym.plants.registry import plant_info

    effect = plant_info(spec).unmodelled
    if effect is None:
        raise ValueError(f"the plant {spec.name!r} declares no friction_velocity and "
                         f"friction_sign (register_plant(..., unmodelled=Unmodelled(...))): "
                         f"nmpc-learned cannot turn its data into friction samples")
    return effect


def collect(env_id: str, scenario: str, friction, seeds, max_episode_steps=None,
            disturbance_speed: float = 1.0) -> dict[str, Any]:
    """Closed-loop episodes of NMPC + EKF with the friction model ``friction`` on the
    scenario's plant (the EKF's disturbance densities times ``disturbance_speed``): per
    episode the EKF's state and disturbance estimates and the applied inputs,
    ``{"episodes": [{"x_hat", "d_hat", "u"}], "env_steps"}``."""
    from dataclasses import replace

    from nmpc_gym.agents.estimator_settings import default_settings
    from nmpc_gym.agents.nmpc import NMPCPolicy

    kwargs = get_scenario(scenario).make_kwargs(env_id)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = gym.make(env_id, **kwargs)
    est = default_settings(env.unwrapped.plant_spec)
    k = float(disturbance_speed)
    est = replace(est, q_disturbance=tuple(k * q for q in est.q_disturbance),
                  q_disturbance_rate=tuple(k * q for q in est.q_disturbance_rate))
    policy = NMPCPolicy.for_env(env, friction=friction, estimator=est)
    episodes, steps = [], 0
    for seed in seeds:
        if int(seed) in BOARD_SEEDS:
            raise ValueError(f"seed {seed} is a board seed (0-15): data must use others")
        obs, _ = env.reset(seed=int(seed))
        X, D, U = [], [], []
        start, done = True, False
        while not done:
            action, _ = policy.predict(obs, episode_start=np.array([start]))
            start = False
            est = policy.estimator(0)
            X.append(np.array(est.x_hat))
            D.append(np.array(est.d_hat))
            U.append(policy.planned_inputs(0)[0])
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            done = terminated or truncated
        episodes.append({"x_hat": np.array(X), "d_hat": np.array(D), "u": np.array(U)})
    env.close()
    return {"episodes": episodes, "env_steps": steps}


def samples_from_episodes(spec, params, friction, base: LinearFrictionParams, episodes,
                          lag: int, warmup: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                          np.ndarray]:
    """``(V, R, G, T)``: velocities, residual-friction targets (module docstring), episode
    index and sample index of the episodes collected with the controller model
    ``friction`` (nominal part ``base``)."""
    effect = _effect(spec)
    sign = np.asarray(effect.friction_sign)
    Vs, Rs, Gs, Ts = [], [], [], []
    for i, ep in enumerate(episodes):
        n = ep["x_hat"].shape[0] - lag
        if n <= warmup:
            continue
        x, d, u = ep["x_hat"][warmup:n], ep["d_hat"][warmup:n], ep["u"][warmup:n]
        d_late = ep["d_hat"][warmup + lag: n + lag]
        V = np.asarray(effect.friction_velocity(x, u + d, params), dtype=np.float64)
        have = _residual_torque(friction, base, V)
        Vs.append(V)
        Rs.append(have + sign * d_late)
        Gs.append(np.full(V.shape[0], i))
        Ts.append(np.arange(warmup, n, dtype=np.float64))
    if not Vs:
        raise ValueError("no samples: the episodes are shorter than warmup + lag")
    return np.concatenate(Vs), np.concatenate(Rs), np.concatenate(Gs), np.concatenate(Ts)


def _residual_torque(friction, base, V) -> np.ndarray:
    """``h_model(v) - h_nominal(v)`` per row of ``V``."""
    if friction is base:
        return np.zeros_like(V)
    return _nominal_torque(friction, V) - _nominal_torque(base, V)


def _nominal_torque(model, V) -> np.ndarray:
    """``h(v)`` of a friction model per row of ``V`` (a linear one through the kernel)."""
    if isinstance(model, LinearFrictionParams):
        model = ResidualFriction(model)
    return model.evaluate(V)[0]


def _choose_lag(spec, params, friction, base, episodes, warmup, hidden) -> tuple[int, dict]:
    from nmpc_gym.models.friction_residual import fit_friction_residual

    scores = {}
    for lag in AUTO_LAGS:
        V, R, G, T = samples_from_episodes(spec, params, friction, base, episodes, lag,
                                           warmup)
        fit = fit_friction_residual(V, R, hidden=hidden, iterations=60, groups=G, times=T)
        rel = [e / s if s > 0 else 0.0 for e, s in zip(fit.validation_rmse, fit.target_rms)]
        scores[lag] = float(np.mean(rel))
    return min(scores, key=scores.get), scores


def learn(env_id: str, scenario: str = "unmodelled", settings: LearningSettings | None = None,
          progress: bool = True) -> dict[str, Any]:
    """Collect, fit and repeat (module docstring); returns the record that
    :func:`save_record` writes (``"rounds"``: each round's model, data and fit)."""
    from nmpc_gym.models.friction_residual import fit_friction_residual, fit_neuro_fuzzy_friction

    st = settings or LearningSettings()
    t0 = time.perf_counter()
    probe = gym.make(env_id)
    spec = probe.unwrapped.plant_spec
    params = spec.params_cls()  # the controller's nominal params
    probe.close()
    _effect(spec)
    base = spec.controller_friction()
    if not isinstance(base, LinearFrictionParams):
        raise ValueError(f"{env_id}: nmpc-learned corrects a linear controller friction model "
                         f"(LinearFrictionParams), the plant's is {type(base).__name__}")
    seeds = st.data_seeds()
    friction = base
    net = None
    parts: list[tuple] = []  # each episode's samples (the lag is fixed after round 0)
    rounds: list[dict] = []
    env_steps = 0
    lag = st.lag
    lag_scores = None
    for k in range(st.rounds):
        got = collect(env_id, scenario, friction, seeds[k * st.episodes:(k + 1) * st.episodes],
                      st.max_episode_steps, st.disturbance_speed)
        env_steps += got["env_steps"]
        if lag == "auto":
            lag, lag_scores = _choose_lag(spec, params, friction, base, got["episodes"],
                                          st.warmup, st.hidden)
        parts += [samples_from_episodes(spec, params, friction, base, [ep], lag, st.warmup)
                  for ep in got["episodes"]]
        V = np.concatenate([p[0] for p in parts])
        R = np.concatenate([p[1] for p in parts])
        G = np.concatenate([np.full(p[0].shape[0], i) for i, p in enumerate(parts)])
        T = np.concatenate([p[3] for p in parts])
        if st.model == "neuro-fuzzy":  # the whole friction: nominal + the residual target
            fit = fit_neuro_fuzzy_friction(
                V, _nominal_torque(base, V) + R, rules=st.rules,
                tanh_velocity=base.smoothing_velocity or 0.01, iterations=st.iterations,
                seed=k, init=net, groups=G, times=T, prior=ResidualFriction(base))
            net = fit.net
            friction = net.export()
        else:
            fit = fit_friction_residual(V, R, hidden=st.hidden, weight_decay=st.weight_decay,
                                        iterations=st.iterations, seed=k, init=net, groups=G,
                                        times=T)
            net = fit.net
            # the data's velocity range, 0 included (friction vanishes at rest: r(0) = 0)
            lo = np.minimum(V.min(axis=0), 0.0)
            hi = np.maximum(V.max(axis=0), 0.0)
            hi = np.where(hi > lo, hi, lo + 1e-9)
            friction = net.export(base, (lo, hi))
        rounds.append({
            "round": k, "env_steps": env_steps, "samples": fit.samples,
            "train_rmse": fit.train_rmse, "validation_rmse": fit.validation_rmse,
            "target_rms": fit.target_rms, "seeds": seeds[k * st.episodes:(k + 1) * st.episodes],
            "model": model_to_record(friction),
        })
        if progress:
            print(f"{st.kind} {env_id} {scenario}: round {k + 1}/{st.rounds}, "
                  f"{env_steps} env steps, {fit.samples} samples, held-out RMSE "
                  f"{', '.join(f'{e:.3g}' for e in fit.validation_rmse)} of target RMS "
                  f"{', '.join(f'{s:.3g}' for s in fit.target_rms)}", flush=True)
    import nmpc_gym

    return {
        "format": 1, "kind": st.kind, "env_id": env_id, "scenario": scenario,
        "settings": asdict(st), "lag": int(lag), "lag_scores": lag_scores,
        "env_steps": env_steps, "data_seeds": seeds, "rounds": rounds,
        "model": rounds[-1]["model"], "wall_time_s": time.perf_counter() - t0,
        "versions": {"nmpc_gym": getattr(nmpc_gym, "__version__", "?"),
                     "numpy": np.__version__, "python": platform.python_version()},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def save_record(record: dict[str, Any], zoo: str | Path) -> Path:
    """Write ``record`` to its :func:`learned_path` under ``zoo`` (atomically)."""
    path = learned_path(record["env_id"], record["scenario"], zoo, record["kind"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1, default=_json_default) + "\n")
    tmp.replace(path)
    return path


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def main(argv=None) -> int:
    """``nmpc-gym learn``: learn and save the model of one env and scenario (or several)."""
    import argparse

    from nmpc_gym.agents.zoo_layout import AGENTS_ZOO, default_zoo

    p = argparse.ArgumentParser(prog="nmpc-gym learn", description=(
        "Fit the nmpc-learned agents' friction model from closed-loop NMPC + EKF "
        "episodes of a scenario's plant (data seeds disjoint from the board's): a residual "
        "network (--model mlp, agent nmpc-learned) or a neuro-fuzzy model of the whole "
        "friction (--model neuro-fuzzy, agent nmpc-learned-nf)."))
    p.add_argument("--env", action="append", required=True,
                   help="env id or short name (repeatable)")
    p.add_argument("--scenario", action="append", default=None,
                   help="scenario (repeatable; default unmodelled)")
    d = LearningSettings()
    p.add_argument("--rounds", type=int, default=d.rounds)
    p.add_argument("--episodes", type=int, default=d.episodes, help="episodes per round")
    p.add_argument("--model", choices=sorted(LEARNED_KINDS), default=d.model,
                   help="model form (default mlp)")
    p.add_argument("--hidden", type=int, default=d.hidden, help="tanh units per joint (mlp)")
    p.add_argument("--rules", type=int, default=d.rules,
                   help="rules per joint (neuro-fuzzy; even)")
    p.add_argument("--seed", type=int, default=d.seed, help="first data seed (>= 16)")
    p.add_argument("--lag", default="auto", help='"auto" or samples >= 0')
    p.add_argument("--disturbance-speed", type=float, default=d.disturbance_speed,
                   help="the data-collecting EKF's disturbance densities times this")
    p.add_argument("--warmup", type=int, default=d.warmup,
                   help="samples left out at each episode's start")
    p.add_argument("--zoo", type=Path, default=None,
                   help=f"output zoo (default: the agent zoo, {AGENTS_ZOO.name}/)")
    args = p.parse_args(argv)
    try:
        if args.lag != "auto" and not args.lag.isdigit():
            raise ValueError(f"--lag must be \"auto\" or an int >= 0, got {args.lag!r}")
        st = LearningSettings(rounds=args.rounds, episodes=args.episodes, model=args.model,
                              hidden=args.hidden, rules=args.rules,
                              seed=args.seed,
                              lag=args.lag if args.lag == "auto" else int(args.lag),
                              disturbance_speed=args.disturbance_speed, warmup=args.warmup)
        for s in args.scenario or ["unmodelled"]:
            get_scenario(s)
        from nmpc_gym.envs.registry import resolve_env_id

        env_ids = list(dict.fromkeys(resolve_env_id(e) for e in args.env))
    except (TypeError, ValueError) as exc:
        p.error(str(exc))
    zoo = args.zoo or default_zoo() or AGENTS_ZOO
    for env_id in env_ids:
        for scenario in args.scenario or ["unmodelled"]:
            record = learn(env_id, scenario, st)
            record["command"] = "nmpc-gym learn " + " ".join(
                sys.argv[1:] if argv is None else argv)
            path = save_record(record, zoo)
            print(f"wrote {path} ({record['env_steps']} env steps, "
                  f"{record['wall_time_s']:.0f} s)")
    return 0


"""The distilled NMPC (``nmpc-distilled``): MLP policies trained by DAgger to imitate
NMPC + adaptive EKF (:mod:`nmpc_gym.training.distill`), loaded through the agent store.

The shipped ones live in the zoo's ``distilled/`` folder (:func:`distilled_zoo`,
``agents_zoo/distilled/`` of a checkout), in rl_zoo3's layout as PPO runs::

    <zoo>/distilled/ppo/<EnvName>_<training seed + 1>/

so that :func:`nmpc_gym.agents.store.zoo_runs` reads them (``zoo_runs("ppo", env_id,
root=distilled_zoo())``) and :func:`nmpc_gym.agents.agent_loading.load_run` loads them
like any PPO agent (their ``VecNormalize`` observation statistics included). The
evaluation reaches them with ``--policy ppo --zoo agents_zoo/distilled`` (every training
seed) or ``--policy ppo:agents_zoo/distilled/ppo/<EnvName>_<id>`` (one run).

Importing this module needs numpy alone; loading a policy needs the rl extra.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nmpc_gym.agents import zoo_layout
from nmpc_gym.agents.store import ZooRun, zoo_runs

__all__ = ["DISTILLED_FOLDER", "NumpyActor", "distilled_runs", "distilled_zoo",
           "make_distilled_policy"]

#: The subfolder of an agent zoo holding the distilled runs.
DISTILLED_FOLDER = "distilled"


def distilled_zoo(zoo: str | Path | None = None) -> Path:
    """The folder of the distilled runs: ``<zoo>/distilled`` (``zoo`` default: the store's
    :func:`~nmpc_gym.agents.zoo_layout.default_zoo`); a ``zoo`` without a ``distilled/``
    subfolder that holds ``ppo/`` runs itself (the folder ``python -m train.distill -f``
    wrote) is that folder.

    :raises FileNotFoundError: when there is no zoo (saying how to give one).
    :raises TypeError: when ``zoo`` is not a path.
    """
    if zoo is not None and not isinstance(zoo, (str, Path)):
        raise TypeError(f"zoo must be a path (a folder of agents in rl_zoo3's layout), "
                        f"got {zoo!r}")
    root = zoo_layout.require_zoo(zoo)
    if not (root / DISTILLED_FOLDER).is_dir() and (root / "ppo").is_dir():
        return root
    return root / DISTILLED_FOLDER


def distilled_runs(env_id: str, zoo: str | Path | None = None) -> list[ZooRun]:
    """The complete distilled runs for ``env_id``, sorted by training seed (``[]`` when
    there are none)."""
    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be an env id string, got {env_id!r}")
    return zoo_runs("ppo", env_id, root=distilled_zoo(zoo))


def _env_id(env: Any) -> str:
    spec = getattr(env, "spec", None)
    if spec is None or not getattr(spec, "id", None):
        raise ValueError("the distilled policy needs an env made with gym.make (its spec "
                         "names the env id the policy was trained on)")
    return str(spec.id)


def make_distilled_policy(env: Any, seed: int | None = None, zoo: str | Path | None = None
                          ) -> Any:
    """The distilled NMPC for ``env`` (made with ``gym.make(env_id)``, the default
    observation): the run of training seed ``seed`` (``None``: the lowest shipped one),
    loaded through the store (:func:`nmpc_gym.agents.agent_loading.load_run`: a
    :class:`~nmpc_gym.agents.agent_loading.LoadedAgent` whose ``predict`` gives actions
    in [-1, 1]).

    :raises FileNotFoundError: when there is no distilled run for the env (or seed); the
        message says how to train one.
    :raises ValueError: when ``env`` does not fit the run (another env id, observation or
        action mode).
    :raises TypeError: for a ``seed`` that is not an integer.
    """
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise TypeError(f"seed must be a training seed (an integer >= 0) or None, got "
                        f"{seed!r}")
    env_id = _env_id(env)
    runs = distilled_runs(env_id, zoo)
    where = distilled_zoo(zoo)
    train = (f"train one with `python -m train.distill --env {env_id} --seed "
             f"{0 if seed is None else seed} -f {where}`")
    if not runs:
        raise FileNotFoundError(f"no distilled NMPC for {env_id} in {where}; {train}")
    if seed is not None:
        runs = [r for r in runs if r.seed == seed]
        if not runs:
            have = [r.seed for r in distilled_runs(env_id, zoo)]
            raise FileNotFoundError(f"no distilled NMPC of training seed {seed} for "
                                    f"{env_id} in {where} (training seeds there: {have}); "
                                    f"{train}")
    from nmpc_gym.agents.agent_loading import load_run

    return load_run(runs[0], env)


def distilled_kind(env: Any, spec: Any) -> Any:
    """``factory(env, spec)`` of the policy kind ``nmpc-distilled`` (for
    :func:`nmpc_gym.agents.policy_specs.register_policy_kind`): the lowest training seed's
    run of the default zoo."""
    return make_distilled_policy(env)


class NumpyActor:
    """The deterministic action of a loaded MLP agent (``LoadedAgent`` of an SB3
    ``MlpPolicy`` with tanh or ReLU layers and no frame stack, e.g. a distilled NMPC)
    computed in numpy: the same normalisation (``VecNormalize``: ``(obs - mean) /
    sqrt(var + eps)`` clipped to +-``clip_obs``), layers and clipping to [-1, 1] as its
    ``predict(..., deterministic=True)``, without torch's per-call overhead. Weights are
    copied at construction (float64).

    :raises TypeError: for an agent whose policy is not a plain MLP actor of that kind.
    """

    def __init__(self, agent: Any) -> None:
        import torch

        policy = getattr(getattr(agent, "model", None), "policy", None)
        net = getattr(getattr(policy, "mlp_extractor", None), "policy_net", None)
        head = getattr(policy, "action_net", None)
        if net is None or not isinstance(head, torch.nn.Linear) \
                or getattr(agent, "frame_stack", 1) != 1 or getattr(agent, "recurrent", False):
            raise TypeError(f"NumpyActor needs a loaded SB3 MlpPolicy agent without frame "
                            f"stack or recurrence, got {type(agent).__name__}")
        if getattr(policy, "squash_output", False):
            raise TypeError("NumpyActor does not handle squashed (tanh) outputs")
        acts = {torch.nn.Tanh: np.tanh, torch.nn.ReLU: lambda v: np.maximum(v, 0.0)}
        self.layers: list[tuple[np.ndarray, np.ndarray, Any]] = []
        for module in net:
            if isinstance(module, torch.nn.Linear):
                self.layers.append((module.weight.detach().double().numpy().T.copy(),
                                    module.bias.detach().double().numpy().copy(), None))
            elif type(module) in acts and self.layers and self.layers[-1][2] is None:
                w, b, _ = self.layers[-1]
                self.layers[-1] = (w, b, acts[type(module)])
            else:
                raise TypeError(f"NumpyActor handles Linear, Tanh and ReLU layers, got "
                                f"{type(module).__name__}")
        self.layers.append((head.weight.detach().double().numpy().T.copy(),
                            head.bias.detach().double().numpy().copy(), None))
        vn = getattr(agent, "vecnormalize", None)
        if vn is not None and vn.norm_obs:
            self.mean = np.asarray(vn.obs_rms.mean, dtype=np.float64)
            self.scale = 1.0 / np.sqrt(np.asarray(vn.obs_rms.var, dtype=np.float64)
                                       + vn.epsilon)
            self.clip = float(vn.clip_obs)
        else:
            self.mean, self.scale, self.clip = None, None, None
        low = np.asarray(agent.model.action_space.low, dtype=np.float64)
        high = np.asarray(agent.model.action_space.high, dtype=np.float64)
        self.low, self.high = low, high

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The actions (float32, clipped to the action space; batched like
        ``observation``) and ``state`` unchanged."""
        x = np.asarray(observation, dtype=np.float64)
        if self.mean is not None:
            x = np.clip((x - self.mean) * self.scale, -self.clip, self.clip)
        for w, b, act in self.layers:
            x = x @ w + b
            if act is not None:
                x = act(x)
        return np.clip(x, self.low, self.high).astype(np.float32), state

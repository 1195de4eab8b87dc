"""The one store of trained RL agents: rl-baselines3-zoo's layout, any of its algorithms.

An agent zoo is a folder laid out as ``rl_zoo3`` writes and reads it: the shipped agents
(:data:`AGENTS_ZOO`, ``agents_zoo/`` of a checkout), the runs of ``nmpc-gym train`` and
*any* log folder of ``python -m rl_zoo3.train -f FOLDER``. So ::

    python -m rl_zoo3.enjoy --algo ppo --env nmpc_gym/MobileRobot-v0 --gym-packages nmpc_gym \\
        -f agents_zoo --exp-id 1 -n 1000 --no-render

replays the shipped PPO agent of the robot, and :func:`zoo_runs` / :func:`load_run` read a
run that ``rl_zoo3.train`` wrote. One run of ``algo`` on ``env_id`` is the folder::

    <root>/[<variant>/]<algo>/<EnvName>_<exp id>/  (EnvName: env_id with "/" -> "-",
        <EnvName>.zip                                 e.g. nmpc_gym-MobileRobot-v0)
        <EnvName>/config.yml      hyperparameters (rl_zoo3's saved_hyperparams)
        <EnvName>/args.yml        the run's arguments (``seed``, ``env_kwargs``, ...)
        <EnvName>/vecnormalize.pkl  VecNormalize statistics (observations, rewards)
        config.json               this project's record (only in runs of ``nmpc-gym
                                  train``: versions, budget, wall time, ``complete``)
        evaluations.npz           SB3 EvalCallback learning curve

The model of a run is chosen by ``rl_zoo3.enjoy``'s rules: ``<EnvName>.zip``, else
``best_model.zip``, else the newest ``rl_model_<steps>_steps.zip``. A run of ``nmpc-gym
train`` (training seed ``s`` is exp id ``s + 1``) counts only once its ``config.json``
says it is complete; a run of ``rl_zoo3.train`` once it has a model. Agents trained with
other env arguments than the plain ones (a *variant*: the residual-action agents,
``gym.make(..., action="residual")``, the frame-stacked ``frame_stack: 4`` ones) live in a
subfolder of the same layout (:data:`VARIANTS`; agent names ``ppo-residual``,
``ppo-stack``). The agents on top of an NMPC (``nmpc-residual``: a residual over NMPC +
adaptive EKF, trained with rl_zoo3's ``env_wrapper``
:class:`~nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper`) live in their variants'
subfolders too (:data:`~nmpc_gym.agents.zoo_layout.NMPC_VARIANTS`, agent names
``ppo-nmpc-residual``, ``ppo-nmpc-residual-ocp``); they are policy kinds of their own
(:data:`NMPC_MIXES`), not plain agents of :func:`agent_names`.

**Trust.** Model zips and ``vecnormalize.pkl`` are pickles: loading one runs the code it
names. Load agent folders only from sources you trust. The file names a ``config.json``
gives (``model``, ``vecnormalize``) are resolved inside the agent's folder only.

Importing this module needs numpy alone (PyYAML to read runs); :func:`algo_class` and
:data:`ALGO_NAMES` need the rl extra (``pip install 'nmpc_gym[rl]'``: torch,
stable-baselines3, sb3_contrib, rl_zoo3). The layout's folders and files are
:mod:`nmpc_gym.agents.zoo_layout`; loading an agent, :mod:`nmpc_gym.agents.agent_loading`
(:func:`load_run` is also reached here, imported on first use).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.agents.zoo_layout import (
    NMPC_VARIANTS,
    VARIANTS,
    _read_json,
    _read_mapping,
    _variant_root,
    env_name,
    is_complete,
    model_path,
    require_zoo,
    run_files,
    saved_env_kwargs,
)

if TYPE_CHECKING:  # pragma: no cover
    from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = [
    "ALGO_NAMES",  # noqa: F822 - computed on first use (module __getattr__)
    "NMPC_MIXES",
    "STANDALONE_MIXES",
    "RL_EXTRA",
    "SHIPPED_ALGOS",
    "SHIPPED_ENV_IDS",
    "SHIPPED_SEEDS",
    "SHIPPED_SET",
    "VARIANT_ENV_KWARGS",
    "VARIANT_HYPERPARAMS",
    "ZOO_ALGOS",
    "ZooRun",
    "agent_name",
    "agent_names",
    "algo_class",
    "import_rl_zoo3",
    "learning_curve",
    "load_run",  # noqa: F822 - imported on first use (module __getattr__)
    "parse_agent",
    "zoo_runs",
]

#: How to install what loading an agent needs.
RL_EXTRA = "pip install 'nmpc_gym[rl]'"
#: The algorithms of the shipped agents (the agent names of :func:`agent_names`).
SHIPPED_ALGOS = ("ppo", "sac", "td3")
#: The ``gym.make`` keyword arguments that make each variant.
VARIANT_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "": {}, "residual": {"action": "residual"}, "stack": {}}
#: The hyperparameters each variant sets over its algorithm's file (rl-zoo keys, saved in
#: the run's ``config.yml`` so that ``rl_zoo3.enjoy`` rebuilds the same env stack):
#: ``stack`` gives a memoryless MLP policy the last 4 observations (``VecFrameStack`` on
#: the normalised observations, oldest first, zeros before the episode's first).
VARIANT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "": {}, "residual": {}, "stack": {"frame_stack": 4}}
#: The residual agents over NMPC + adaptive EKF (:mod:`nmpc_gym.agents.residual_nmpc`):
#: rl_zoo3's ``env_wrapper`` runs the NMPC under the agent, in mode ``"action"`` (the
#: residual added to the NMPC's action) or ``"ocp"`` (a known disturbance in its problem).
_RESIDUAL_WRAPPER = "nmpc_gym.agents.residual_nmpc.NMPCResidualWrapper"
for _variant, _mode in (("nmpc-residual", "action"), ("nmpc-residual-ocp", "ocp")):
    VARIANT_ENV_KWARGS[_variant] = {}
    VARIANT_HYPERPARAMS[_variant] = {"env_wrapper": [{_RESIDUAL_WRAPPER: {
        "mode": _mode, "scale": 0.1, "estimator": "adaptive"}}]}
del _variant, _mode
#: The mixes of NMPC and RL the store holds: policy kind -> ``(algo, variant)`` of its runs
#: (variants of :data:`~nmpc_gym.agents.zoo_layout.NMPC_VARIANTS`). The ``nmpc-residual``
#: kind is the shipped mode's variant: mode ``"ocp"`` (on the arm's board episodes it came
#: closer to ``nmpc-adaptive`` than mode ``"action"``; docs/mixed.md).
NMPC_MIXES: dict[str, tuple[str, str]] = {"nmpc-residual": ("ppo", "nmpc-residual-ocp"),
                                          "nmpc-distilled": ("ppo", "distilled")}
#: The distilled NMPC (:mod:`nmpc_gym.training.distill`): a plain PPO-layout MLP policy of
#: the env (no NMPC under it), trained by DAgger from NMPC + adaptive EKF.
VARIANT_ENV_KWARGS["distilled"] = {}
VARIANT_HYPERPARAMS["distilled"] = {}
#: The mixes whose runs act on the env alone (loaded as plain agents).
STANDALONE_MIXES = frozenset({"nmpc-distilled"})
#: The groups of the shipped training set, ``(algo, variant)`` in priority order; which
#: envs each group trains on, each plant declares (the ``zoo`` of its
#: :class:`~nmpc_gym.plants.offers.Training`).
SHIPPED_GROUPS: tuple[tuple[str, str], ...] = (
    ("ppo", ""), ("ppo", "residual"), ("sac", ""), ("td3", ""), ("ppo", "stack"))
SHIPPED_SEEDS = (0, 1, 2)


def _shipped_set() -> tuple[tuple[str, ...], tuple[tuple[str, str, tuple[str, ...]], ...]]:
    """The shipped plants' env ids (in name order) and the shipped set, from the plants'
    declarations (:func:`nmpc_gym.plants.registry.declared_envs`; nothing resolved)."""
    from nmpc_gym.plants.registry import declared_envs, declared_training

    envs = declared_envs(shipped_only=True)
    ids = tuple(env.id for _, env in envs)
    groups = []
    for algo, variant in SHIPPED_GROUPS:
        name = f"{algo}-{variant}" if variant else algo
        members = tuple(env.id for plant, env in envs
                        if name in getattr(declared_training(plant), "zoo", ()))
        if members:
            groups.append((algo, variant, members))
    return ids, tuple(groups)


#: The shipped training set, what ``nmpc-gym train-sweep`` trains into ``agents_zoo/``:
#: ``(algo, variant, env ids)`` in priority order, each with the seeds
#: :data:`SHIPPED_SEEDS`; the leaderboard notes a missing member. The envs are those of
#: the shipped plants (:data:`SHIPPED_ENV_IDS`, ``nmpc_gym.ENV_IDS``) whose declaration
#: lists the group's agent (``Training.zoo``).
SHIPPED_ENV_IDS, SHIPPED_SET = _shipped_set()

#: rl_zoo3's algorithm names (``rl_zoo3.utils.ALGOS`` of rl_zoo3 2.9; a test compares the
#: two) -> ``(module, class)``. Read here instead of importing rl_zoo3: its import patches
#: Gymnasium's ``TimeLimit`` for the whole process (``rl_zoo3.gym_patches``), and it
#: imports torch.
ZOO_ALGOS: dict[str, tuple[str, str]] = {
    "a2c": ("stable_baselines3", "A2C"), "ddpg": ("stable_baselines3", "DDPG"),
    "dqn": ("stable_baselines3", "DQN"), "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"), "td3": ("stable_baselines3", "TD3"),
    "ars": ("sb3_contrib", "ARS"), "crossq": ("sb3_contrib", "CrossQ"),
    "qrdqn": ("sb3_contrib", "QRDQN"), "tqc": ("sb3_contrib", "TQC"),
    "trpo": ("sb3_contrib", "TRPO"), "ppo_lstm": ("sb3_contrib", "RecurrentPPO"),
}

_sbx_names: tuple[str, ...] | None = None


def _sbx_algos() -> tuple[str, ...]:
    """SBX's algorithms as ``sbx_<name>`` where sbx is installed (rl_zoo3 2.x itself does
    not list SBX, stable-baselines3 in Jax); ``()`` without it."""
    global _sbx_names
    if _sbx_names is None:
        import importlib.util

        names: list[str] = []
        if importlib.util.find_spec("sbx") is not None:
            import sbx

            for name in getattr(sbx, "__all__", ()):
                cls = getattr(sbx, name, None)
                if isinstance(cls, type) and hasattr(cls, "load"):
                    names.append(f"sbx_{name.lower()}")
        _sbx_names = tuple(names)
    return _sbx_names


def _algo_table() -> dict[str, tuple[str, str]]:
    """Every loadable algorithm name -> ``(module, class)``."""
    table = dict(ZOO_ALGOS)
    for name in _sbx_algos():
        table[name] = ("sbx", name)
    return table


def import_rl_zoo3(module: str = "rl_zoo3") -> Any:
    """The rl_zoo3 module ``module``, imported without rl_zoo3's process-wide replacement of
    Gymnasium's ``TimeLimit`` (``rl_zoo3.gym_patches``, for old gym versions; it adds a
    ``TimeLimit.truncated`` info key to every env made afterwards, in this process): the
    originals are put back once rl_zoo3 is imported. ``ImportError`` naming the extra
    without it."""
    import importlib

    import gymnasium.envs.registration
    import gymnasium.wrappers
    import gymnasium.wrappers.common

    places = (gymnasium.wrappers, gymnasium.wrappers.common, gymnasium.envs.registration)
    saved = [(place, place.__dict__.get("TimeLimit")) for place in places]
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{module} needs the rl extra: {RL_EXTRA} ({exc})") from exc
    finally:
        for place, original in saved:
            if original is not None:
                place.TimeLimit = original
            else:  # rl_zoo3 added a name the module did not have
                place.__dict__.pop("TimeLimit", None)


def __getattr__(name: str) -> Any:
    # ALGO_NAMES is computed on first use: SBX is looked for only then
    if name == "ALGO_NAMES":
        return tuple(_algo_table())
    # load_run (documented as this module's) lives in agent_loading, which stands on this
    # module: imported on first use
    if name == "load_run":
        from nmpc_gym.agents.agent_loading import load_run

        return load_run
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def algo_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 (or sb3_contrib, SBX) class of the rl_zoo3 algorithm ``name`` (``"ppo"``,
    ``"ppo_lstm"``, ``"tqc"``, ...).

    :raises ValueError: for a name rl_zoo3 does not know (the message lists those it does).
    :raises ImportError: without the rl extra.
    """
    if not isinstance(name, str):
        raise TypeError(f"an algorithm is named by a string, got {name!r}")
    table = _algo_table()
    key = name.strip().lower()
    if key not in table:
        raise ValueError(f"unknown algorithm {name!r}; rl_zoo3 knows {sorted(table)} "
                         f"(installed with {RL_EXTRA})")
    module, cls_name = table[key]
    import importlib

    try:
        lib = importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"the algorithm {key!r} needs {module}: {RL_EXTRA} ({exc})") \
            from exc
    if module == "sbx":  # sbx_<name>: the class of that lower-case name
        return next(getattr(lib, n) for n in lib.__all__ if f"sbx_{n.lower()}" == key)
    return getattr(lib, cls_name)


def _known_algo(algo: str) -> bool:
    return algo in SHIPPED_ALGOS or algo in _algo_table()


# ---------------------------------------------------------------------------- agent names
def agent_names() -> tuple[str, ...]:
    """Every shipped agent name: ``("ppo", "sac", "td3", "ppo-residual", ...)``."""
    return tuple(agent_name(algo, v) for v in VARIANTS for algo in SHIPPED_ALGOS)


def agent_name(algo: str, variant: str = "") -> str:
    """``("ppo", "")`` -> ``"ppo"``; ``("ppo", "residual")`` -> ``"ppo-residual"``."""
    return f"{algo}-{variant}" if variant else algo


def parse_agent(agent: str) -> tuple[str, str]:
    """``"ppo-residual"`` -> ``("ppo", "residual")``; ``"ppo_lstm"`` -> ``("ppo_lstm", "")``.

    The algorithm is any of :data:`ALGO_NAMES`. Raises ``ValueError`` for an unknown
    algorithm or variant."""
    if not isinstance(agent, str):
        raise TypeError(f"an agent is named by a string, got {agent!r}")
    algo, _, variant = agent.strip().lower().partition("-")
    if not _known_algo(algo):
        raise ValueError(f"unknown agent {agent!r}: the algorithm must be one of rl_zoo3's "
                         f"{sorted(_algo_table())} (shipped agents: {list(agent_names())})")
    if variant not in VARIANTS and variant not in NMPC_VARIANTS:
        raise ValueError(f"unknown agent {agent!r}: the variant must be one of "
                         f"{[v for v in (*VARIANTS, *NMPC_VARIANTS) if v]} or none (agents: "
                         f"{list(agent_names())}; on top of the NMPC: {list(NMPC_MIXES)})")
    return algo, variant



# ---------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class ZooRun:
    """One complete run of a zoo."""

    agent: str
    """Agent name: ``"ppo"``, ``"ppo-residual"``, ``"ppo_lstm"``."""
    algo: str
    """rl_zoo3 algorithm name (one of :data:`ALGO_NAMES`)."""
    variant: str
    """``""`` (plain), ``"residual"`` or ``"stack"``."""
    env_id: str
    """Env id, e.g. ``"nmpc_gym/Crane-v0"``."""
    seed: int
    """Training seed (``args.yml``'s ``seed``)."""
    folder: Path
    """The run's folder (rl_zoo3 layout)."""
    model_file: Path
    """The model :func:`model_path` chooses (``<folder>/<EnvName>.zip`` for a finished run)."""
    env_kwargs: dict = field(default_factory=dict)
    """``gym.make`` keyword arguments the agent was trained with (:func:`saved_env_kwargs`),
    e.g. ``{"action": "residual", "control_steps": 10}``."""
    n_timesteps: int = 0
    """Env steps trained."""
    config: dict = field(default_factory=dict)
    """The project's ``config.json`` of the run (``{}`` for a run of ``rl_zoo3.train``)."""
    exp_id: int = 0
    """rl_zoo3's ``--exp-id`` of the run (the number its folder name ends with)."""

    def __post_init__(self) -> None:
        if not self.exp_id:
            object.__setattr__(self, "exp_id", self.seed + 1)

    @property
    def vecnormalize_file(self) -> Path | None:
        """The run's ``VecNormalize`` statistics, ``None`` when it has none."""
        path = run_files(self.folder, self.env_id)["vecnormalize"]
        return path if path.is_file() else None


def _read_run(folder: Path, algo: str, variant: str, env_id: str) -> ZooRun | None:
    if not is_complete(folder, env_id):
        return None
    files = run_files(folder, env_id)
    try:
        config = _read_json(files["config_json"])
        args = _read_mapping(files["args_yml"])
        env_kwargs = saved_env_kwargs(files["params"])
    except (OSError, ValueError, TypeError):
        return None
    exp_id = int(folder.name.rsplit("_", 1)[1])
    if config:  # a run of nmpc-gym train: exp id = training seed + 1
        seed = int(config.get("seed", exp_id - 1))
        if seed + 1 != exp_id:  # renamed by hand: the folder name is what rl_zoo3 uses
            return None
        steps = int(config.get("num_timesteps_done", config.get("n_timesteps", 0)))
    else:  # a run of rl_zoo3.train: any exp id, the seed of its arguments
        seed = int(args.get("seed") or 0)
        steps = int(args.get("n_timesteps") or 0)
        if steps <= 0:
            steps = int(_read_mapping(files["config_yml"]).get("n_timesteps") or 0)
    model = files["model"] if config else model_path(folder, env_id)
    return ZooRun(agent=agent_name(algo, variant), algo=algo, variant=variant, env_id=env_id,
                  seed=seed, folder=folder, model_file=model, env_kwargs=env_kwargs,
                  n_timesteps=steps, config=config, exp_id=exp_id)


def zoo_runs(agent: str, env_id: str, root: Path | str | None = None) -> list[ZooRun]:
    """The complete runs of ``agent`` (``"ppo"``, ``"td3-residual"``, ``"ppo_lstm"``, ...)
    on ``env_id`` in the zoo ``root`` (default :func:`default_zoo`; ``FileNotFoundError``
    saying how to give one when there is none), sorted by training seed and exp id;
    ``[]`` when there are none (a ``root`` that does not exist holds none). ``root``
    may be any log folder of ``rl_zoo3.train``."""
    algo, variant = parse_agent(agent)
    if root is not None and Path(root).exists() and not Path(root).is_dir():
        raise ValueError(f"the zoo {root} is a file: a zoo is a folder of runs in rl_zoo3's "
                         f"layout (a log folder of rl_zoo3.train or a copy of agents_zoo/)")
    base = _variant_root(require_zoo() if root is None else Path(root), variant) / algo
    if not base.is_dir():
        return []
    name = env_name(env_id)
    runs = []
    for folder in base.glob(f"{name}_[0-9]*"):
        suffix = folder.name[len(name) + 1:]
        if not folder.is_dir() or not suffix.isdigit() or int(suffix) < 1:
            continue
        run = _read_run(folder, algo, variant, env_id)
        if run is not None:
            runs.append(run)
    return sorted(runs, key=lambda r: (r.seed, r.exp_id))


def learning_curve(run: ZooRun) -> tuple[np.ndarray, np.ndarray]:
    """``(timesteps, mean evaluation return)`` of ``run`` from its ``evaluations.npz``
    (deterministic returns on the run's evaluation episodes; empty arrays if it has none)."""
    path = run_files(run.folder, run.env_id)["evaluations"]
    if not path.is_file():
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    with np.load(path) as data:
        steps = np.asarray(data["timesteps"], dtype=np.int64).reshape(-1)
        results = np.asarray(data["results"], dtype=float)
    means = results.reshape(len(steps), -1).mean(axis=1) if len(steps) else np.zeros(0)
    return steps, means

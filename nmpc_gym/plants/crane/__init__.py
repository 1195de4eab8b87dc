"""The paper's small 2D cable crane (section 4.2): a load on three ropes, two winches,
winch friction, rope lengths and rates measured, flatness-based moves of the load.

Its parts: ``model`` (params, kernels, spec), ``reference``, ``env`` (with ``features``
and ``drawing``), ``baseline``, ``plots`` (its episode figure), ``scenarios`` (its
mismatch and sweeps), ``tuning`` (its NMPC + EKF defaults). Importing this package
declares the plant ``"crane"`` (:func:`~nmpc_gym.plants.registry.register_plant`); the
heavy parts are named lazily, so the import is cheap (no numba).
"""

from nmpc_gym.plants.crane.scenarios import MISMATCH, SWEEPS, UNMODELLED
from nmpc_gym.plants.offers import Baseline, PlantEnv, Training
from nmpc_gym.plants.registry import register_plant

__all__ = ["CRANE_SPEC", "CraneModel", "CraneParams"]

register_plant(
    "nmpc_gym.plants.crane.model:CRANE_SPEC", name="crane",
    env=PlantEnv("nmpc_gym/Crane-v0", "nmpc_gym.plants.crane.env:CraneEnv",
                 max_episode_steps=1500),
    baseline=Baseline("flatness-pd",
                      "nmpc_gym.plants.crane.baseline:FlatnessFeedforward.for_env"),
    plot="nmpc_gym.plants.crane.plots:plot_crane",
    mismatch=MISMATCH,
    sweeps=SWEEPS,
    unmodelled=UNMODELLED,
    tuning="nmpc_gym.plants.crane.tuning:TUNING",
    training=Training(episode_steps=150, steps_per_s={"ppo": 650.0, "sac": 250.0, "td3": 300.0},
                      zoo=("ppo", "ppo-residual", "sac", "td3", "ppo-stack")),
)


def __getattr__(name: str):
    """The model's names, imported on first use:
    ``CRANE_SPEC``, ``CraneModel``, ``CraneParams``."""
    if name in __all__:
        from nmpc_gym.plants.crane import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

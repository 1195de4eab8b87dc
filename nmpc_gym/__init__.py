"""nmpc_gym: NMPC + EKF and RL on the robot arm, cable crane and mobile robot of
"Mixed Hard and Soft Techniques in Nonlinear Control".

Importing the package imports the plant declarations (:mod:`nmpc_gym.plants.registry`:
the subpackages of :mod:`nmpc_gym.plants` and the plugins of the entry-point group
``nmpc_gym.plants``) and registers every env they declare with Gymnasium: the shipped
``nmpc_gym/Arm-v0``, ``nmpc_gym/Crane-v0`` and ``nmpc_gym/MobileRobot-v0``
(:data:`ENV_IDS`), with the native vector env
(:class:`~nmpc_gym.envs.vector.TrackingVectorEnv`) as their ``vector_entry_point``. A
plant declared later (a user plant's module) gets its env registered when it is
declared. The import is cheap: the declarations name their heavy parts lazily (no numba,
no torch).
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"


class VectorEntryPoint:
    """The ``vector_entry_point`` of a declared env: ``gym.make_vec(id, num_envs,
    vectorization_mode="vector_entry_point", **kwargs)`` makes
    ``TrackingVectorEnv(entry_point, num_envs=num_envs, **kwargs)``
    (:mod:`nmpc_gym.envs.vector`, imported on first use)."""

    def __init__(self, entry_point):
        self.entry_point = entry_point

    def __call__(self, num_envs: int = 1, **kwargs):
        from nmpc_gym.envs.vector import TrackingVectorEnv

        return TrackingVectorEnv(self.entry_point, num_envs=num_envs, **kwargs)

    def __eq__(self, other):
        return type(other) is type(self) and other.entry_point == self.entry_point

    def __hash__(self):
        return hash(("VectorEntryPoint", self.entry_point))

    def __repr__(self) -> str:
        return f"VectorEntryPoint({self.entry_point!r})"


def _register_env(env) -> None:
    """Register a declared env (:class:`~nmpc_gym.plants.offers.PlantEnv`) with
    Gymnasium (an id registered already is left as it is)."""
    if env.id not in registry:
        register(id=env.id, entry_point=env.entry_point,
                 max_episode_steps=env.max_episode_steps,
                 vector_entry_point=VectorEntryPoint(env.entry_point) if env.vector else None)


def _declare() -> tuple[str, ...]:
    from nmpc_gym.plants import registry as plants

    plants.watch_envs(_register_env)
    shipped = tuple(env.id for _, env in plants.declared_envs(shipped_only=True))
    plants.load_plugins()
    return shipped


#: The env ids of the shipped plants (the subpackages of :mod:`nmpc_gym.plants`, in name
#: order), from their declarations.
ENV_IDS = _declare()

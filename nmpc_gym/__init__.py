"""nmpc_gym: NMPC + EKF and RL on the robot arm, cable crane and mobile robot of
"Mixed Hard and Soft Techniques in Nonlinear Control".

Importing the package registers the environments ``nmpc_gym/Arm-v0``,
``nmpc_gym/Crane-v0`` and ``nmpc_gym/MobileRobot-v0`` with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENVS = (
    ("nmpc_gym/Arm-v0", "nmpc_gym.plants.arm.env:ArmEnv", "ArmVectorEnv", 400),
    ("nmpc_gym/Crane-v0", "nmpc_gym.plants.crane.env:CraneEnv", "CraneVectorEnv", 1500),
    ("nmpc_gym/MobileRobot-v0", "nmpc_gym.plants.mobile_robot.env:MobileRobotEnv",
     "MobileRobotVectorEnv", 1000),
)

#: The registered environment ids.
ENV_IDS = tuple(env_id for env_id, *_ in _ENVS)

for _env_id, _entry_point, _vector, _steps in _ENVS:
    if _env_id not in registry:
        # gym.make_vec(id, num_envs, vectorization_mode="vector_entry_point") steps all
        # sub-envs in one compiled call (nmpc_gym.envs.vector)
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=_steps,
                 vector_entry_point=f"nmpc_gym.envs.vector:{_vector}")

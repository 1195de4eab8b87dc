"""nmpc_gym: NMPC + EKF and RL on the robot arm, cable crane and mobile robot of
"Mixed Hard and Soft Techniques in Nonlinear Control".

Importing the package registers the environments ``nmpc_gym/Arm-v0``,
``nmpc_gym/Crane-v0`` and ``nmpc_gym/MobileRobot-v0`` with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENVS = (
    ("nmpc_gym/Arm-v0", "nmpc_gym.envs.arm:ArmEnv", 400),
    ("nmpc_gym/Crane-v0", "nmpc_gym.envs.crane:CraneEnv", 1500),
    ("nmpc_gym/MobileRobot-v0", "nmpc_gym.envs.mobile_robot:MobileRobotEnv", 1000),
)

#: The registered environment ids.
ENV_IDS = tuple(env_id for env_id, _, _ in _ENVS)

for _env_id, _entry_point, _steps in _ENVS:
    if _env_id not in registry:
        register(id=_env_id, entry_point=_entry_point, max_episode_steps=_steps)

algo: ppo
device: cpu
env: nmpc_gym/MobileRobot-v0
env_kwargs: {}
gym_packages:
- nmpc_gym
log_folder: distilled
n_timesteps: 58897
seed: 0
variant: distilled

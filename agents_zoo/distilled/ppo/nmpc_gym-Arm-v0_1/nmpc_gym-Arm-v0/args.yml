algo: ppo
device: cpu
env: nmpc_gym/Arm-v0
env_kwargs: {}
gym_packages:
- nmpc_gym
log_folder: distilled
n_timesteps: 38400
seed: 0
variant: distilled

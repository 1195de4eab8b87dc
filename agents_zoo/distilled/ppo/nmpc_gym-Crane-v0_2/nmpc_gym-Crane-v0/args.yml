algo: ppo
device: cpu
env: nmpc_gym/Crane-v0
env_kwargs: {}
gym_packages:
- nmpc_gym
log_folder: distilled
n_timesteps: 71377
seed: 1
variant: distilled

algo: ppo
device: cpu
env: nmpc_gym/Crane-v0
env_kwargs: {}
gym_packages:
- nmpc_gym
log_folder: distilled
n_timesteps: 69153
seed: 2
variant: distilled

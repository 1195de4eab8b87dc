algo: ppo
conf_file: train/hyperparams/ppo_nmpc_residual.yml
device: cpu
env: nmpc_gym/Crane-v0
env_kwargs: {}
eval_episodes: 5
eval_freq: 4096
gym_packages:
- nmpc_gym
log_folder: agents_zoo
n_timesteps: 61440
num_threads: 1
save_freq: 6144
seed: 1001
tensorboard_log: ''
variant: nmpc-residual-ocp
vec_env: dummy

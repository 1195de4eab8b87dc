algo: ppo
conf_file: train/hyperparams/ppo.yml
device: cpu
env: nmpc_gym/Crane-v0
env_kwargs:
  control_steps: 10
eval_episodes: 5
eval_freq: 53248
gym_packages:
- nmpc_gym
log_folder: agents_zoo
n_timesteps: 1000000
num_threads: 1
save_freq: 102400
seed: 2
tensorboard_log: ''
variant: stack
vec_env: dummy

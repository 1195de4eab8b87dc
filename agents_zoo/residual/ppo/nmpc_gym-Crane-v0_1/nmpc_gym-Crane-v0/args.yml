algo: ppo
conf_file: runs/hp_lin/ppo.yml
device: cpu
env: nmpc_gym/Crane-v0
env_kwargs:
  action: residual
  control_steps: 10
eval_episodes: 5
eval_freq: 53248
gym_packages:
- nmpc_gym
log_folder: runs/zoo_lin
n_timesteps: 1000000
num_threads: 1
save_freq: 102400
seed: 0
tensorboard_log: ''
variant: residual
vec_env: dummy

algo: td3
conf_file: train/hyperparams/td3.yml
device: cpu
env: nmpc_gym/MobileRobot-v0
env_kwargs: {}
eval_episodes: 5
eval_freq: 10000
gym_packages:
- nmpc_gym
log_folder: agents_zoo
n_timesteps: 200000
num_threads: 1
save_freq: 20000
seed: 2
tensorboard_log: ''
variant: plain
vec_env: dummy

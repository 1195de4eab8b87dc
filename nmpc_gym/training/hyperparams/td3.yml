# TD3 hyperparameters for the nmpc_gym envs, in the rl-baselines3-zoo layout (one entry
# per env id; `normalize`, `noise_type`, `noise_std`, `policy_kwargs` and `env_kwargs` are
# read as rl_zoo3 reads them; `python -m rl_zoo3.train --algo td3 --conf-file
# nmpc_gym/training/hyperparams/td3.yml ...`).
#
# Budget: 200k env steps per run, with the same data collection as SAC (see sac.yml):
# n_envs=8 and one gradient step per vector step (update-to-data ratio 1/8; the actor is
# updated every second step, policy_delay=2). Measured on the shared 2-core machine: 330
# env steps/s wall, 500 per CPU-second on the arm (n_envs=4, ratio 1/4: 190 wall), i.e.
# 7-12 min per run.
nmpc_gym/Arm-v0: &td3_defaults
  n_timesteps: 200000
  policy: MlpPolicy
  n_envs: 8
  train_freq: 1
  gradient_steps: 1
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  learning_rate: 0.001
  buffer_size: 200000
  learning_starts: 10000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  # Gaussian exploration noise of 0.1 of the action range (the arm's joint-speed limit
  # ends episodes under wider noise)
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[64, 64])"

nmpc_gym/Crane-v0:
  <<: *td3_defaults
  env_kwargs:
    control_steps: 10    # 20 ms control period, see ppo.yml

nmpc_gym/MobileRobot-v0:
  <<: *td3_defaults
  gamma: 0.995

# SAC hyperparameters for the nmpc_gym envs (rl-baselines3-zoo layout: one entry per
# env id; `normalize` and `policy_kwargs` are read as rl_zoo3 reads them).
# Budgets are those of the shipped agents in agents_zoo/sac/ (2-core CPU machine).
nmpc_gym/Arm-v0: &sac_defaults
  n_timesteps: 30000
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  learning_rate: 0.001
  buffer_size: 50000
  learning_starts: 1000
  batch_size: 256
  tau: 0.01
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[64, 64])"

nmpc_gym/Crane-v0:
  <<: *sac_defaults

nmpc_gym/MobileRobot-v0:
  <<: *sac_defaults

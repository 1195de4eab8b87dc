# PPO hyperparameters for the nmpc_gym envs (rl-baselines3-zoo layout: one entry per
# env id; `normalize` and `policy_kwargs` are read as rl_zoo3 reads them).
# Budgets are those of the shipped agents in agents_zoo/ppo/ (2-core CPU machine).
nmpc_gym/Arm-v0: &ppo_defaults
  n_timesteps: 1000000
  policy: MlpPolicy
  n_envs: 4
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-2.0, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

nmpc_gym/Crane-v0:
  <<: *ppo_defaults

nmpc_gym/MobileRobot-v0:
  <<: *ppo_defaults

batch_size: 256
clip_range: 0.2
ent_coef: 0.0
env_kwargs:
  control_steps: 10
frame_stack: 4
gae_lambda: 0.95
gamma: 0.99
learning_rate: lin_0.0003
max_grad_norm: 0.5
n_envs: 8
n_epochs: 10
n_steps: 512
n_timesteps: 1000000
normalize: '{''norm_obs'': True, ''norm_reward'': True}'
policy: MlpPolicy
policy_kwargs: dict(log_std_init=-1.5, net_arch=dict(pi=[64, 64], vf=[64, 64]))
vf_coef: 0.5

env_kwargs: {}
n_envs: 1
n_timesteps: 38400
normalize: '{''norm_obs'': True, ''norm_reward'': False}'
policy: MlpPolicy
policy_kwargs: dict(log_std_init=-1.5, net_arch=dict(pi=[64, 64], vf=[64, 64]))

batch_size: 256
buffer_size: 200000
env_kwargs: {}
gamma: 0.995
gradient_steps: 1
learning_rate: 0.001
learning_starts: 10000
n_envs: 8
n_timesteps: 200000
noise_std: 0.1
noise_type: normal
normalize: '{''norm_obs'': True, ''norm_reward'': True}'
policy: MlpPolicy
policy_kwargs: dict(net_arch=[64, 64])
tau: 0.005
train_freq: 1

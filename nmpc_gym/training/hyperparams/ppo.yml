# PPO hyperparameters for the nmpc_gym envs, in the rl-baselines3-zoo layout (one entry
# per env id; `normalize`, `policy_kwargs` and `env_kwargs` are read as rl_zoo3 reads them),
# so `python -m rl_zoo3.train --algo ppo --env nmpc_gym/Arm-v0 --gym-packages nmpc_gym
# --conf-file nmpc_gym/training/hyperparams/ppo.yml` trains with the same settings as `nmpc-gym train`.
# The residual-action variant (agents_zoo/residual/) uses the same entries plus the env
# kwarg action="residual".
#
# Budget: 1M env steps per run. Measured on the 2-core x86_64 machine (torch 1 thread,
# shared with other jobs, load 2-3, a full core per run): about 1400 env steps/s on the
# arm (collection dominates: n_epochs=1 gave 1490), 1200 on the robot and 630 on the crane
# with control_steps=10 (its ten 2 ms samples per env step are most of the time), i.e.
# 12-27 min per run.
nmpc_gym/Arm-v0: &ppo_defaults
  n_timesteps: 1000000
  policy: MlpPolicy
  # 8 envs x 512 steps = rollouts of 4096 steps (10 arm episodes of 400 steps): enough
  # decorrelated samples per update at a cost dominated by the env steps, not the updates
  n_envs: 8
  n_steps: 512
  # VecNormalize on observations (features of very different scales) and rewards
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  batch_size: 256        # 16 minibatches per epoch
  n_epochs: 10           # SB3 default; the updates cost less than the collection
  gamma: 0.99            # arm dt 25 ms: looks ~2.5 s (100 steps) ahead
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0          # exploration comes from the Gaussian's std alone
  vf_coef: 0.5
  max_grad_norm: 0.5
  # small initial std (exp(-1.5) = 0.22 of the action range): wide random torques drive the
  # arm into its joint-speed limit and the robot off its reference within a few steps;
  # 64x64 tanh MLPs (SB3's default size for PPO) are plenty for these low-dimensional plants
  policy_kwargs: "dict(log_std_init=-1.5, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

nmpc_gym/Crane-v0:
  <<: *ppo_defaults
  # the crane samples at 2 ms: one action is held for 10 samples (20 ms control period),
  # so an episode is 150 decisions and gamma=0.99 looks ~2 s ahead, the length of a move
  # (at 2 ms it would look 0.2 s ahead); recorded in each run's args.yml
  # the learning rate falls linearly to 0 over the budget (rl-zoo's lin_): the residual
  # agent, training seed 0, 16 episodes (python -m evaluate.run --env crane --policy
  # ppo-residual --episodes 16): 0.66 mm RMSE IQM against 1.31 mm at the constant 3e-4 the
  # other envs keep. Tried and dropped: reward_scale 0.002 (a 2 mm reward peak instead of
  # the 5 mm error scale), 2.24 mm on the same seed and episodes.
  learning_rate: lin_0.0003
  env_kwargs:
    control_steps: 10

nmpc_gym/MobileRobot-v0:
  <<: *ppo_defaults
  # 1000-step episodes at 20 ms: gamma=0.995 looks ~4 s (200 steps) ahead
  gamma: 0.995
  gae_lambda: 0.98

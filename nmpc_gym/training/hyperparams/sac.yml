# SAC hyperparameters for the nmpc_gym envs, in the rl-baselines3-zoo layout (one entry
# per env id; `normalize`, `policy_kwargs` and `env_kwargs` are read as rl_zoo3 reads them;
# `python -m rl_zoo3.train --algo sac --conf-file nmpc_gym/training/hyperparams/sac.yml ...`).
#
# Budget: 200k env steps per run. SB3 SAC with train_freq=1, gradient_steps=1, n_envs=1
# (one update per env step) is far too slow for the shipped set on 2 cores: measured 43
# env steps/s here (64x64 networks; 256x256: slower still), about 160 on an idle machine.
# With n_envs=8 and one gradient step per vector step (an update-to-data ratio of 1/8:
# 25k updates of 256 samples over the run) it measured 220-300 env steps per CPU-second on
# the arm and 260 on the crane (control_steps=10; nmpc-gym train, after the random
# warm-up, which runs at 820) on the same shared machine (n_envs=4, ratio 1/4: 140-170;
# 256x256 networks at n_envs=4: 85), i.e. 11-15 min per run.
nmpc_gym/Arm-v0: &sac_defaults
  n_timesteps: 200000
  policy: MlpPolicy
  n_envs: 8
  train_freq: 1          # every vector step (8 env steps) ...
  gradient_steps: 1      # ... one update: update-to-data ratio 1/8, what the budget allows
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  learning_rate: 0.001   # few updates: a larger step than SB3's 3e-4
  buffer_size: 200000    # the whole run (at most ~300 MB for the crane's 181 observations)
  learning_starts: 10000 # random actions first (1250 vector steps)
  batch_size: 256
  tau: 0.01
  gamma: 0.99            # arm dt 25 ms: ~2.5 s ahead
  ent_coef: auto
  # 64x64: SB3's 256x256 cost 2.5x as much per update for these low-dimensional plants
  policy_kwargs: "dict(net_arch=[64, 64])"

nmpc_gym/Crane-v0:
  <<: *sac_defaults
  # Entropy coefficient tuned automatically from 0.01 instead of SB3's 1.0: with 1/8
  # updates per env step, alpha needed ~50k env steps (a quarter of the budget) to fall
  # from 1.0 to the ~0.002 it settles at (train/ent_coef in progress.csv of the runs with
  # `auto`), and those steps learned a near-random policy: the auto-from-1.0 runs reached
  # 3.2x (crane) and 2.0x (robot) the zero policy against TD3's 10x and 8.5x.
  ent_coef: auto_0.01
  # 20 ms control period (10 samples of 2 ms per action): gamma=0.99 looks ~2 s ahead
  env_kwargs:
    control_steps: 10

nmpc_gym/MobileRobot-v0:
  <<: *sac_defaults
  ent_coef: auto_0.01    # see Crane-v0
  gamma: 0.995           # 1000-step episodes at 20 ms: ~4 s ahead

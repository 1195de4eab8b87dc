# PPO hyperparameters of the residual agents over NMPC + adaptive EKF (the variants
# nmpc-residual and nmpc-residual-ocp: rl_zoo3's env_wrapper NMPCResidualWrapper, set by the
# variant), in the rl-baselines3-zoo layout:
#
#   nmpc-gym train --algo ppo --variant nmpc-residual --env nmpc_gym/Arm-v0 --seed 1000 \
#       --hyperparams train/hyperparams/ppo_nmpc_residual.yml --ship
#
# Training seeds 1000, 1001, 1002 (exp ids 1001-1003): the training envs are seeded
# seed + i and the evaluation env seed + 10000, all apart from the board's episode seeds
# 0-15.
#
# Budget: 80k env steps per run (the plain PPO agents take 1M). The NMPC runs in every env
# step (about 0.5 ms on the arm with its adaptive EKF); a run takes a few minutes on one
# core. The residual starts near zero (the policy's last layer is initialised small), so
# training starts from the NMPC's own behaviour; a small initial std (exp(-1) = 0.37 of
# the residual's reach, the reach 0.1 of the action range) keeps the exploration from
# driving the plant far from its reference.
nmpc_gym/Arm-v0: &residual_defaults
  n_timesteps: 80000
  policy: MlpPolicy
  # 4 envs x 512 steps = rollouts of 2048 steps (5 arm episodes): about 40 updates in 80k
  n_envs: 4
  n_steps: 512
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  batch_size: 128
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 0.0003
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-1.0, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

# the NMPC controls every 2 ms sample (no control_steps): 1500-step episodes
nmpc_gym/Crane-v0:
  <<: *residual_defaults
  gamma: 0.995

nmpc_gym/MobileRobot-v0:
  <<: *residual_defaults
  gamma: 0.995
  gae_lambda: 0.98

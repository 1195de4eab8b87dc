"""Evaluation programs of nmpc_gym: ``nmpc-gym evaluate`` evaluates any policy with
``predict()`` on seeded episodes and scenarios (a shipped RL agent with every training seed
of it in the zoo, in the env interface it was trained with); ``nmpc-gym leaderboard``
is the main job (NMPC + EKF, the classical baselines, the shipped RL
agents and the zero and random policies on every env and scenario, aggregated over
training seeds x episodes with rliable and normalised between the zero policy and NMPC +
EKF, written as ``reports/leaderboard.{md,html,json}``); :mod:`nmpc_gym.evaluation.plots` draws the
paper-style figures."""

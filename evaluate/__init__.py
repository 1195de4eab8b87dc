"""Evaluation programs of nmpc_gym: ``python -m evaluate.run`` evaluates any policy with
``predict()`` on seeded episodes and scenarios (a shipped RL agent with every training seed
of it in the zoo, in the env interface it was trained with); ``python -m
evaluate.leaderboard`` is the main job (NMPC + EKF, the classical baselines, the shipped RL
agents and the zero and random policies on every env and scenario, aggregated over
training seeds x episodes with rliable and normalised between the zero policy and NMPC +
EKF, written as ``reports/leaderboard.{md,html,json}``); :mod:`evaluate.plots` draws the
paper-style figures."""

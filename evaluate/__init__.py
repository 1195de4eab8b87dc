"""Evaluation programs of nmpc_gym: ``python -m evaluate.run`` evaluates any policy with
``predict()`` on seeded episodes and scenarios; ``python -m evaluate.leaderboard`` is the
main job (NMPC + EKF, the classical baselines and the shipped RL agents on every env and
scenario, written as ``reports/leaderboard.{md,html,json}``); :mod:`evaluate.plots` draws
the paper-style figures."""

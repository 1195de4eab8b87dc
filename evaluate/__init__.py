"""The evaluation programs (in a checkout: ``python -m evaluate.run``, ``evaluate.leaderboard``,
``evaluate.robustness``, ``evaluate.tune``); installed as ``nmpc-gym evaluate``, ... Their
library code is :mod:`nmpc_gym.evaluation`."""

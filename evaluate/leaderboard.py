"""``python -m evaluate.leaderboard``: ``nmpc-gym leaderboard``."""

from nmpc_gym.commands import run_program

run_program(__name__, "leaderboard")

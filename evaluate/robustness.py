"""``python -m evaluate.robustness``: ``nmpc-gym robustness``."""

from nmpc_gym.commands import run_program

run_program(__name__, "robustness")

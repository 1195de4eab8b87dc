"""``python -m train.rl``: ``nmpc-gym train`` (:mod:`nmpc_gym.training.rl`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "train")

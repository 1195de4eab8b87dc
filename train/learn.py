"""``python -m train.learn``: ``nmpc-gym learn`` (:mod:`nmpc_gym.training.learned_model`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "learn")

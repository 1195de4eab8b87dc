"""``python -m train.sweep``: ``nmpc-gym train-sweep`` (:mod:`nmpc_gym.training.sweep`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "train-sweep")

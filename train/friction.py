"""``python -m train.friction``: ``nmpc-gym train-friction`` (:mod:`nmpc_gym.training.friction`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "train-friction")

"""``python -m train.distill``: ``nmpc-gym distill`` (:mod:`nmpc_gym.training.distill`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "distill")

"""``python -m evaluate.tune``: ``nmpc-gym tune`` (:mod:`nmpc_gym.evaluation.tune`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "tune")

"""``python -m evaluate.run``: ``nmpc-gym evaluate`` (:mod:`nmpc_gym.evaluation.run`)."""

from nmpc_gym.commands import run_program

run_program(__name__, "evaluate")

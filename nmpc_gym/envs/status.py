"""Named codes of the compiled env step's termination slot (``out[-1]``, see
:mod:`nmpc_gym.envs._kernels`).

A step's code is :attr:`StepCode.RUNNING` (0) while the episode goes on,
:attr:`StepCode.REFUSED_ACTION` (-1) for an action with a non-finite entry (nothing is
stepped; the env raises), and ``k >= 1`` for a termination: the env's
``termination_reasons[k - 1]`` (the plant's own reasons, from its ``status`` kernel,
then ``"reference_lost"`` where the env has a ``max_tracking_error``, then
``"numerical_divergence"``; their codes are per env, :func:`termination_reason` names
them).
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["StepCode", "termination_reason"]


class StepCode(IntEnum):
    """The fixed codes of a step (terminations are ``>= 1``, per env)."""

    RUNNING = 0
    """The state is admissible: the episode goes on (the plant's ``status`` kernel
    returns it for an admissible state, too)."""
    REFUSED_ACTION = -1
    """The action has a non-finite entry: nothing was stepped."""


def termination_reason(reasons: tuple[str, ...], code: int) -> str | None:
    """The termination reason of a step's ``code`` among the env's ``reasons`` (None
    while running). Raises ``ValueError`` for a code that is no termination of these
    reasons (e.g. :attr:`StepCode.REFUSED_ACTION`)."""
    code = int(code)
    if code == StepCode.RUNNING:
        return None
    if not 1 <= code <= len(reasons):
        raise ValueError(f"step code {code} is no termination: the codes are "
                         f"{int(StepCode.RUNNING)} (running) and 1..{len(reasons)} "
                         f"({', '.join(reasons)})")
    return reasons[code - 1]

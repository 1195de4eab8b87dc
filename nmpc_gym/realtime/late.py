"""Which input the plant applies in each interval, when commands are on time and when not.

The plant integrates the interval ``j -> j+1`` with one input, chosen by
:class:`InputChoice` from the newest command received (the command that answers
measurement ``s``: its action and, from an NMPC, its plan, the actions it planned for the
samples ``s+1, s+2, ...``). With ``k = j - s`` the samples since that command's
measurement:

===========  ==========================================================================
applied      when
===========  ==========================================================================
``command``  a command not applied yet, for this very sample (``k = 0``: on time); in
             ``late="hold"`` mode also a late one (its action, as it stands)
``plan``     ``late="plan"`` (the default) and the newest command has a plan row ``k``
             (``1 <= k <= len(plan)``): the input it planned for this sample, aligned to
             the command's own sample, whether the command arrived late or not at all
             since (``plan_row = k``)
``hold``     no new command and the newest has no plan (an RL agent's) or
             ``late="hold"``: its action is held while it was applied at most
             ``hold_timeout`` samples ago; with a plan that ran out
             (``k > len(plan)``): its last row, for at most ``hold_timeout`` samples
``safe``     before the first command, and after those ``hold_timeout`` held samples
             (``hold_timeout=0``: at once when the plan runs out)
===========  ==========================================================================

Why the plan's last row is held before the safe action: the crane's NMPC plans 10
samples (rows 1-9 after its action), so a 10-sample stall outlasts the plan by one
sample, and one sample of the safe action (static rope torques) during a move doubles the
run's tracking RMSE, where holding the last planned torques costs nothing measurable
(:mod:`~nmpc_gym.realtime.lockstep`: 2.0x against 1.0x for a stall at 1 s of the default
move).

A command for an older measurement than one already received is *stale* and never
reaches the choice (:class:`~nmpc_gym.realtime.deadlines.DeadlineBook` says so): a late
answer cannot override a newer one. A command is used only in the episode it was computed
in (:meth:`InputChoice.new_episode`): after a reset, until the first command of the new
episode arrives, the safe action is applied (holding the old episode's last torques on
the crane where the reset put it, or applying its plan, would throw the load about:
after a 10-sample stall at each episode start that gave 14x the tracking RMSE).

Everything here is data in, decision out (no clock, no sockets), so the plant process and
the lock-step runs of :mod:`~nmpc_gym.realtime.lockstep` choose the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmpc_gym.realtime.messages import APPLIED, MAX_PLAN_ROWS

__all__ = ["APPLIED", "LATE_MODES", "Choice", "InputChoice"]

#: What the plant does when a new command is late: apply the newest command's plan
#: (``"plan"``) or hold its action (``"hold"``, the behaviour without plans).
LATE_MODES = ("plan", "hold")


@dataclass(frozen=True)
class Choice:
    """The input of one interval.

    Attributes
    ----------
    applied : str
        One of :data:`~nmpc_gym.realtime.messages.APPLIED`.
    action : ndarray or None
        The action in [-1, 1] (float64, shape ``(nu,)``); None for ``"safe"`` (the plant
        computes the safe action from its state).
    command_seq : int
        The measurement the command answered whose action or plan row this is
        (``-1`` for ``"safe"``).
    plan_row : int
        ``k`` for a plan row, ``0`` for a command's action, ``-1`` for hold and safe.
    """

    applied: str
    action: np.ndarray | None
    command_seq: int
    plan_row: int


class InputChoice:
    """The plant's choice of input (see the module docstring).

    Parameters
    ----------
    nu : int
        Inputs of the plant (>= 1).
    late : {"plan", "hold"}
        What a missing command is replaced by.
    hold_timeout : int
        Samples a command without a plan row for the sample is held (>= 0).
    """

    def __init__(self, nu: int, late: str = "plan", hold_timeout: int = 5) -> None:
        if isinstance(nu, bool) or not isinstance(nu, int) or nu < 1:
            raise ValueError(f"nu must be an int >= 1, got {nu!r}")
        if late not in LATE_MODES:
            raise ValueError(f"late must be one of {list(LATE_MODES)}, got {late!r}")
        if isinstance(hold_timeout, bool) or not isinstance(hold_timeout, int) \
                or hold_timeout < 0:
            raise ValueError(f"hold_timeout must be an int >= 0, got {hold_timeout!r}")
        self.nu, self.late, self.hold_timeout = nu, late, hold_timeout
        self.seq = -1  # the newest command's measurement
        self.action: np.ndarray | None = None
        self.plan: np.ndarray | None = None  # (rows, nu): row k - 1 for k samples later
        self.fresh = False  # the newest command is not applied yet
        self.applied_at = -1  # the interval the newest command's action was applied in
        self.episode_start = 0  # first measurement of the current episode

    def take(self, seq: int, action, plan=None) -> None:
        """The newest command (for measurement ``seq``) arrived: its ``action`` and
        optional ``plan`` (rows of actions for ``seq + 1, seq + 2, ...``); values are
        clipped to [-1, 1].

        :raises ValueError: if ``seq`` is not newer than the last command's, or the
            shapes are wrong.
        """
        if seq <= self.seq:
            raise ValueError(f"command for measurement {seq} is not newer than {self.seq} "
                             "(a stale command must not be taken)")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if a.shape != (self.nu,):
            raise ValueError(f"action must have shape ({self.nu},), got {a.shape}")
        p = None
        if plan is not None and len(plan):
            p = np.clip(np.asarray(plan, dtype=np.float64), -1.0, 1.0)
            if p.ndim != 2 or p.shape[1] != self.nu or p.shape[0] > MAX_PLAN_ROWS:
                raise ValueError(f"plan must have shape (1..{MAX_PLAN_ROWS}, {self.nu}), "
                                 f"got {p.shape}")
        self.seq, self.action, self.plan, self.fresh = seq, a, p, True

    def new_episode(self, first_seq: int) -> None:
        """An episode starts with measurement ``first_seq``: earlier commands (and
        their plans) are not applied any more."""
        self.episode_start = first_seq

    def _plan_row(self, k: int) -> np.ndarray | None:
        if self.late != "plan" or self.plan is None:
            return None
        return self.plan[k - 1] if 1 <= k <= self.plan.shape[0] else None

    def has_plan(self) -> bool:
        """Whether the newest command has a plan that is used (``late="plan"``)."""
        return self._plan_row(1) is not None

    def choose(self, j: int) -> Choice:
        """The input of the interval ``j -> j+1`` (call once per interval, in order)."""
        if self.action is None or self.seq < self.episode_start:
            return Choice("safe", None, -1, -1)  # none yet, or none of this episode
        k = j - self.seq
        if k < 0:
            raise ValueError(f"interval {j} is before the newest command's sample {self.seq}")
        if self.fresh:
            if k == 0 or self.late == "hold" or not self.has_plan():
                self.fresh, self.applied_at = False, j
                return Choice("command", self.action, self.seq, 0)
            self.fresh = False
            self.applied_at = j  # late: its plan row for this sample, not its action
        row = self._plan_row(k)
        if row is not None:
            return Choice("plan", row, self.seq, k)
        if self.has_plan():  # the plan ran out: its last row held, then the safe action
            if k - self.plan.shape[0] > self.hold_timeout:
                return Choice("safe", None, -1, -1)
            return Choice("hold", self.plan[-1], self.seq, -1)
        if j - self.applied_at > self.hold_timeout:
            return Choice("safe", None, -1, -1)
        return Choice("hold", self.action, self.seq, -1)

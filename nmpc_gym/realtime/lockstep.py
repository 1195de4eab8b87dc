"""The plant and the controller of a real-time run in lock step, in one process, without a
clock: what a run does when the controller answers every measurement in time except
during injected stalls.

:func:`run_lockstep` steps the env sample by sample. Measurement ``j`` is answered before
the plant integrates the interval ``j -> j+1`` (a command on time), except while the
controller is paused: a pause ``(p, n)`` (as :attr:`ControllerSettings.pauses
<nmpc_gym.realtime.settings.ControllerSettings.pauses>`) leaves the measurements
``p .. p+n-1`` unanswered; at ``p+n`` the controller takes the measurements that waited
as the controller process does (:func:`~nmpc_gym.realtime.controller.split_batch`: the
oldest skipped, up to ``catch_up`` passed to the policy without a command, the newest
answered, with its plan, :func:`~nmpc_gym.realtime.controller.plan_of`; before each
``predict`` the policy is told the action applied since the measurement it answered
last where that was another, :func:`~nmpc_gym.realtime.controller.tell_applied`, as the
controller process does, unless ``tell_applied=False``). The plant chooses
each input with the plant process's :class:`~nmpc_gym.realtime.late.InputChoice` and
applies the same safe action. Nothing depends on the machine's timing, so the cost of a
stall (tracking error, terminations) is reproducible: the tests and the benchmark compare
``late="plan"`` with ``late="hold"`` this way.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.realtime.controller import make_policy, plan_of, split_batch
from nmpc_gym.realtime.controller import tell_applied as tell
from nmpc_gym.realtime.late import InputChoice
from nmpc_gym.realtime.messages import APPLIED
from nmpc_gym.realtime.safety import safe_action
from nmpc_gym.realtime.settings import ControllerSettings, PlantSettings

__all__ = ["LockstepResult", "run_lockstep"]


@dataclass(frozen=True)
class LockstepResult:
    """The record of a lock-step run of ``steps`` samples.

    Attributes
    ----------
    steps : int
        Samples run.
    rms_tracking_error : float
        ``sqrt(mean |e|^2)`` over the samples, ``e`` the env's tracking error (the
        crane's load position error [m]); the plant process's figure.
    terminations : dict
        Count per ``info["termination"]`` reason (the crane's ``"rope_slack"``,
        ``"load_out_of_workspace"``, ...: the load is lost); empty when none.
    episodes : int
        Episodes begun (as the plant process counts them: one more after an episode
        that ends with the last sample).
    applied : tuple of str
        Per sample: ``"command"``, ``"plan"``, ``"hold"`` or ``"safe"``.
    plan_row : ndarray
        Per sample: the plan row applied (0 for a command, -1 for hold and safe).
    actions : ndarray
        The actions applied, shape ``(steps, nu)`` in [-1, 1].
    tracking_error : ndarray
        ``|e|`` per sample.
    unanswered : int
        Measurements the controller sent no command for.
    applied_told : int
        Times the policy was told an applied action other than its answer.
    """

    steps: int
    rms_tracking_error: float
    terminations: dict[str, int]
    episodes: int
    applied: tuple[str, ...]
    plan_row: np.ndarray
    actions: np.ndarray
    tracking_error: np.ndarray
    unanswered: int
    applied_told: int = 0
    counts: dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        c = Counter(self.applied)
        object.__setattr__(self, "counts", {a: c[a] for a in APPLIED})


def run_lockstep(env_id: str, steps: int, *, policy: str | Any = "nmpc",
                 pauses=(), late: str = "plan", hold_timeout: int = PlantSettings.hold_timeout,
                 catch_up: int = ControllerSettings.catch_up,
                 plan_rows: int = ControllerSettings.plan_rows, safe_mode: str = "hold",
                 seed: int = 0, env_kwargs: dict[str, Any] | None = None,
                 tell_applied: bool = True, zoo: str | None = None) -> LockstepResult:
    """Run plant and controller in lock step (see the module docstring).

    Parameters
    ----------
    env_id : str
        An env id or short name (``"crane"``).
    steps : int
        Samples to run (>= 1); a terminated or truncated episode is followed by the next
        (``env.reset(seed=seed + i)``), as in the plant process.
    policy : str or object
        A policy spec (``"nmpc"``, ``"baseline"``, ...) made for a private env as the
        controller process makes it, or a ready object with ``predict``.
    pauses : sequence of (int, int)
        Controller stalls ``(seq, samples)`` (checked as
        :attr:`~nmpc_gym.realtime.settings.ControllerSettings.pauses`).
    late, hold_timeout, safe_mode, seed :
        As in :class:`~nmpc_gym.realtime.settings.PlantSettings`.
    catch_up, plan_rows :
        As in :class:`~nmpc_gym.realtime.settings.ControllerSettings`.
    env_kwargs : dict, optional
        ``gym.make`` keyword arguments of both envs.
    tell_applied : bool
        Tell the policy the action applied where it was not its answer (the controller
        process always does); ``False`` for the comparison.
    zoo : str, optional
        The agent zoo a policy spec reads (shipped agents, tuned and learned files).

    Returns
    -------
    LockstepResult

    Raises
    ------
    TypeError, ValueError
        If a setting is wrong (the settings classes check them).
    """
    kwargs = dict(env_kwargs or {})
    plant_s = PlantSettings(env_id, 1.0, hold_timeout=hold_timeout, safe_mode=safe_mode,
                            seed=seed, late=late)
    ctrl_s = ControllerSettings(env_id, policy if isinstance(policy, str) else "zero",
                                catch_up=catch_up, plan_rows=plan_rows, pauses=tuple(pauses))
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    env = gym.make(plant_s.env_id, **kwargs)
    base = env.unwrapped
    nu = int(base.plant_spec.nu)
    ctrl_env = gym.make(plant_s.env_id, **kwargs)
    pol = make_policy(policy, ctrl_env, zoo) if isinstance(policy, str) else policy
    if not callable(getattr(pol, "predict", None)):
        raise TypeError(f"policy must be a spec or have predict, got {type(pol).__name__}")
    choice = InputChoice(nu, late, hold_timeout)
    pending = list(ctrl_s.pauses)
    paused_until: int | None = None
    waiting: list[tuple[np.ndarray, bool, int]] = []
    answered: tuple[int, np.ndarray] | None = None  # (seq, action) of the last predict
    told = 0
    state: Any = None
    start_pending = True
    obs, _ = env.reset(seed=seed)
    episode, episode_start = 0, True
    hold_state = None
    safe = False
    terminations: Counter[str] = Counter()
    applied: list[str] = []
    rows = np.full(steps, -1, dtype=np.int64)
    actions = np.zeros((steps, nu))
    errors = np.zeros(steps)
    unanswered = 0

    def predict(o: np.ndarray, start: bool, seq: int) -> np.ndarray:
        nonlocal state, answered, told
        if tell_applied and not start and seq > 0:
            told += tell(pol, answered, seq, actions[seq - 1])
        a, state = pol.predict(np.asarray(o, dtype=np.float32),
                               state=None if start else state,
                               episode_start=np.array([start]), deterministic=True)
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        answered = (seq, a)
        return a

    for j in range(steps):
        waiting.append((np.asarray(obs).copy(), episode_start, j))
        episode_start = False
        if paused_until is None and pending and pending[0][0] <= j:
            due = [p for p in pending if p[0] <= j]
            del pending[:len(due)]
            paused_until = j + due[-1][1]
        if paused_until is None or j >= paused_until:
            paused_until = None
            skipped, _ = split_batch(len(waiting), ctrl_s.catch_up,
                                     start_pending or any(st for _, st, _ in waiting))
            for _, start, _ in waiting[:skipped]:
                start_pending |= start
            for o, start, q in waiting[skipped:-1]:
                predict(o, start_pending or start, q)
                start_pending = False
            o, start, q = waiting[-1]
            action = predict(o, start_pending or start, q)
            start_pending = False
            choice.take(j, action, plan_of(pol, ctrl_s.plan_rows))
            unanswered += len(waiting) - 1
            waiting = []
        c = choice.choose(j)
        if c.applied == "safe":
            if not safe or hold_state is None:
                hold_state = base.state.copy()
            a = safe_action(base, base.state, plant_s.safe_mode, hold_state)
        else:
            a = c.action
        safe = c.applied == "safe"
        applied.append(c.applied)
        rows[j], actions[j] = c.plan_row, np.asarray(a, dtype=np.float32)
        obs, _, terminated, truncated, info = env.step(a.astype(np.float32))
        errors[j] = float(np.linalg.norm(info["tracking_error"]))
        if terminated:
            terminations[str(info["termination"])] += 1
        if terminated or truncated:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
            episode_start = True
            hold_state = None
            choice.new_episode(j + 1)
    env.close()
    ctrl_env.close()
    return LockstepResult(
        steps=steps, rms_tracking_error=math.sqrt(float(np.mean(errors ** 2))),
        terminations=dict(terminations), episodes=episode + 1, applied=tuple(applied),
        plan_row=rows, actions=actions, tracking_error=errors, unanswered=unanswered,
        applied_told=told)

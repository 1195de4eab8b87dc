"""The plant process: steps an nmpc_gym env at wall-clock rate.

Timeline of sample ``k`` (``t_k = t_0 + k * wall_dt`` on the monotonic clock, absolute
deadlines, so a late sample does not shift the later ones):

1. at ``t_k`` (``k >= 1``) the plant integrates the interval ``k-1 -> k`` with the input
   chosen from the commands received so far (zero-order hold over the simulated ``dt``);
2. it publishes the measurement ``k`` (the observation, with ``seq = k``) and then the
   ``step`` record of the interval ``k-1 -> k`` (for the logger);
3. until ``t_{k+1}`` it receives commands. The command that answers measurement ``k``
   meets its deadline when it is in hand at ``t_{k+1}``; otherwise the sample is a
   *deadline miss* and the command is *late* (received later) or the measurement stays
   *unanswered* (no command for it ever arrived: the controller skipped it, or a message
   was lost).

Input choice at each step (:class:`~nmpc_gym.realtime.late.InputChoice`): the newest
command received, if it was not applied yet and answers this sample; when it is late (or
none came) and the newest command carries a plan (``late="plan"``, the default), the row
of that plan for this sample; when there is no plan (an RL agent, or ``late="hold"``) the
last command is held for up to ``hold_timeout`` samples; after that, when the plan ran
out, and before any command arrived the safe action of :mod:`nmpc_gym.realtime.safety`.
Each measurement after an episode's first carries the action applied in the interval
before it (``applied_action``, as the env got it), so that the controller can tell its
policy's estimator what really drove the plant. The ``measurement`` and ``step`` messages
say ``safe: true`` while it is applied; the
``step`` record's ``applied`` and ``plan_row`` say which input it was, and the summary
counts them (``applied_inputs``, ``plan_rows_applied``). An episode that terminates
or is truncated (the env's ``max_episode_steps``) is followed at once by the next one
(``env.reset(seed=seed + i)``, ``episode_start: true`` in its first measurement); the
commands of the old episode are not applied in the new one (the safe action until the
new episode's first command arrives).

Latency is measured by the plant alone (one clock): from just after publishing
measurement ``k`` to receiving the command with ``seq = k``.

The deadline accounting (on time, late, unanswered, stale, duplicate) is
:class:`~nmpc_gym.realtime.deadlines.DeadlineBook`, which the loop feeds with the
publication and arrival times. ``longest_silence_s`` is the longest time of the loop in
which no command arrived; beyond ``stall_timeout`` the summary says
``controller_stalled: true`` (and the command line exits with status 3).

Malformed messages (anything :func:`~nmpc_gym.realtime.messages.decode` rejects, e.g.
deeply nested JSON, a message on the controller's socket that claims to be the logger's,
and checked messages the plant cannot use) are counted in ``rejected_messages`` (the most
common reasons in ``rejected_reasons``); the loop goes on and still sends its ``end``
message. The plant has one socket per peer (:class:`~nmpc_gym.realtime.guards.Inbox`):
frames over :func:`~nmpc_gym.realtime.guards.frame_limit` make ZeroMQ drop (and re-make)
that peer's connection, counted in ``dropped_connections``.
"""

from __future__ import annotations

import gc
import math
import time
from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.envs.registry import import_modules
from nmpc_gym.realtime._deps import require_zmq
from nmpc_gym.realtime._stats import percentiles_ms
from nmpc_gym.realtime.deadlines import DeadlineBook
from nmpc_gym.realtime.guards import Inbox, frame_limit, open_publisher
from nmpc_gym.realtime.late import InputChoice
from nmpc_gym.realtime.messages import APPLIED, MessageError, decode, encode, make_message
from nmpc_gym.realtime.safety import safe_action
from nmpc_gym.realtime.scheduling import apply_scheduling
from nmpc_gym.realtime.settings import Endpoints, PlantSettings

__all__ = ["PlantTimeoutError", "run_plant"]

#: Seconds between ``hello`` messages while waiting for the other processes.
BEACON_INTERVAL = 0.05


class PlantTimeoutError(RuntimeError):
    """The controller (or the logger) did not report ready within the startup timeout."""


def _floats(a: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


class _Plant:
    """State of one plant run (see :func:`run_plant`)."""

    def __init__(self, settings: PlantSettings, endpoints: Endpoints):
        self.s = settings
        self.endpoints = endpoints
        zmq = self.zmq = require_zmq()
        import_modules(settings.imports)
        self.env = gym.make(settings.env_id, **settings.env_kwargs)
        self.base = self.env.unwrapped
        self.dt = float(self.base.dt)
        self.wall_dt = self.dt / settings.rate_scale
        self.n = max(1, round(settings.duration / self.wall_dt))
        self.nu = int(self.base.plant_spec.nu)
        self.obs_dim = int(self.base.observation_space.shape[0])
        self._warm_up()

        self.ctx = zmq.Context()
        self.pub = open_publisher(self.ctx, endpoints.measurements, 2000)
        limit = frame_limit(self.base)
        # one socket per peer: a message's sender is the socket it arrives on
        self.inboxes = [Inbox(self.ctx, endpoints.commands, "controller",
                              (b"command", b"ready"), limit)]
        if endpoints.logger is not None:
            self.inboxes.append(Inbox(self.ctx, endpoints.logger, "logger", (b"ready",),
                                      limit))
        self.poller = zmq.Poller()
        for inbox in self.inboxes:
            inbox.register(self.poller)

        n = self.n
        self.book = DeadlineBook(n)
        self.solve_time = np.full(n, np.nan)
        self.compute_time = np.full(n, np.nan)
        self.choice = InputChoice(self.nu, settings.late, settings.hold_timeout)
        self.ready: dict[str, bool] = {"controller": False,
                                       "logger": endpoints.logger is None}
        self.rejected: Counter[str] = Counter()

    # ------------------------------------------------------------------ setup
    def _warm_up(self) -> None:
        """Compile (or load) the env's kernels and the safe action before the clock runs."""
        env = gym.make(self.s.env_id, **self.s.env_kwargs)
        env.reset(seed=self.s.seed)
        a = safe_action(env.unwrapped, env.unwrapped.state, self.s.safe_mode)
        env.step(a.astype(np.float32))
        env.close()

    def _send(self, kind: str, **fields: Any) -> None:
        self.pub.send_multipart(encode(make_message(kind, "plant", **fields)))

    # ------------------------------------------------------------------ receiving
    def _handle(self, frames: list[bytes], now: float, peer: str) -> None:
        """Take one received message from ``peer``'s socket; a malformed one is counted as
        rejected (whatever it holds, nothing it does stops the loop)."""
        try:
            msg = decode(frames, sender=peer)
        except MessageError as exc:
            self.rejected[str(exc)[:80]] += 1
            return
        try:
            self._take(msg, now)
        except Exception as exc:  # a checked message the plant cannot use
            self.rejected[f"unusable {msg['kind']} message: {type(exc).__name__}"] += 1

    def _take(self, msg: dict[str, Any], now: float) -> None:
        kind = msg["kind"]
        if kind == "ready":
            if msg["env_id"] != self.s.env_id:
                self.rejected[f"ready for {msg['env_id']!r}, not {self.s.env_id!r}"] += 1
                return
            self.ready[msg["source"]] = True
            return
        if kind != "command":
            self.rejected[f"unexpected kind {kind!r}"] += 1
            return
        seq, action = msg["seq"], msg["action"]
        if len(action) != self.nu:
            self.rejected[f"action of length {len(action)}, expected {self.nu}"] += 1
            return
        plan = msg.get("plan")  # rows as long as the action: checked by decode
        what = self.book.receive(seq, now)
        if what == "unsent":
            self.rejected["command for a measurement not yet sent"] += 1
            return
        if what == "duplicate":
            return
        if msg["solve_time"] is not None:
            self.solve_time[seq] = msg["solve_time"]
        self.compute_time[seq] = msg["compute_time"]
        if what == "stale":  # an older command overtaken by a newer one: not applied
            return
        self.choice.take(seq, action, plan)

    def _drain(self) -> None:
        for inbox in self.inboxes:
            while (frames := inbox.recv()) is not None:
                self._handle(frames, time.monotonic(), inbox.peer)
            inbox.new_drops()

    def _wait_until(self, deadline: float) -> None:
        """Receive commands until ``deadline`` (monotonic), then return at once: a
        blocking poll (woken by a message; its timeout has a resolution of 1 ms) while
        more than ``spin`` + 1 ms is left, then a busy wait (no sleep, so neither the
        deadline nor a command that arrives just before it waits for the scheduler)."""
        spin = self.s.spin
        while True:
            self._drain()
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return
            ms = int((remaining - spin) * 1000.0)
            if ms >= 1:
                self.poller.poll(ms)

    def _wait_for_peers(self) -> None:
        t_end = time.monotonic() + self.s.startup_timeout
        hello = {"env_id": self.s.env_id, "dt": self.dt, "wall_dt": self.wall_dt,
                 "obs_dim": self.obs_dim, "nu": self.nu}
        while not all(self.ready.values()):
            if time.monotonic() > t_end:
                missing = [k for k, v in self.ready.items() if not v]
                raise PlantTimeoutError(
                    f"no ready message from {missing} within {self.s.startup_timeout} s "
                    f"(addresses {self.endpoints})"
                )
            self._send("hello", **hello)
            self._wait_until(time.monotonic() + BEACON_INTERVAL)

    # ------------------------------------------------------------------ main loop
    def run(self, started: Any = None) -> dict[str, Any]:
        s, env, base = self.s, self.env, self.base
        self.scheduling = apply_scheduling(s.scheduling)
        obs, info = env.reset(seed=s.seed)
        self._wait_for_peers()
        episode, episode_start = 0, True
        terminations: Counter[str] = Counter()
        lateness = np.zeros(self.n + 1)
        held = safe_steps = safe_entries = 0
        applied: Counter[str] = Counter({a: 0 for a in APPLIED})
        plan_rows: Counter[int] = Counter()
        safe = False
        hold_state = None
        sq_error = 0.0
        gc.collect()
        gc.freeze()
        t0 = time.monotonic() + s.lead_time
        if started is not None:
            started.set()
        for k in range(self.n + 1):
            t_k = t0 + k * self.wall_dt
            self._wait_until(t_k)
            lateness[k] = time.monotonic() - t_k
            if k > 0:
                j = k - 1  # the interval j -> k
                on_time = self.book.close(j)
                choice = self.choice.choose(j)
                now_safe = choice.applied == "safe"
                is_held = choice.applied == "hold"
                if now_safe:
                    if not safe or hold_state is None:  # entering: hold where it began
                        hold_state = base.state.copy()
                    action = safe_action(base, base.state, s.safe_mode, hold_state)
                else:
                    action = choice.action
                applied[choice.applied] += 1
                if choice.applied == "plan":
                    plan_rows[choice.plan_row] += 1
                held += is_held
                safe_steps += now_safe
                safe_entries += now_safe and not safe
                safe = now_safe
                applied_action = action.astype(np.float32)  # as the env gets it
                obs, reward, terminated, truncated, info = env.step(applied_action)
                err = np.asarray(info["tracking_error"], dtype=np.float64)
                sq_error += float(err @ err)
                ended = terminated or truncated
                if terminated:
                    terminations[str(info["termination"])] += 1
                step_record = {
                    "seq": j, "command_seq": choice.command_seq,
                    "action": _floats(action), "input": _floats(info["input"]),
                    "state": _floats(info["state"]), "reference": _floats(info["reference"]),
                    "tracking_error": _floats(err), "reward": float(reward),
                    "deadline_met": bool(on_time), "held": is_held, "safe": now_safe,
                    "terminated": bool(terminated), "truncated": bool(truncated),
                    "termination": info["termination"], "lateness": float(lateness[k]),
                    "applied": choice.applied, "plan_row": choice.plan_row,
                }
                if ended:
                    episode += 1
                    obs, info = env.reset(seed=s.seed + episode)
                    episode_start = True
                    hold_state = None  # a new episode: hold where it then is
                    self.choice.new_episode(k)  # the old episode's commands are void
            if k < self.n:
                # the action that drove the plant to this measurement (as the env got it)
                extra = {} if k == 0 or episode_start else {
                    "applied_action": applied_action.astype(np.float64)}
                self._send("measurement", seq=k, obs=np.asarray(obs, dtype=np.float64),
                           episode=episode, episode_start=episode_start, sim_time=k * self.dt,
                           safe=safe, **extra)
                self.book.publish(k, time.monotonic())
                episode_start = False
            if k > 0:
                self._send("step", **step_record)
        t_last = time.monotonic()
        # late answers to the last measurements still count as late, not lost
        self._wait_until(time.monotonic() + s.linger)
        gc.unfreeze()
        silence = self.book.longest_silence(t0, t_last)
        summary = self._summary(lateness, held, safe_steps, safe_entries, episode,
                                terminations, sq_error, silence)
        summary["applied_inputs"] = dict(applied)
        summary["plan_rows_applied"] = {str(r): plan_rows[r] for r in sorted(plan_rows)}
        self._send("end", summary=summary)
        return summary

    def _summary(self, lateness: np.ndarray, held: int, safe_steps: int, safe_entries: int,
                 episodes: int, terminations: Counter[str], sq_error: float,
                 silence: float) -> dict[str, Any]:
        n = self.n
        book = self.book
        counts = book.counts()
        received = book.received()
        misses = counts["deadline_misses"]
        late_samples = lateness[1:]
        return {
            "env_id": self.s.env_id,
            "dt": self.dt,
            "wall_dt": self.wall_dt,
            "rate_scale": self.s.rate_scale,
            "steps": n,
            "sim_time": n * self.dt,
            "episodes": episodes + 1,
            "terminations": dict(terminations),
            "deadline_misses": misses,
            "deadline_miss_rate": misses / n,
            "commands_received": counts["commands_received"],
            "late_commands": counts["late_commands"],
            "unanswered": counts["unanswered"],
            "stale_commands": counts["stale_commands"],
            "duplicate_commands": counts["duplicate_commands"],
            "longest_silence_s": silence,
            "stall_timeout": self.s.stall_timeout,
            "controller_stalled": bool(silence > self.s.stall_timeout),
            "latency_ms": percentiles_ms(book.latency()),
            "solve_time_ms": percentiles_ms(self.solve_time[received]),
            "compute_time_ms": percentiles_ms(self.compute_time[received]),
            "plant_lateness_ms": percentiles_ms(late_samples),
            "plant_overruns": int(np.sum(late_samples > self.wall_dt)),
            "held_steps": held,
            "safe_steps": safe_steps,
            "safe_entries": safe_entries,
            "hold_timeout": self.s.hold_timeout,
            "late": self.s.late,
            "safe_mode": self.s.safe_mode,
            "rms_tracking_error": math.sqrt(sq_error / n),
            "rejected_messages": int(sum(self.rejected.values())),
            "rejected_reasons": dict(self.rejected.most_common(5)),
            "dropped_connections": {"controller": self.inboxes[0].drops,
                                    "logger": sum(i.drops for i in self.inboxes[1:])},
            "scheduling": getattr(self, "scheduling", None),
        }

    def close(self) -> None:
        self.env.close()
        self.pub.close()
        for inbox in self.inboxes:
            inbox.close()
        self.ctx.term()


def run_plant(settings: PlantSettings, endpoints: Endpoints, started: Any = None
              ) -> dict[str, Any]:
    """Run the plant process's loop (see the module docstring) and return its figures.

    Parameters
    ----------
    settings : PlantSettings
        The env, duration, rate and safety settings.
    endpoints : Endpoints
        The plant binds ``endpoints.measurements`` and subscribes to
        ``endpoints.commands`` (and ``endpoints.logger`` when set).
    started : multiprocessing.Event, optional
        Set when the real-time loop starts (after the peers are ready).

    Returns
    -------
    dict
        The run's figures (also sent in the ``end`` message): ``steps``,
        ``deadline_misses``, ``late_commands``, ``unanswered``, ``latency_ms``,
        ``solve_time_ms``, ``safe_steps``, ``rejected_messages``, ...

    Raises
    ------
    TypeError, ValueError
        If ``settings`` or ``endpoints`` have the wrong type.
    PlantTimeoutError
        If the controller or logger is not ready within ``settings.startup_timeout``.
    """
    if not isinstance(settings, PlantSettings):
        raise TypeError(f"settings must be PlantSettings, got {type(settings).__name__}")
    if not isinstance(endpoints, Endpoints):
        raise TypeError(f"endpoints must be Endpoints, got {type(endpoints).__name__}")
    plant = _Plant(settings, endpoints)
    try:
        return plant.run(started)
    finally:
        plant.close()

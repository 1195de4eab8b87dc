"""The controller process: answers every measurement with a command.

The controller subscribes to the plant's ``hello``, ``measurement`` and ``end`` messages.
Before it reports ready it builds the policy and calls ``predict`` a few times on a private
copy of the env (``warmup_steps``), so compiled code is loaded and the first real sample
is not slow. Then, for each batch of measurements that arrived, it sends a command only
for the newest one: the older ones' deadlines have passed. The older ones are still passed
to ``predict`` first, in order (at most ``catch_up`` of them; their commands are not sent),
because a policy with memory needs every sample: the NMPC's EKF predicts one sample per
call, and skipping calls while the plant moves on makes its estimate (and the closed
loop) diverge. Older ones beyond ``catch_up`` are *skipped*, and so are those left when the catch-up
took ``catch_up_budget`` samples of wall time, so a controller that is too slow falls
behind by a bounded number of samples instead of queueing up. ``predict`` gets
``episode_start=True`` on the first measurement and whenever the plant starts a new
episode. A ``predict`` that raises is counted and sends no command (the plant then holds
its last command and, after the timeout, goes to its safe action).

With each command the controller sends the rest of the policy's plan (``plan``: the
actions it planned for the next samples, :attr:`ControllerSettings.plan_rows` rows at
most) where the policy has one (``planned_actions``, as
:class:`~nmpc_gym.agents.NMPCPolicy`); the plant applies it when the next command is late
(:mod:`~nmpc_gym.realtime.late`). Each measurement says which action the plant applied
in the interval before it (``applied_action``); where that is not what the policy
answered for the measurement before (a plan row, a held or safe input, a late command)
and the policy can be told (``set_applied_action``, as
:class:`~nmpc_gym.agents.NMPCPolicy`'s), the controller tells it before its next
``predict`` (:func:`tell_applied`, counted in ``applied_inputs_told``): otherwise the
EKF predicts with an input that never drove the plant, its disturbance estimate absorbs
the difference and the NMPC then fights it. ``ControllerSettings.pauses`` injects stalls: the
controller sleeps a number of samples when a given measurement arrives (counted in
``injected_pauses``), for tests and benchmarks.

Only the plant's socket is listened to, and a message on it that claims another sender
(a faked controller ``end``) is rejected. A measurement whose sequence number is ahead of
what the plant can have sent by now (:class:`~nmpc_gym.realtime.guards.SeqWindow`: one
``10**15`` would make every later one look out of order) is rejected and counted in
``implausible_sequence_numbers``.

Policies (``ControllerSettings.policy``): every spec of the policy registry
(:mod:`nmpc_gym.agents.registry`): ``"nmpc"`` (:class:`~nmpc_gym.agents.NMPCPolicy`,
NMPC + EKF with the plant's default settings) and its variants (``"nmpc-adaptive"``:
the adaptive EKF of the plant's spec, only for a plant that has one; ``"nmpc-cg"``,
...), ``"baseline"`` (the classical controller of the env's plant; a plant without one
has no ``"baseline"``), ``"zero"``, ``"random"``, the shipped agents (``"ppo"``,
``"sac-residual"``, ...), ``"ALGO:PATH"`` (a model of any stable-baselines3 or
sb3-contrib algorithm; a recurrent policy's state is carried from measurement to
measurement and reset at each episode's start) and ``"module:factory"``, any factory
``f(env) -> policy`` whose policy has the stable-baselines3 ``predict(obs, state,
episode_start, deterministic)``. A learned agent's env (the plant's and the
controller's) is made with the interface kwargs it was trained with
(:func:`realtime_env_kwargs`); one that acts every ``control_steps`` > 1 samples is
refused, as the plant applies a command every sample.
"""

from __future__ import annotations

import time
import traceback
from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np

import nmpc_gym  # noqa: F401  (registers the envs)
from nmpc_gym.agents.registry import check_policy as registry_check
from nmpc_gym.agents.registry import load_policy_factory, policy_env_kwargs
from nmpc_gym.agents.registry import make_policy as registry_make_policy
from nmpc_gym.envs.registry import import_modules
from nmpc_gym.realtime._deps import require_zmq
from nmpc_gym.realtime._stats import percentiles_ms
from nmpc_gym.realtime.guards import Inbox, SeqWindow, frame_limit, open_publisher
from nmpc_gym.realtime.messages import MessageError, decode, encode, make_message
from nmpc_gym.realtime.scheduling import apply_scheduling
from nmpc_gym.realtime.settings import ControllerSettings, Endpoints, check_env_kwargs

__all__ = ["DelayedPolicy", "check_policy", "load_policy_factory", "make_policy",
           "plan_of", "realtime_env_kwargs", "run_controller", "split_batch"]

BEACON_INTERVAL = 0.05


class DelayedPolicy:
    """A policy that takes ``delay`` seconds longer than ``policy`` for every ``predict``.

    The delay is a sleep after the inner ``predict`` (a slow controller, for testing the
    deadline handling); ``last_stats`` and ``reset`` are passed through.

    Parameters
    ----------
    policy : object
        Any object with ``predict``.
    delay : float
        Seconds added to each call (>= 0).
    """

    def __init__(self, policy: Any, delay: float):
        if not callable(getattr(policy, "predict", None)):
            raise TypeError(f"policy must have a predict method, got {type(policy).__name__}")
        if isinstance(delay, bool) or not isinstance(delay, (int, float)):
            raise TypeError(f"delay must be a number, got {delay!r}")
        if not (np.isfinite(delay) and delay >= 0):
            raise ValueError(f"delay must be finite and >= 0, got {delay}")
        self.policy = policy
        self.delay = float(delay)

    @property
    def last_stats(self) -> list[dict]:
        """The inner policy's ``last_stats`` (empty if it has none)."""
        return getattr(self.policy, "last_stats", [])

    def reset(self) -> None:
        """Reset the inner policy (if it can be)."""
        if callable(getattr(self.policy, "reset", None)):
            self.policy.reset()

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """The inner policy's ``predict``, ``delay`` seconds later."""
        out = self.policy.predict(observation, state=state, episode_start=episode_start,
                                  deterministic=deterministic)
        time.sleep(self.delay)
        return out


def realtime_env_kwargs(spec: str, env_id: str, zoo: str | None = None) -> dict[str, Any]:
    """The ``gym.make`` keyword arguments the plant's and the controller's env need for
    the policy ``spec`` (a learned agent's training interface,
    :func:`~nmpc_gym.agents.registry.policy_env_kwargs`), checked for the real-time runner
    (:func:`~nmpc_gym.realtime.settings.check_env_kwargs`: an agent that holds each action
    for ``control_steps`` > 1 samples is refused).

    Raises
    ------
    ValueError
        If the policy cannot run in real time or has no trained model (the reason in the
        message).
    """
    try:
        kwargs = policy_env_kwargs(spec, env_id, zoo)
    except FileNotFoundError as exc:
        raise ValueError(str(exc)) from None
    return check_env_kwargs(f"policy {spec!r} on {env_id}", kwargs)


def check_policy(spec: str, env_id: str, zoo: str | None = None) -> None:
    """Check, without building it, that the policy ``spec`` can be made for ``env_id``
    and run in real time (what the parent process does before it starts any process):
    a spec of the policy registry, a kind the env's plant has (``"baseline"`` needs a
    classical baseline), a factory that imports, a learned agent with a model whose
    training env the plant can run (:func:`realtime_env_kwargs`).

    Raises
    ------
    TypeError, ValueError
        If it cannot (the reason in the message).
    """
    if not isinstance(spec, str):
        raise TypeError(f"policy spec must be a string, got {spec!r}")
    try:
        registry_check(spec, env_id, zoo=zoo)
    except FileNotFoundError as exc:
        raise ValueError(str(exc)) from None
    realtime_env_kwargs(spec, env_id, zoo)


def make_policy(spec: str, env: gym.Env, zoo: str | None = None) -> Any:
    """The policy named by ``spec`` for ``env`` (:func:`nmpc_gym.agents.registry.make_policy`).

    Parameters
    ----------
    spec : str
        A spec of the policy registry (see the module docstring).
    env : gymnasium.Env
        The env (its plant picks the baseline; the policies read its layout; a learned
        agent's env has its training interface).
    zoo : str, optional
        The store of the shipped agents.

    Returns
    -------
    object
        An object with ``predict``.

    Raises
    ------
    ValueError
        If ``spec`` is unknown or names no callable, or the env's plant has no baseline.
    TypeError
        If the factory's result has no ``predict``.
    """
    if not isinstance(spec, str):
        raise TypeError(f"policy spec must be a string, got {spec!r}")
    return registry_make_policy(spec, env, zoo=zoo)


def _warm_up(policy: Any, env: gym.Env, steps: int) -> None:
    """Run ``predict`` ``steps`` times in closed loop with a private env."""
    obs, _ = env.reset(seed=2**31 - 1)
    state, start = None, True
    for _ in range(steps):
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]),
                                       deterministic=True)
        obs, _, terminated, truncated, _ = env.step(np.asarray(action, dtype=np.float32))
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
            state = None
    if callable(getattr(policy, "reset", None)):
        policy.reset()


def plan_of(policy: Any, rows: int) -> list[list[float]] | None:
    """The rows after the action of ``policy``'s last plan (``planned_actions()``: row
    ``k`` planned ``k`` samples after the measurement it answered), at most ``rows`` of
    them, as lists of floats in [-1, 1]; None when the policy has no plan (no
    ``planned_actions``, or it returns None or a plan of one row) or ``rows`` is 0. A
    :class:`DelayedPolicy` gives its inner policy's."""
    inner = policy.policy if isinstance(policy, DelayedPolicy) else policy
    planner = getattr(inner, "planned_actions", None)
    if rows <= 0 or not callable(planner):
        return None
    plan = planner()
    if plan is None:
        return None
    plan = np.asarray(plan, dtype=np.float64)
    if plan.ndim != 2 or plan.shape[0] < 2 or not np.all(np.isfinite(plan)):
        return None
    return [[float(v) for v in row] for row in np.clip(plan[1:rows + 1], -1.0, 1.0)]


def tell_applied(policy: Any, answered: tuple[int, Any] | None, seq: int,
                 applied: Any) -> bool:
    """Before ``policy`` predicts for measurement ``seq`` (not an episode's first): tell
    it the action ``applied`` that drove the plant in the interval ``seq - 1 -> seq``
    where ``answered``, the ``(seq, action)`` of the policy's last answer, was for
    ``seq - 1`` and its action is another as the env gets it (float32; both in [-1, 1]
    units), and the policy (or a :class:`DelayedPolicy`'s inner one) has
    ``set_applied_action``; whether it was told. Nothing is told without an answer for
    ``seq - 1`` (a skipped measurement, a ``predict`` that raised) or an ``applied``."""
    if answered is None or applied is None or answered[0] != seq - 1:
        return False
    inner = policy.policy if isinstance(policy, DelayedPolicy) else policy
    setter = getattr(inner, "set_applied_action", None)
    if not callable(setter):
        return False
    applied = np.asarray(applied, dtype=np.float64).reshape(-1)
    action = np.asarray(answered[1], dtype=np.float64).reshape(-1)
    if applied.shape == action.shape and np.array_equal(applied.astype(np.float32),
                                                        action.astype(np.float32)):
        return False
    setter(applied)
    return True


def split_batch(waiting: int, catch_up: int, episode_start: bool = False
                ) -> tuple[int, int]:
    """Of ``waiting`` measurements in hand (the newest last), how many older ones are
    skipped and how many passed to the policy without a command (``catch_up`` at most);
    the newest is answered: ``(skipped, caught_up)``. When an episode starts within
    them (``episode_start``), all older ones are skipped and the policy starts afresh at
    the newest: no command of the new episode was applied before it (the plant applied its
    safe action), so a policy with memory would start from inputs it did not choose
    (the crane's NMPC after a 10-sample stall at an episode start: 29x the tracking RMSE
    of the run without the stall when its EKF caught up, 1.0x started at the newest)."""
    older = max(0, waiting - 1)
    caught_up = 0 if episode_start else min(older, catch_up)
    return older - caught_up, caught_up


def _reason(why: str) -> str:
    """The key of a rejection reason of :class:`~nmpc_gym.realtime.guards.SeqWindow`
    (without the number, so a flood of them makes one entry)."""
    return why.split(" (")[0].rstrip("0123456789 ")[:80]


class _Controller:
    """State of one controller run (see :func:`run_controller`)."""

    def __init__(self, settings: ControllerSettings, endpoints: Endpoints):
        self.s = settings
        zmq = self.zmq = require_zmq()
        import_modules(settings.imports)
        self.env = gym.make(settings.env_id, **settings.env_kwargs)
        self.obs_dim = int(self.env.unwrapped.observation_space.shape[0])
        self.nu = int(self.env.unwrapped.plant_spec.nu)
        policy = make_policy(settings.policy, self.env, settings.zoo)
        self.state: Any = None  # a recurrent policy's state, carried between measurements
        _warm_up(policy, self.env, settings.warmup_steps)
        self.policy = DelayedPolicy(policy, settings.extra_delay) if settings.extra_delay \
            else policy
        self.ctx = zmq.Context()
        self.pub = open_publisher(self.ctx, endpoints.commands, 2000)
        # the plant's socket: whatever arrives on it must be the plant's
        self.inbox = Inbox(self.ctx, endpoints.measurements, "plant",
                           (b"hello", b"measurement", b"end"), frame_limit(self.env.unwrapped))
        self.poller = zmq.Poller()
        self.inbox.register(self.poller)
        self.window = SeqWindow()
        self.wall_dt: float | None = None  # from the plant's hello
        self.implausible = 0
        self.rejected: Counter[str] = Counter()
        self.errors = 0
        self.first_error: str | None = None
        self.pending_pauses = list(settings.pauses)
        self.paused_s = 0.0
        self.pauses_done = 0
        #: ``(seq, action)`` of the last measurement the policy answered (None: none, or
        #: its predict raised): what the applied action of the next one is compared with
        self.answered: tuple[int, np.ndarray] | None = None
        self.applied_told = 0

    def _pause(self, newest_seq: int) -> bool:
        """Sleep for the injected pause due at ``newest_seq`` (if one is); whether it
        slept. Pauses passed meanwhile (missed measurements) are dropped, one sleep at
        most per call."""
        due = [p for p in self.pending_pauses if p[0] <= newest_seq]
        if not due or self.wall_dt is None:
            return False
        del self.pending_pauses[:len(due)]
        seconds = due[-1][1] * self.wall_dt
        time.sleep(seconds)
        self.paused_s += seconds
        self.pauses_done += 1
        return True

    def _send(self, kind: str, **fields: Any) -> None:
        self.pub.send_multipart(encode(make_message(kind, "controller", **fields)))

    def _receive(self) -> list[dict[str, Any]]:
        out = []
        while True:
            frames = self.inbox.recv()
            if frames is None:
                self.inbox.new_drops()
                return out
            try:
                msg = decode(frames, sender="plant")
            except MessageError as exc:  # whatever the frames hold (see decode)
                self.rejected[str(exc)[:80]] += 1
                continue
            if msg["kind"] == "measurement" and len(msg["obs"]) != self.obs_dim:
                self.rejected[f"observation of length {len(msg['obs'])}, "
                              f"expected {self.obs_dim}"] += 1
                continue
            if msg["kind"] == "measurement" and len(msg.get("applied_action", ())) not in (
                    0, self.nu):
                self.rejected[f"applied action of length {len(msg['applied_action'])}, "
                              f"expected {self.nu}"] += 1
                continue
            if msg["kind"] == "hello" and (msg["env_id"] != self.s.env_id
                                           or msg["obs_dim"] != self.obs_dim):
                self.rejected[f"hello for {msg['env_id']!r}, not {self.s.env_id!r}"] += 1
                continue
            if msg["kind"] == "measurement":
                why = self.window.check(msg["seq"], time.monotonic())
                if why is not None:  # would make every later measurement look old
                    self.implausible += self.window.started
                    self.rejected[_reason(why)] += 1
                    continue
            elif msg["kind"] == "hello" and self.wall_dt is None:
                self.wall_dt = float(msg["wall_dt"])
            out.append(msg)

    def _predict(self, msg: dict[str, Any], episode_start: bool) -> tuple[np.ndarray, float] | None:
        """The policy's action for one measurement and the call's duration, or None if
        the policy raised (counted)."""
        obs = np.asarray(msg["obs"], dtype=np.float32)
        t0 = time.perf_counter()
        answered, self.answered = self.answered, None
        try:
            if not episode_start:
                self.applied_told += tell_applied(self.policy, answered, msg["seq"],
                                                  msg.get("applied_action"))
            state = None if episode_start else self.state
            action, self.state = self.policy.predict(
                obs, state=state, episode_start=np.array([episode_start]), deterministic=True)
            action = np.asarray(action, dtype=np.float64).reshape(-1)
            if action.shape != (self.nu,) or not np.all(np.isfinite(action)):
                raise ValueError(f"policy returned the action {action!r}")
        except Exception:  # a failing policy must not stop the loop
            self.errors += 1
            if self.first_error is None:
                self.first_error = traceback.format_exc(limit=3)
            return None
        self.answered = (int(msg["seq"]), action)
        return action, time.perf_counter() - t0

    def run(self) -> dict[str, Any]:
        s = self.s
        scheduling = apply_scheduling(s.scheduling)
        t_start = time.monotonic()
        hello_seen = started = ended = False
        last_beacon = -np.inf
        last_meas_time = t_start
        last_seq = -1
        received = skipped = caught_up = gaps = plans = 0
        episode_start_pending = True
        compute, solve = [], []
        stopped_by = "end"
        while not ended:
            now = time.monotonic()
            if not started:
                if now - t_start > s.startup_timeout:
                    stopped_by = "startup_timeout"
                    break
                if hello_seen and now - last_beacon >= BEACON_INTERVAL:
                    if not self.window.started and self.wall_dt is not None:
                        self.window.start(now, self.wall_dt)  # before the plant's clock
                    self._send("ready", env_id=s.env_id)
                    last_beacon = now
            elif now - last_meas_time > s.idle_timeout:
                stopped_by = "idle_timeout"
                break
            if not self.poller.poll(int(BEACON_INTERVAL * 1000)):
                continue
            batch: list[dict[str, Any]] = []
            paused = False
            while True:
                for msg in self._receive():
                    kind = msg["kind"]
                    if kind == "hello":
                        hello_seen = True
                    elif kind == "end":
                        ended = True
                    elif kind == "measurement":
                        received += 1
                        if msg["seq"] <= (batch[-1]["seq"] if batch else last_seq):
                            self.rejected["measurement out of order"] += 1
                            continue
                        batch.append(msg)
                # an injected stall: sleep, then take what arrived meanwhile
                if paused or ended or not batch or not self._pause(batch[-1]["seq"]):
                    break
                paused = True
            if not batch:
                continue
            started = True
            last_meas_time = time.monotonic()
            newest = batch[-1]
            gaps += newest["seq"] - last_seq - len(batch)
            last_seq = newest["seq"]
            # the older ones' deadlines have passed: no command for them, but a policy
            # with memory (the EKF) still sees up to catch_up of them, in order
            older = batch[:-1]
            dropped = older[: split_batch(len(batch), s.catch_up,
                                          episode_start_pending
                                          or any(m["episode_start"] for m in batch))[0]]
            skipped += len(dropped)
            for msg in dropped:
                episode_start_pending |= msg["episode_start"]
            # within a time budget: a controller slower than the samples must not fall
            # further behind by catching up (its answer would outlast the plan)
            budget = time.monotonic() + s.catch_up_budget * (self.wall_dt or 0.0)
            for msg in older[len(dropped):]:
                if time.monotonic() > budget:
                    skipped += 1
                    continue
                if self._predict(msg, episode_start_pending or msg["episode_start"]):
                    episode_start_pending = False
                caught_up += 1
            result = self._predict(newest, episode_start_pending or newest["episode_start"])
            if result is None:
                continue
            action, dt = result
            episode_start_pending = False
            stats = getattr(self.policy, "last_stats", None)
            first = stats[0] if stats and isinstance(stats[0], dict) else {}
            solve_time = first.get("solve_time")
            status = first.get("status")
            fields: dict[str, Any] = {}
            plan = plan_of(self.policy, s.plan_rows)
            if plan is not None and len(plan[0]) == self.nu:
                fields["plan"] = plan
                plans += 1
            self._send("command", seq=newest["seq"], action=[float(a) for a in action],
                       solve_time=None if solve_time is None else float(solve_time),
                       compute_time=float(dt), status=None if status is None else str(status),
                       **fields)
            compute.append(dt)
            if solve_time is not None:
                solve.append(float(solve_time))
        summary = {
            "policy": s.policy,
            "stopped_by": stopped_by,
            "measurements_received": received,
            "commands_sent": len(compute),
            "commands_with_plan": plans,
            "plan_rows": s.plan_rows,
            "injected_pauses": self.pauses_done,
            "injected_pause_s": self.paused_s,
            # caught up: received late, passed to the policy without sending a command;
            # skipped: received late, not passed to the policy (more than catch_up);
            # missing: never received (gaps in the sequence numbers)
            "caught_up_measurements": caught_up,
            "skipped_measurements": skipped,
            "missing_measurements": gaps,
            "policy_errors": self.errors,
            "first_policy_error": self.first_error,
            # the plant applied another action than the policy's answer and the policy
            # was told (tell_applied)
            "applied_inputs_told": self.applied_told,
            "compute_time_ms": percentiles_ms(compute),
            "solve_time_ms": percentiles_ms(solve),
            "rejected_messages": int(sum(self.rejected.values())),
            "rejected_reasons": dict(self.rejected.most_common(5)),
            "implausible_sequence_numbers": self.implausible,
            "dropped_connections": {"plant": self.inbox.drops},
            "scheduling": scheduling,
        }
        self._send("end", summary=summary)
        return summary

    def close(self) -> None:
        self.env.close()
        self.pub.close()
        self.inbox.close()
        self.ctx.term()


def run_controller(settings: ControllerSettings, endpoints: Endpoints) -> dict[str, Any]:
    """Run the controller process's loop (see the module docstring); return its figures.

    Parameters
    ----------
    settings : ControllerSettings
        The env, policy and timeouts.
    endpoints : Endpoints
        The controller binds ``endpoints.commands`` and subscribes to
        ``endpoints.measurements``.

    Returns
    -------
    dict
        ``measurements_received``, ``commands_sent``, ``skipped_measurements``,
        ``policy_errors``, ``compute_time_ms``, ``solve_time_ms``,
        ``rejected_messages``, ``stopped_by`` (``"end"``, ``"idle_timeout"`` or
        ``"startup_timeout"``), ... (also sent in its ``end`` message).

    Raises
    ------
    TypeError
        If ``settings`` or ``endpoints`` have the wrong type.
    """
    if not isinstance(settings, ControllerSettings):
        raise TypeError(f"settings must be ControllerSettings, got {type(settings).__name__}")
    if not isinstance(endpoints, Endpoints):
        raise TypeError(f"endpoints must be Endpoints, got {type(endpoints).__name__}")
    controller = _Controller(settings, endpoints)
    try:
        return controller.run()
    finally:
        controller.close()

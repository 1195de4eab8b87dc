"""Real-time runner: plant, controller and logger as separate processes.

The architecture of the paper's conclusions: the controller (NMPC + EKF) runs in its own
process at the real sample rate, the simulated plant in another, and a third process
records (and optionally displays) the control, state and output signals; they only talk
through messages, so the simulated plant can be replaced by a real one and the processes
can run on different machines.

    python -m nmpc_gym.realtime --env nmpc_gym/Arm-v0 --policy nmpc --duration 10 \\
        [--rate-scale 2] [--json] [--log run.jsonl] [--live-plot]

- :mod:`~nmpc_gym.realtime.plant`: steps the env every ``dt / rate_scale`` wall seconds
  (absolute deadlines on the monotonic clock), publishes measurements, applies the newest
  command (zero-order hold); when a command is late it applies the newest command's plan
  row for the sample, or (no plan) holds the last command for ``hold_timeout`` samples,
  and then a safe action (:mod:`~nmpc_gym.realtime.late`,
  :mod:`~nmpc_gym.realtime.safety`);
- :mod:`~nmpc_gym.realtime.controller`: runs any ``predict()`` policy on each measurement
  and sends the policy's plan with each command (an NMPC's);
- :mod:`~nmpc_gym.realtime.lockstep`: plant and controller in lock step without a clock
  (the cost of injected stalls, reproducibly);
- :mod:`~nmpc_gym.realtime.logger`: writes every message to a JSON-lines file
  (:func:`read_log` reads it), with an optional live plot;
- :mod:`~nmpc_gym.realtime.messages`: the message schema and its checks;
- :mod:`~nmpc_gym.realtime.guards`: one socket per peer (a sender is the socket a message
  arrives on), bounded frame sizes and queues, plausible sequence numbers;
- :mod:`~nmpc_gym.realtime.deadlines`: the deadline accounting, as data;
- :mod:`~nmpc_gym.realtime.runner`: starts the three processes and collects the figures
  (:mod:`~nmpc_gym.realtime.run_report`: the report of a run).

Transport: ZeroMQ PUB/SUB (pyzmq), over ipc (default) or tcp. PUB/SUB because every
stream has two readers (measurements go to the controller and the logger, commands to the
plant and the logger) and because a publisher never blocks on a slow or dead reader: the
plant keeps its clock whatever the other processes do (a PUSH socket would block or queue
towards a dead controller), and a reader that falls behind loses messages, which the
sequence numbers make visible, instead of stalling the sender. The start-up handshake
(``hello`` / ``ready``) makes sure every subscription is in place before the first sample.

Env ids: any registered id of an nmpc_gym tracking env, or a short name of a shipped one
(:mod:`~nmpc_gym.envs.registry`); ``--import MODULE`` imports a user plant's module
in every process first. The names below are imported on first use, so importing the
package needs neither pyzmq nor the controllers; the processes need pyzmq
(``pip install 'nmpc_gym[realtime]'``).
"""

from importlib import import_module

_EXPORTS = {
    "SCHEMA_VERSION": "messages",
    "ControllerSettings": "settings",
    "DeadlineBook": "deadlines",
    "DelayedPolicy": "controller",
    "Endpoints": "settings",
    "InputChoice": "late",
    "LockstepResult": "lockstep",
    "LivePlot": "logger",
    "LoggerSettings": "settings",
    "MessageError": "messages",
    "PlantSettings": "settings",
    "RealtimeRun": "runner",
    "RunConfig": "runner",
    "RunLog": "logger",
    "RunReport": "run_report",
    "SeqWindow": "guards",
    "decode": "messages",
    "encode": "messages",
    "frame_limit": "guards",
    "lock_log": "logger",
    "make_message": "messages",
    "make_policy": "controller",
    "read_log": "logger",
    "resolve_env_id": "__main__",
    "run": "runner",
    "run_controller": "controller",
    "run_logger": "logger",
    "periodic_pauses": "settings",
    "run_lockstep": "lockstep",
    "run_plant": "plant",
    "safe_action": "safety",
    "safe_input": "safety",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))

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
  command (zero-order hold), holds it for ``hold_timeout`` samples when commands stop and
  then applies a safe action (:mod:`~nmpc_gym.realtime.safety`);
- :mod:`~nmpc_gym.realtime.controller`: runs any ``predict()`` policy on each measurement;
- :mod:`~nmpc_gym.realtime.logger`: writes every message to a JSON-lines file
  (:func:`read_log` reads it), with an optional live plot;
- :mod:`~nmpc_gym.realtime.messages`: the message schema and its checks;
- :mod:`~nmpc_gym.realtime.runner`: starts the three processes and collects the figures.

Transport: ZeroMQ PUB/SUB (pyzmq), over ipc (default) or tcp. PUB/SUB because every
stream has two readers (measurements go to the controller and the logger, commands to the
plant and the logger) and because a publisher never blocks on a slow or dead reader: the
plant keeps its clock whatever the other processes do (a PUSH socket would block or queue
towards a dead controller), and a reader that falls behind loses messages, which the
sequence numbers make visible, instead of stalling the sender. The start-up handshake
(``hello`` / ``ready``) makes sure every subscription is in place before the first sample.
"""

from nmpc_gym.realtime.controller import DelayedPolicy, make_policy, run_controller
from nmpc_gym.realtime.logger import LivePlot, RunLog, read_log, run_logger
from nmpc_gym.realtime.messages import SCHEMA_VERSION, MessageError, decode, encode, make_message
from nmpc_gym.realtime.plant import run_plant
from nmpc_gym.realtime.runner import RealtimeRun, RunConfig, RunReport, run
from nmpc_gym.realtime.safety import safe_action, safe_input
from nmpc_gym.realtime.settings import ControllerSettings, Endpoints, LoggerSettings, PlantSettings

__all__ = [
    "SCHEMA_VERSION",
    "ControllerSettings",
    "DelayedPolicy",
    "Endpoints",
    "LivePlot",
    "LoggerSettings",
    "MessageError",
    "PlantSettings",
    "RealtimeRun",
    "RunConfig",
    "RunLog",
    "RunReport",
    "decode",
    "encode",
    "make_message",
    "make_policy",
    "read_log",
    "run",
    "run_controller",
    "run_logger",
    "run_plant",
    "safe_action",
    "safe_input",
]

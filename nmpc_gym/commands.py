"""The ``nmpc-gym`` command: one entry point for the programs of the package.

    nmpc-gym evaluate     --env crane --policy nmpc --policy ppo --episodes 8
    nmpc-gym leaderboard  [--quick] [--robustness]
    nmpc-gym robustness   [--sweep load ...]
    nmpc-gym tune         [--stage noise|weights|optuna]
    nmpc-gym train        --algo ppo --env nmpc_gym/Arm-v0
    nmpc-gym train-sweep  [--dry-run]
    nmpc-gym train-friction
    nmpc-gym learn        --env nmpc_gym/Arm-v0 --scenario unmodelled
    nmpc-gym distill      --env nmpc_gym/Arm-v0 --seed 0 -f agents_zoo/distilled
    nmpc-gym realtime     --env crane --policy nmpc --duration 2
    nmpc-gym compile      [--jobs 2] [ENV_ID ...]

Each subcommand takes the flags of its program (``nmpc-gym SUBCOMMAND --help``); the
programs are the ``main`` functions of :mod:`nmpc_gym.evaluation` and
:mod:`nmpc_gym.training` (in a checkout also ``python -m evaluate.run``, ``python -m
train.rl``, ...). A subcommand whose optional dependencies are missing stops with the
``pip install`` line of the extra that brings them.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["COMMANDS", "Command", "EXTRA_OF_MODULE", "main", "missing_extra_message",
           "run_program"]


@dataclass(frozen=True)
class Command:
    """A subcommand: the module whose ``main(argv)`` runs it, what it does, and the extras
    it needs beyond the core install."""

    module: str
    summary: str
    extras: tuple[str, ...] = ()


COMMANDS: dict[str, Command] = {
    "evaluate": Command("nmpc_gym.evaluation.run",
                        "evaluate policies on seeded episodes and scenarios"),
    "leaderboard": Command("nmpc_gym.evaluation.leaderboard",
                           "the main job: every policy on every env, the reports",
                           ("report",)),
    "robustness": Command("nmpc_gym.evaluation.robustness",
                          "robustness sweeps over plant parameters and noise", ("report",)),
    "tune": Command("nmpc_gym.evaluation.tune",
                    "tune the NMPC weights and the EKF noise on training seeds"),
    "train": Command("nmpc_gym.training.rl", "train an RL agent (rl_zoo3 layout)", ("rl",)),
    "train-sweep": Command("nmpc_gym.training.sweep", "train the shipped set of agents",
                           ("rl",)),
    "train-friction": Command("nmpc_gym.training.friction",
                              "identify the neuro-fuzzy friction model", ("rl",)),
    "learn": Command("nmpc_gym.training.learned_model",
                     "fit the friction model of nmpc-learned (a residual network) or "
                     "nmpc-learned-nf (neuro-fuzzy) from closed-loop data", ("rl",)),
    "distill": Command("nmpc_gym.training.distill",
                       "distil NMPC + adaptive EKF into an MLP policy by DAgger (nmpc-distilled)",
                       ("rl",)),
    "compile": Command("nmpc_gym.evaluation.warm",
                       "compile every plant's kernels into numba's cache (no first-use wait)"),
    "realtime": Command("nmpc_gym.realtime.__main__",
                        "plant, controller and logger as processes at the sample rate",
                        ("realtime",)),
}

#: The top-level module of an optional dependency -> the extra that installs it.
EXTRA_OF_MODULE: dict[str, str] = {
    "torch": "rl", "stable_baselines3": "rl", "sb3_contrib": "rl", "rl_zoo3": "rl",
    "yaml": "rl", "tensorboard": "rl", "zmq": "realtime", "matplotlib": "report",
    "rich": "report", "tqdm": "report", "rliable": "report", "pandas": "report",
    "ray": "ray", "casadi": "dev", "sympy": "dev", "optuna": "tune",
}


def missing_extra_message(exc: ImportError, command: str | None = None) -> str | None:
    """The message for an optional dependency that failed to import (``None`` when the
    missing module is not one an extra brings)."""
    name = (getattr(exc, "name", None) or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    what = f"nmpc-gym {command}" if command else "this feature"
    return (f"{what} needs the optional dependency {name!r}, which is not installed: "
            f"pip install 'nmpc_gym[{extra}]' (with torch==2.13.0 installed first for the "
            f"CPU build of torch)" if extra == "rl" else
            f"{what} needs the optional dependency {name!r}, which is not installed: "
            f"pip install 'nmpc_gym[{extra}]'")


def _usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = ["usage: nmpc-gym SUBCOMMAND [options]   (nmpc-gym SUBCOMMAND --help)", "",
             "subcommands:"]
    for name, cmd in COMMANDS.items():
        extras = f"  [needs nmpc_gym[{','.join(cmd.extras)}]]" if cmd.extras else ""
        lines.append(f"  {name:<{width}}  {cmd.summary}{extras}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nmpc-gym SUBCOMMAND ARGS...``; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if args else 2
    if args[0] in ("-V", "--version"):
        from nmpc_gym import __version__

        print(f"nmpc-gym {__version__}")
        return 0
    name, rest = args[0], args[1:]
    command = COMMANDS.get(name)
    if command is None:
        print(f"nmpc-gym: unknown subcommand {name!r}; known: {', '.join(COMMANDS)}\n\n"
              + _usage(), file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(command.module)
    except ImportError as exc:
        message = missing_extra_message(exc, name)
        if message is None:
            raise
        print(f"nmpc-gym: {message}", file=sys.stderr)
        return 1
    result = module.main(rest)
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def run_program(module_name: str, command: str) -> None:
    """The body of a checkout's program module (``evaluate/run.py``, ...): when it runs as
    ``__main__``, exit with ``nmpc-gym COMMAND`` and the command line's arguments."""
    if module_name == "__main__":
        sys.exit(main([command, *sys.argv[1:]]))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

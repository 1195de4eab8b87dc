"""Command-line helpers: ``argparse`` types that check a range, and a help formatter that
shows every option's default.

The types raise :class:`argparse.ArgumentTypeError` naming the allowed range, so a bad
value is rejected by the parser (exit status 2, ``argument --x: must be ...``) before the
program does anything.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = ["HelpFormatter", "float_range", "int_range"]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` after each option's help, unless the help already names its
    default or there is none to show (flags, ``None``, empty lists)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = "" if action.help is None else action.help
        default = action.default
        if ("default" in text.lower() or default is None or default == []
                or default is argparse.SUPPRESS or not action.option_strings
                or action.nargs == 0):  # a flag: its default says nothing
            return text
        return text + " (default: %(default)s)"


def _range_text(kind: str, low: float | None, high: float | None, low_open: bool) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high is not None:
        parts.append(f"<= {high:g}")
    return f"{kind} {' and '.join(parts)}" if parts else kind


def int_range(low: int | None = None, high: int | None = None) -> Callable[[str], int]:
    """An ``argparse`` type: an int in ``[low, high]`` (either bound may be ``None``)."""
    what = _range_text("an integer", low, high, False)

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {what}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def float_range(low: float | None = None, high: float | None = None, *,
                low_open: bool = False) -> Callable[[str], float]:
    """An ``argparse`` type: a finite number in ``[low, high]`` (``(low, high]`` with
    ``low_open``; either bound may be ``None``)."""
    what = _range_text("a finite number", low, high, low_open)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if not math.isfinite(value) or (low is not None and (
                value < low or (low_open and value == low))) or (
                high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse

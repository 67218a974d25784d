"""What the sub-commands share: exit codes, argument types, status and error lines,
and the output checks that keep an existing file from being overwritten."""

from __future__ import annotations

import argparse
import math
import sys

EXIT_OK = 0
"""Success (also a fit that stopped at its iteration limit: results say so)."""
EXIT_FAILED = 1
"""A computation that failed: NaN/inf or divergence; nothing is written."""
EXIT_BAD_INPUT = 2
"""Bad input: a data file, an option value, an output path."""


def positive_seconds(text: str) -> float:
    """argparse type: a time step in seconds, finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a time step in seconds, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"the time step must be a positive number of seconds, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {text!r}")
    return value


def whole_number(text: str) -> int:
    """argparse type: any whole number."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def status(prog: str, message: str) -> None:
    """A progress line on stderr, prefixed by the command's name."""
    print(f"{prog}: {message}", file=sys.stderr, flush=True)


def fail(prog: str, message: str, code: int) -> int:
    """An error line on stderr; returns ``code`` for ``return fail(...)``."""
    print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
    return code

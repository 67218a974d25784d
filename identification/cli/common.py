"""What the sub-commands share: exit codes, argument types, status and error lines,
and the output checks that keep an existing file from being overwritten."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

EXIT_OK = 0
"""Success (also a fit that stopped at its iteration limit: results say so)."""
EXIT_FAILED = 1
"""A computation that failed: NaN/inf or divergence; nothing is written."""
EXIT_BAD_INPUT = 2
"""Bad input: a data file, an option value, an output path."""


def positive_number(text: str, *, what: str = "a number",
                    must: str = "expected a positive number") -> float:
    """argparse type: a finite number > 0 (``what`` and ``must`` word the refusals)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{must}, got {text!r}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type: a time step in seconds, finite and > 0."""
    return positive_number(text, what="a time step in seconds",
                           must="the time step must be a positive number of seconds")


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


class CommandError(Exception):
    """A step of a command that cannot go on: the message for `fail` and the exit code.

    The steps of a command's ``run`` raise it; ``run`` catches it once and returns
    ``fail(PROG, error.message, error.code)``.
    """

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.message = message
        self.code = code


def check_output_file(path: Path, input_path: Path, *, overwrite: bool, what: str) -> str | None:
    """None when the file ``path`` may be written, else the reason it may not: it is the
    input, a directory, exists without ``overwrite``, or its parent is not a directory."""
    if path.exists() or path.is_symlink():
        try:
            same = input_path.exists() and os.path.samefile(path, input_path)
        except OSError:
            same = False
        if same:
            return f"{what} {path} is the input file; never overwriting an input"
        if path.is_dir():
            return f"{what} {path} is a directory; give a file name"
        if not overwrite:
            return f"{what} {path} exists; pass --overwrite to replace it"
    if path.parent.exists() and not path.parent.is_dir():
        return f"{what} {path}: {path.parent} is not a directory"
    return None


def check_output_dir(out: Path, overwrite: bool, inputs, *, names: tuple[str, ...]) -> str | None:
    """None when the output directory DIR may be written, else why not: it is a file, it
    holds an input that the command would overwrite (one of ``names`` or a plot), or it is
    not empty without ``overwrite``."""
    if out.exists() and not out.is_dir():
        return f"--out {out} exists and is not a directory"
    if out.is_dir():
        here = out.resolve()
        for f in inputs:
            p = Path(f).resolve()
            if p.parent == here and (p.name in names or p.suffix.lower() == ".png"):
                return f"--out {out} would overwrite the input file {f}; choose another directory"
        if any(out.iterdir()) and not overwrite:
            return (f"--out {out} exists and is not empty; pass --overwrite to write into it, or choose "
                    "a new directory")
    return None


def measured_channels(d) -> str:
    """What a file measures, for its progress line: each channel, with the count of its samples
    present where it has gaps (issue 38), the columns without any sample (treated as absent)
    and the ignored columns."""
    from ..data.gaps import count_present, has_gaps

    chans = ", ".join(c + (f" ({count_present(v)} of {d.n_samples} samples present)" if has_gaps(v) else "")
                      for c, v in d.measured.items())
    text = f"measures {chans}" if chans else "measures nothing"
    if d.empty_channels:
        text += f"; no sample in {', '.join(d.empty_channels)} (treated as absent)"
    return text + (f"; ignored columns {', '.join(d.ignored_columns)}" if d.ignored_columns else "")

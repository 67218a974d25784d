"""The ``ieha`` command: ``ieha simulate``, ``ieha fit``, ``ieha tune``.

Each sub-command lives in its own module (``cli_simulate``, ``cli_fit``,
``cli_tune``) that defines ``add_parser(subparsers)`` and ``run(args) -> int``.
Exit codes: 0 success, 1 a computation that failed (diverged, NaN), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = ("simulate", "fit", "tune")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ieha",
        description="Differentiable IEHA simulator: simulate, identify loss parameters, tune PI gains.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"identification.cli_{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"identification.cli_{name}":
                raise
            continue
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # float64 for the whole command: identification needs it (the library itself never
    # touches jax.config; this is an entry point).
    import jax

    jax.config.update("jax_enable_x64", True)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

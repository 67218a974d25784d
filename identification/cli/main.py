"""The ``ieha`` command: ``ieha simulate``, ``ieha fit``, ``ieha tune``, ``ieha design``.

Each sub-command lives in its own module (``simulate``, ``fit``,
``tune``, ``design``) that defines ``add_parser(subparsers)`` and ``run(args) -> int``.
Exit codes: 0 success, 1 a computation that failed (diverged, NaN), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .common import status

SUBCOMMANDS = ("simulate", "fit", "tune", "design")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ieha",
        description="Differentiable IEHA simulator: simulate, identify loss parameters, tune PI gains.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"identification.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"identification.cli.{name}":
                raise
            continue
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    # XLA compiles the simulation loops natively (~5x faster runs, ieha_jax.runtime);
    # an XLA flag, so it must be set before JAX's first computation. Run in-process
    # after JAX has started (tests), the command keeps the process's setting.
    from ieha_jax.runtime import use_compiled_loops

    use_compiled_loops(warn=False)
    parser = build_parser()
    args = parser.parse_args(argv)
    # float64 for the whole command: identification needs it (the library itself never
    # touches jax.config; this is an entry point).
    import jax

    jax.config.update("jax_enable_x64", True)
    _use_compilation_cache(jax)
    return int(args._run(args) or 0)


def compilation_cache_dir() -> str | None:
    """Where compiled XLA programs are kept between runs: ``$IEHA_CACHE_DIR``, by default
    ``~/.cache/ieha-jax/xla``; None when ``IEHA_CACHE_DIR`` is empty or ``off``."""
    path = os.environ.get("IEHA_CACHE_DIR")
    if path is None:
        return os.path.join(os.path.expanduser("~"), ".cache", "ieha-jax", "xla")
    return None if path.strip().lower() in ("", "off", "0", "none") else path


def _use_compilation_cache(jax) -> None:
    # JAX's persistent compilation cache: a second `ieha fit` of the same experiments
    # (same inputs, free set and dt; new measurements or sigma are arguments, not
    # constants) skips XLA's compilation. Tracing still runs. A cache that cannot be
    # used is not an error: the command compiles as without one.
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    except Exception as exc:  # noqa: BLE001 - any failure means: no cache
        status("ieha", f"compilation cache at {path} not used ({exc})")


if __name__ == "__main__":
    sys.exit(main())

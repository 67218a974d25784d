"""The ``ieha`` command: ``ieha simulate``, ``ieha fit``, ``ieha validate``, ``ieha tune``, ``ieha design``.

Each sub-command lives in its own module (``simulate``, ``fit``,
``tune``, ``design``) that defines ``add_parser(subparsers)`` and ``run(args) -> int``.
Exit codes: 0 success, 1 a computation that failed (diverged, NaN), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading

from .common import status

SUBCOMMANDS = ("simulate", "fit", "validate", "tune", "design")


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
    # constants) skips XLA's compilation. Tracing still runs. Every program is kept, the
    # small ones too: a run's dozen small programs (bookkeeping outside jit) compile in
    # 30-100 ms each and load in about a millisecond (issue 15). A cache that cannot be
    # used is not an error: the command compiles as without one.
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    except Exception as exc:  # noqa: BLE001 - any failure means: no cache
        status("ieha", f"compilation cache at {path} not used ({exc})")


def entry() -> None:
    """The ``ieha`` console script: `main`, then the process ends without the interpreter's
    teardown.

    Tearing down JAX's and XLA's runtime and every imported module took 0.3-0.6 s after the
    last line was printed (2-core machine, issue 15). By then everything is written: the
    outputs are closed files, JAX's compilation cache and the program store are written
    when a program is compiled, worker pools and Dask clients are closed by their ``with``
    blocks, and the program store's threads are joined first. What
    is still buffered in stdout and stderr is flushed then."""
    code = main()
    # The program store's threads (`identification.fit.program_store.load_or_compile`), which
    # the interpreter would wait for; not every non-daemon thread: an idle pool worker
    # waits for work until the interpreter's own shutdown stops it.
    from ..fit.program_store import SAVE_THREAD_NAME

    for thread in threading.enumerate():
        if thread.name == SAVE_THREAD_NAME:
            thread.join()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001 - a closed pipe: nothing more can be said
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()

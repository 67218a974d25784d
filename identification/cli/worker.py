"""The entry point of a worker process (`identification.engine`): the settings that
the ``ieha`` command makes at its own start, made once in each spawned or Dask worker.

Idempotent: a Dask worker may run it once per task."""

from __future__ import annotations

import os


def init_worker() -> None:
    """float64, the simulation loops compiled natively, and the persistent compile cache
    shared with the ``ieha`` command (so a worker loads, rather than compiles, a program
    another process has compiled)."""
    from ieha_jax.runtime import use_compiled_loops

    use_compiled_loops(warn=False)
    import jax

    jax.config.update("jax_enable_x64", True)
    from .main import compilation_cache_dir

    path = compilation_cache_dir()
    if path is not None:
        try:
            os.makedirs(path, exist_ok=True)
            jax.config.update("jax_compilation_cache_dir", path)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        except Exception:  # noqa: BLE001 - no cache: the worker compiles as without one
            pass

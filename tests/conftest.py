"""Test entry point: float64 everywhere (the library never touches jax.config), and
the simulation loops compiled natively, as the ``ieha`` command runs them."""

import os
import sys

import ieha_jax.runtime

# Before JAX's first computation: XLA reads the flag when its backend starts.
# tests/test_runtime.py checks that results agree with XLA's default.
ieha_jax.runtime.use_compiled_loops()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

# The numpy/scipy reference model lives beside the tests.
sys.path.insert(0, os.path.dirname(__file__))

# A persistent compilation cache: the same simulations are compiled by several test
# files (and the calibration test refits one problem many times); XLA's compiled
# executables are reused by content, not by Python function identity.
import tempfile  # noqa: E402

_CACHE = os.environ.get("IEHA_TEST_JAX_CACHE", os.path.join(tempfile.gettempdir(), "ieha-jax-test-cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
# The `ieha` command's own cache (identification.cli) points at the same place, not
# at the user's ~/.cache, when tests run the command in-process.
os.environ["IEHA_CACHE_DIR"] = _CACHE
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

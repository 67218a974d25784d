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

# Property-based tests (hypothesis, issue 17): a few examples by default, so the property
# suite stays well under a minute on two slow cores; HYPOTHESIS_PROFILE=slow for a long
# search. No deadline: the first example of a test pays for imports and disk caches.
# No example database (it would write .hypothesis/ into the checkout); a failure prints
# the @reproduce_failure blob instead.
try:
    from hypothesis import HealthCheck, settings
except ModuleNotFoundError:  # the dev extra is not installed: the property tests skip
    pass
else:
    settings.register_profile("default", max_examples=40, deadline=None, database=None, print_blob=True,
                              suppress_health_check=[HealthCheck.too_slow])
    settings.register_profile("slow", max_examples=2000, deadline=None, database=None, print_blob=True,
                              suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

"""Test entry point: float64 everywhere (the library never touches jax.config)."""

import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

# The numpy/scipy reference model lives beside the tests.
sys.path.insert(0, os.path.dirname(__file__))

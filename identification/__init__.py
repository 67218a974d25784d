"""Identification, tuning and command-line tools built on `ieha_jax`."""

"""Residuals and their derivatives along chosen directions, from one compiled program.

The score tests of the mechanism variants (`variant_scores`) need the Jacobian columns of
parameters that the fit at hand did not fit (a variant's), at points off the fit's
(each Stribeck velocity of a grid). `directional_columns` gets them as forward derivatives (`jax.jvp`) of the residuals
of a problem that has those parameters free, called once per direction: measured on a set
with three traces, this program compiled in 8.8 s and ran in 0.36 s a direction, where
one vmapped over 8 directions took 25.5 s to compile and 3.1 s to run (issue 36).

`compile_ahead` starts that compile in a thread of its own, so that it runs beside the
fit's (the score tests of a finished fit then find it done; issue 36, whose cap on what the
tests add to a plain fit's wall time includes their compile).

The program is built on every file's whole grid (a missing sample's row is 0, issue 38),
so that it depends on the files' shapes only, as its key says; the rows present are taken
after the call. Data and noise levels are arguments: one program serves every file set of
these kinds and lengths (a noise study, and the program store across sessions).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import program_store
from .objective import FitProblem, program_fingerprint


def _directional(ext: FitProblem):
    def one(point, tangent, sigma, data):
        return jax.jvp(lambda u: ext.residuals(u, sigma, data), (point,), (tangent,))

    return one


def _program_key(kind: str, ext: FitProblem, args, dt: float) -> str:
    shapes = hashlib.sha256(repr([np.shape(a) for a in jax.tree_util.tree_leaves(args)]).encode()).hexdigest()
    return f"{kind}:{program_fingerprint(ext, 'lm', float(dt))}:{shapes[:16]}"


def present_rows(problem: FitProblem) -> np.ndarray:
    """The rows of the whole-grid residual vector that hold a sample present, in the order
    of the problem's `blocks` without the whole grid."""
    return np.flatnonzero(np.concatenate([~np.isnan(np.asarray(problem.experiments[i].measured[c], dtype=float))
                                          for i, c, _ in dataclasses.replace(problem, full_grid=True).blocks()]))


def _program_inputs(kind: str, ext: FitProblem, point, tangent, sigma: dict[str, float], dt: float):
    """(ext on its whole grid, noise vector, data, example arguments, program key)."""
    ext = dataclasses.replace(ext, full_grid=True)
    sig = jnp.asarray([sigma[c] for c in ext.channels])
    data = ext.measured_data()
    args = (jnp.asarray(point), jnp.asarray(tangent), sig, data)
    return ext, sig, data, args, _program_key(kind, ext, args, dt)


COMPILE_THREAD_NAME = "ieha-directional-compile"


def compile_ahead(ext: FitProblem, point, tangent, sigma: dict[str, float], *, dt: float, compile_cache: dict,
                  kind: str = "directional") -> None:
    """Start compiling (or loading from the program store) the program of
    `directional_columns` for ``ext`` in a thread of its own; ``compile_cache`` then holds a
    `concurrent.futures.Future` of it, which `directional_columns` waits for. Only the
    shapes of ``point``, ``tangent`` and ``sigma``'s channels matter. The thread is not a
    daemon: the interpreter waits for a compile in flight."""
    ext, _sig, _data, args, key = _program_inputs(kind, ext, point, tangent, sigma, dt)
    if key in compile_cache:
        return
    compile_cache[key] = program_store.load_or_compile_in_thread(jax.jit(_directional(ext)), key, args,
                                                                 COMPILE_THREAD_NAME)


def directional_columns(ext: FitProblem, points, tangents, sigma: dict[str, float], *, dt: float,
                        compile_cache: dict | None = None, kind: str = "directional",
                        timings: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(r, columns): the noise-weighted residuals at ``points[0]`` and, per direction k, the
    derivative of the residuals at ``points[k]`` along ``tangents[k]`` (columns, one per
    direction), on the samples present. ``sigma``: SI noise level per channel of ``ext``;
    ``timings`` receives the seconds spent compiling or waiting for a compile started by
    `compile_ahead` (0 for a program served by the cache or the store) as "compile_s"."""
    ext, sig, data, args, key = _program_inputs(kind, ext, points[0], tangents[0], sigma, dt)
    rows = present_rows(ext)
    program = (compile_cache or {}).get(key)
    started = time.perf_counter()
    if isinstance(program, concurrent.futures.Future):
        program = program.result()
        compile_cache[key] = program
    if program is None:
        program = program_store.load_or_compile(jax.jit(_directional(ext)), key, args)
        if compile_cache is not None:
            compile_cache[key] = program
    if timings is not None:
        timings["compile_s"] = time.perf_counter() - started
    outs = [program(jnp.asarray(p), jnp.asarray(t), sig, data) for p, t in zip(points, tangents)]
    r = np.asarray(outs[0][0])[rows]
    return r, np.stack([np.asarray(o[1])[rows] for o in outs], axis=1)

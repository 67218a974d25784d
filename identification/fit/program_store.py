"""Compiled residual programs kept on disk between sessions, keyed without tracing (issue 15).

JAX's persistent compilation cache skips XLA's compilation of a program it has seen, but
its key is the lowered program, so every session still traces and lowers the simulation
and its Jacobian first (on data/, 2-core machine: 2.5-3 s of a 3 s warm "compile"). A fit's
residual program depends only on its static choices and its data's shapes
(`objective.program_fingerprint`; the measurements and the input signals are arguments, and
each file is padded to its bucket's number of samples, `buckets`), so the executable can be
kept under that fingerprint and loaded without tracing anything, also for files of other
lengths in the same buckets.

The store lives beside JAX's compilation cache (``jax_compilation_cache_dir``, which the
entry points set, e.g. ``ieha``'s ``IEHA_CACHE_DIR``): none is used when the caller set
none. Its key adds everything the fingerprint leaves out that changes the executable: the
source of ``ieha_jax`` and of the modules of ``identification`` the program is traced from
(`PROGRAM_MODULES`; an edit there invalidates every program), the JAX
and jaxlib versions, the XLA flags, float64 mode and the device. A program that cannot be
read, written or loaded is not an error: the caller compiles as without a store. A program
is kept only after a copy loaded back reproduced its output (`save`).
"""

from __future__ import annotations

import concurrent.futures
import functools
import hashlib
import os
import pickle
import threading
from pathlib import Path

import jax
import numpy as np
from jax.experimental import serialize_executable

SUBDIRECTORY = "ieha-programs"

PROGRAM_MODULES = ("data/experiments.py", "fit/objective.py", "fit/transforms.py", "fit/optimize.py",
                   "fit/initial_state.py", "fit/sensor_lag.py", "fit/buckets.py")
"""The modules of ``identification`` that the residual program is traced from (with all of
``ieha_jax``), and `buckets`, which pads the data it is called with: an edit elsewhere (a
report) keeps the stored programs."""

COMPILE_OPTIONS = {"xla_embed_ir_in_executable": False}
"""XLA's default, passed explicitly when compiling for the store: the compile options are part
of JAX's persistent-cache key, so the program is compiled afresh rather than loaded from JAX's
cache, whose CPU executables do not serialise whole (`save`)."""


SAVE_THREAD_NAME = "ieha-program-store-save"
"""The name of the threads that keep a freshly compiled program (`load_or_compile`)."""


def load_or_compile(fn, fingerprint: str, args, on_lowered=None):
    """The stored program of the fingerprint for these example arguments, or ``fn`` (jitted)
    lowered and compiled for them, and kept when a store is in use (`for_store`, `save`).
    ``on_lowered``: called once the program is traced and lowered, before XLA compiles it
    (which leaves the GIL: another thread may trace then), or once it is loaded.

    The keeping runs in a thread of its own (not a daemon: the interpreter waits for it, and
    so does the ``ieha`` command before it ends): `save`'s check runs the program twice and
    serialises it, ~1 s of a cold fit that the fit's first iterations now overlap (they wait
    on XLA, which leaves the GIL; issue 15)."""
    lowered = on_lowered or (lambda: None)
    program = load(fingerprint, args)
    if program is not None:
        lowered()
        return program
    if store_dir() is None:
        lowering = fn.lower(*args)
        lowered()
        return lowering.compile()
    lowering = for_store(fn, fingerprint).lower(*args)
    lowered()
    program = lowering.compile(COMPILE_OPTIONS)
    threading.Thread(target=save, args=(fingerprint, program, args), name=SAVE_THREAD_NAME).start()
    return program


def load_or_compile_in_thread(fn, fingerprint: str, args, thread_name: str,
                              on_lowered=None) -> concurrent.futures.Future:
    """`load_or_compile` in a thread of its own named ``thread_name`` (not a daemon: the
    interpreter waits for a compile in flight): a `concurrent.futures.Future` of the
    program, or of the exception that stopped it, for whoever waits for it."""
    future: concurrent.futures.Future = concurrent.futures.Future()

    def work():
        try:
            future.set_result(load_or_compile(fn, fingerprint, args, on_lowered))
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits for the program
            future.set_exception(exc)

    threading.Thread(target=work, name=thread_name).start()
    return future


def for_store(fn, fingerprint: str):
    """``fn`` (jitted) inside a jitted program named after the program's store key.

    The name is part of the lowered module, hence of JAX's persistent-cache key: after an
    edit that changes the store key but not the lowered program (a docstring in
    ``ieha_jax``), JAX's cache would otherwise hand back its own executable, which `save`
    cannot keep, and every later session would trace again (2.5-3 s) instead of loading
    (0.5 s). XLA inlines the inner call: the executable computes the same. (Compile options
    cannot carry the key: JAX's cache key drops the dump options, and the others change
    what XLA does.)"""
    path = program_path(fingerprint)
    tag = path.stem[:24] if path is not None else "unstored"

    def program(*args):
        return fn(*args)

    program.__name__ = program.__qualname__ = f"ieha_program_{tag}"
    return jax.jit(program)


def store_dir() -> Path | None:
    """The store's folder: ``ieha-programs`` in JAX's compilation cache folder, or None."""
    base = jax.config.jax_compilation_cache_dir  # read only: the entry point chose it
    return Path(base) / SUBDIRECTORY if base else None


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """sha256 of the modules the program is traced from (read once a process)."""
    import ieha_jax

    h = hashlib.sha256()
    # identification/ from this module's place (importing the package here would be a cycle)
    sim_root, id_root = Path(ieha_jax.__file__).parent, Path(__file__).resolve().parents[1]
    for path in sorted(sim_root.rglob("*.py")) + [id_root / name for name in PROGRAM_MODULES]:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _environment() -> str:
    """What else changes an executable: versions, XLA flags, float64 mode, the device."""
    import jaxlib

    device = jax.devices()[0]
    return repr((jax.__version__, jaxlib.__version__, os.environ.get("XLA_FLAGS", ""),
                 bool(jax.config.jax_enable_x64), device.platform, getattr(device, "device_kind", "")))


def program_path(fingerprint: str) -> Path | None:
    """Where the program of a fingerprint is kept (None without a store)."""
    folder = store_dir()
    if folder is None:
        return None
    key = hashlib.sha256((fingerprint + _source_digest() + _environment()).encode()).hexdigest()
    return folder / f"{key}.program"


def load(fingerprint: str, args):
    """The stored executable for these example arguments (their pytree structure), or None."""
    path = program_path(fingerprint)
    if path is None or not path.is_file():
        return None
    try:
        serialized, out_tree = pickle.loads(path.read_bytes())
        in_tree = jax.tree_util.tree_structure((tuple(args), {}))
        return serialize_executable.deserialize_and_load(serialized, in_tree, out_tree)
    except Exception:  # noqa: BLE001 - a stale or unreadable program: compile instead
        return None


def save(fingerprint: str, compiled, args) -> bool:
    """Keep an executable if a copy loaded back computes what it computes on ``args``
    (written atomically; returns whether it was kept: it is a cache, failures are silent).

    The check is not idle: on CPU, an executable that JAX itself loaded from its persistent
    cache serialises without some of its functions (jaxlib 0.10: "Function
    compare_convert_fusion not found" when the copy runs), so only a freshly compiled one
    is kept."""
    path = program_path(fingerprint)
    if path is None:
        return False
    try:
        serialized, _, out_tree = serialize_executable.serialize(compiled)
        in_tree = jax.tree_util.tree_structure((tuple(args), {}))
        copy = serialize_executable.deserialize_and_load(serialized, in_tree, out_tree)
        same = jax.tree_util.tree_map(lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b),
                                                                        equal_nan=True)),
                                      compiled(*args), copy(*args))
        if not all(jax.tree_util.tree_leaves(same)):
            return False
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")  # one per writer
        tmp.write_bytes(pickle.dumps((serialized, out_tree)))
        os.replace(tmp, path)
        return True
    except Exception:  # noqa: BLE001
        return False

"""Compiled residual programs kept on disk between sessions, keyed without tracing (issue 15).

JAX's persistent compilation cache skips XLA's compilation of a program it has seen, but
its key is the lowered program, so every session still traces and lowers the simulation
and its Jacobian first (on data/, 2-core machine: 2.5-3 s of a 3 s warm "compile"). A fit's
residual program depends only on its static choices and its data's shapes
(`fitting._fingerprint`; the measurements and the input signals are arguments), so the
executable can be kept under that fingerprint and loaded without tracing anything.

The store lives beside JAX's compilation cache (``jax_compilation_cache_dir``, which the
entry points set, e.g. ``ieha``'s ``IEHA_CACHE_DIR``): none is used when the caller set
none. Its key adds everything the fingerprint leaves out that changes the executable: the
source of ``ieha_jax`` and ``identification`` (any edit invalidates every program), the JAX
and jaxlib versions, the XLA flags, float64 mode and the device. A program that cannot be
read, written or loaded is not an error: the caller compiles as without a store.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
from pathlib import Path

import jax
from jax.experimental import serialize_executable

SUBDIRECTORY = "ieha-programs"


def store_dir() -> Path | None:
    """The store's folder: ``ieha-programs`` in JAX's compilation cache folder, or None."""
    base = jax.config.jax_compilation_cache_dir  # read only: the entry point chose it
    return Path(base) / SUBDIRECTORY if base else None


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """sha256 of every module of ieha_jax and identification (read once a process)."""
    import identification
    import ieha_jax

    h = hashlib.sha256()
    for package in (ieha_jax, identification):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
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


def save(fingerprint: str, compiled) -> None:
    """Keep an executable (written atomically; failures are silent: it is a cache)."""
    path = program_path(fingerprint)
    if path is None:
        return
    try:
        serialized, _, out_tree = serialize_executable.serialize(compiled)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps((serialized, out_tree)))
        os.replace(tmp, path)
    except Exception:  # noqa: BLE001
        return

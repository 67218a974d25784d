"""How XLA's CPU compiler should compile the simulation loops (an entry-point setting).

The simulator is a `lax.scan` of implicit steps whose Newton iterations are a
`lax.while_loop`; a step is a few hundred scalar operations. By default XLA's CPU
runtime executes a loop body as a sequence of small compiled kernels ("thunks"),
one dispatch per fused group of scalar operations: ~100 kernels a step, and the
dispatch, not the arithmetic, is most of a step's cost. XLA compiles a *small*
while loop (by its cost analysis: fewer bytes accessed per iteration than
``xla_cpu_small_while_loop_byte_threshold``, 1024 by default) into one native loop
instead. The simulation's loops are larger than that default, so they run as
thunks. Raising the threshold (`SMALL_WHILE_LOOP_BYTES`) compiles them natively.

Measured on the seed's Fig. 5 (0.2 s at dt = 1e-5, sdirk2, the 2-core machine,
same process conditions; docs/benchmarks.md): forward run 242 -> 48 ms, `grad` 1096 -> 124 ms,
the fit Jacobian of data/ 1.38 -> 0.47 s; results equal to ~1e-13 relative
(different instruction order).

The setting is an XLA flag read once, when JAX first starts its backend, so it
belongs at the program's entry point, like ``jax_enable_x64``: the library never
sets it by itself. `use_compiled_loops` does it; the ``ieha`` command, the tests
and the scripts under ``experiments/`` call it first thing.
"""

from __future__ import annotations

import os
import re
import warnings

SMALL_WHILE_LOOP_BYTES = 10**8
"""The byte threshold below which XLA's CPU compiler compiles a while loop natively.

Measured on the seed's Fig. 5 and data/'s fit Jacobian (docs/benchmarks.md, "Compiled loops"):
3e4 leaves the derivative loops as thunks (`grad` 1349 ms against 124 ms); 1e5, 1e6
and 1e8 give the same forward and Jacobian times within noise. 1e8 covers the loops
of long traces and many parameters too."""

_OPTION = "xla_cpu_small_while_loop_byte_threshold"
_EXTRA = "--xla_backend_extra_options="
# The flag's value: a double- or single-quoted string, or up to the next whitespace.
_EXTRA_RE = re.compile(r"(?:^|(?<=\s))--xla_backend_extra_options=(\"[^\"]*\"|'[^']*'|\S*)")


def xla_flags_with_compiled_loops(xla_flags: str, threshold: int = SMALL_WHILE_LOOP_BYTES) -> str:
    """``XLA_FLAGS`` with the small-while-loop threshold added.

    A threshold already present is the user's choice and is kept. Other backend
    extra options are kept: the threshold joins the comma-separated list of an
    existing ``--xla_backend_extra_options`` (inside its quotes, if quoted: XLA ignores
    what follows a closing quote) rather than adding a second flag. The rest of the
    string is left exactly as it was.
    """
    if _OPTION in xla_flags:
        return xla_flags
    entry = f"{_OPTION}={int(threshold)}"
    match = _EXTRA_RE.search(xla_flags)
    if match is None:
        sep = " " if xla_flags.strip() else ""
        return xla_flags.rstrip() + sep + _EXTRA + entry
    value = match.group(1)
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "\"'":
        inner = value[1:-1]
        value = value[0] + (f"{inner},{entry}" if inner else entry) + value[0]
    else:
        value = f"{value},{entry}" if value else entry
    return xla_flags[:match.start(1)] + value + xla_flags[match.end(1):]


def xla_flags_without_compiled_loops(xla_flags: str) -> str:
    """``XLA_FLAGS`` with the small-while-loop threshold removed (XLA's default loop runtime).

    The inverse of `xla_flags_with_compiled_loops`, for comparisons in a fresh
    interpreter: the other backend extra options and every other flag stay as they
    were; an extra-options flag left empty is dropped.
    """
    match = _EXTRA_RE.search(xla_flags)
    if match is None or _OPTION not in match.group(1):
        return xla_flags
    value = match.group(1)
    quote = value[0] if len(value) >= 2 and value[0] == value[-1] and value[0] in "\"'" else ""
    inner = value[1:-1] if quote else value
    kept = ",".join(e for e in inner.split(",") if e and not e.startswith(_OPTION + "="))
    if not kept:
        return (xla_flags[:match.start()] + xla_flags[match.end():]).strip()
    return xla_flags[:match.start(1)] + quote + kept + quote + xla_flags[match.end(1):]


def use_compiled_loops(threshold: int = SMALL_WHILE_LOOP_BYTES, *, warn: bool = True) -> bool:
    """Have XLA's CPU compiler compile the simulation loops natively (~5x faster runs).

    Call it at the program's entry point, before the first JAX computation: it adds
    the threshold to the ``XLA_FLAGS`` environment variable, which XLA reads when the
    backend starts. Returns True when the setting is (or was already) in
    ``XLA_FLAGS``; False, with a `RuntimeWarning` unless ``warn`` is False, when
    JAX's backend had already started without it (the environment is then left
    unchanged: the setting could not take effect, and JAX's compilation cache keys
    on ``XLA_FLAGS``).

    Example:
      >>> import ieha_jax
      >>> ieha_jax.use_compiled_loops()  # first thing, before any simulation
      True
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if _OPTION in flags:
        return True
    if _backends_started():
        if warn:
            warnings.warn(
                "ieha_jax.use_compiled_loops() was called after JAX started its backend, so XLA "
                "keeps its default and the simulations run ~5x slower; call it at the start of "
                f"the program, or set XLA_FLAGS='{xla_flags_with_compiled_loops('', threshold)}'",
                RuntimeWarning, stacklevel=2)
        return False
    os.environ["XLA_FLAGS"] = xla_flags_with_compiled_loops(flags, threshold)
    return True


def _backends_started() -> bool:
    # JAX has no public query for this. Without the private one (a future JAX), assume
    # not started: the call belongs at an entry point, where that is true, and a late
    # call then merely has no effect (it would also label later entries of a
    # persistent compilation cache with a flag they were not compiled with).
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # noqa: BLE001 - a JAX without this function
        return False

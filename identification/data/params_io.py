"""Reading and writing parameter files (the ``params.json`` format of ``ieha fit``).

Two input forms are accepted::

    {"parameters": {"C_d": {"value": 0.66, ...}, ...}, ...}   # written by ieha fit
    {"C_d": 0.66, "K_leak": 4e-14}                             # plain overrides

Values are SI. Unknown names are an error that lists the valid ones.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

from ieha_jax import MECHANISMS, PARAM_NAMES, Params, canonical_mechanisms


class ParamsFileError(ValueError):
    """A parameter file that cannot be read; the message names the file and the entry."""


def _read_json(path: Path) -> Any:
    """The JSON document of a file: UTF-8 (a byte-order mark is allowed) or UTF-16 with a
    byte-order mark; object keys must be unique (a repeated key would silently win)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ParamsFileError(f"{path}: cannot read the parameter file ({exc.strerror or exc})") from None
    except ValueError:  # a path the operating system cannot take (a NUL character)
        raise ParamsFileError(f"{path}: not a valid file name") from None
    try:
        text = raw.decode("utf-16") if raw.startswith((b"\xff\xfe", b"\xfe\xff")) else raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ParamsFileError(f"{path}: not a UTF-8 text file (byte {exc.start + 1}: {exc.reason}); "
                              "a parameter file is JSON text") from None
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise ParamsFileError(f"{path}: line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg})") from None
    except _RepeatedKey as exc:
        raise ParamsFileError(f"{path}: the key {exc.args[0]!r} appears twice in one object; which value "
                              "holds is ambiguous") from None
    except RecursionError:
        raise ParamsFileError(f"{path}: not a parameter file (JSON nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ParamsFileError(f"{path}: not valid JSON ({exc})") from None


class _RepeatedKey(ValueError):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _RepeatedKey(key)
        out[key] = value
    return out


def _finite_float(value: Any) -> float | None:
    """A JSON number as a finite float, else None (true/false, strings, NaN, inf and
    integers beyond float's range are not parameter values)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _overrides_of(path: Path, doc: Any) -> dict[str, float]:
    if not isinstance(doc, dict):
        raise ParamsFileError(f"{path}: expected a JSON object of parameters, got {type(doc).__name__}")
    entries = doc["parameters"] if "parameters" in doc else doc
    if not isinstance(entries, dict):
        raise ParamsFileError(f"{path}: \"parameters\" must be an object of name -> value")
    out: dict[str, float] = {}
    for name, entry in entries.items():
        if name == "mechanisms" and entries is doc:  # the flat form's list of variants
            continue
        if name not in PARAM_NAMES:
            raise ParamsFileError(
                f"{path}: unknown parameter {name!r}; the parameters are {', '.join(PARAM_NAMES)}")
        value = entry.get("value") if isinstance(entry, dict) else entry
        number = _finite_float(value)
        if number is None:
            shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
            raise ParamsFileError(f"{path}: parameter {name!r}: expected a finite number, got {shown}")
        out[name] = number
    return out


def _mechanisms_of(path: Path, doc: Any) -> tuple[str, ...] | None:
    """The file's ``mechanisms`` (MODEL.md section 6 variants), None where it has none (a
    v1.1 file); `ParamsFileError` for anything but a list of known variant names."""
    if not isinstance(doc, dict) or "mechanisms" not in doc:
        return None
    names = doc["mechanisms"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ParamsFileError(f"{path}: \"mechanisms\" must be a list of variant names "
                              f"({', '.join(MECHANISMS)}), got {names!r}")
    try:
        return canonical_mechanisms(names)
    except ValueError as exc:
        raise ParamsFileError(f"{path}: {exc}") from None


def read_mechanisms(path: str | os.PathLike) -> tuple[str, ...] | None:
    """The active mechanism variants a parameter file names (None: the file names none,
    so it is MODEL.md v1.1's model unless the caller says otherwise)."""
    path = Path(path)
    return _mechanisms_of(path, _read_json(path))


def read_param_overrides(path: str | os.PathLike) -> dict[str, float]:
    """Parameter overrides {name: SI value} from a JSON file in either form.

    Raises:
      ParamsFileError: the file cannot be read, is not JSON (UTF-8, or UTF-16 with a
        byte-order mark; no repeated keys), or holds an unknown name or a value that is
        not a finite number. The message names the file (and the line and column of a
        JSON syntax error, or the parameter).
    """
    path = Path(path)
    return _overrides_of(path, _read_json(path))


def read_params(path: str | os.PathLike | None, base: Params | None = None) -> Params:
    """`Params` with the overrides of a file applied (``base`` or the defaults when None)."""
    base = Params() if base is None else base
    if path is None:
        return base
    path = Path(path)
    doc = _read_json(path)
    mechanisms = _mechanisms_of(path, doc)
    out = base.replace(**_overrides_of(path, doc))
    return out if mechanisms is None else out.replace(mechanisms=mechanisms)


def read_fit_document(path: str | os.PathLike) -> dict[str, Any]:
    """The whole JSON document of a ``params.json`` written by ``ieha fit`` (its parameters
    validated as by `read_param_overrides`; `ParamsFileError` otherwise)."""
    path = Path(path)
    doc = _read_json(path)
    _overrides_of(path, doc)
    _mechanisms_of(path, doc)
    return doc


def _umask_mode() -> int:
    """The mode a plainly created file gets (mkstemp's files are 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def write_bytes_atomic(path: str | os.PathLike, payload: bytes) -> None:
    """Write a file so that a crash never leaves a half-written one (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write a UTF-8 text file atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, doc: Any) -> None:
    """Write JSON atomically; NaN/inf are refused (json's allow_nan=False)."""
    write_text_atomic(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")

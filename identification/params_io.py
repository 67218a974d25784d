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

from ieha_jax import PARAM_NAMES, Params


class ParamsFileError(ValueError):
    """A parameter file that cannot be read; the message names the file and the entry."""


def read_param_overrides(path: str | os.PathLike) -> dict[str, float]:
    """Parameter overrides {name: SI value} from a JSON file in either form."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParamsFileError(f"{path}: cannot read the parameter file ({exc.strerror})") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParamsFileError(f"{path}: line {exc.lineno}, column {exc.colno}: not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict):
        raise ParamsFileError(f"{path}: expected a JSON object of parameters, got {type(doc).__name__}")
    entries = doc["parameters"] if "parameters" in doc else doc
    if not isinstance(entries, dict):
        raise ParamsFileError(f"{path}: \"parameters\" must be an object of name -> value")
    out: dict[str, float] = {}
    for name, entry in entries.items():
        if name not in PARAM_NAMES:
            raise ParamsFileError(
                f"{path}: unknown parameter {name!r}; the parameters are {', '.join(PARAM_NAMES)}")
        value = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParamsFileError(f"{path}: parameter {name!r}: expected a finite number, got {value!r}")
        out[name] = float(value)
    return out


def read_params(path: str | os.PathLike | None, base: Params | None = None) -> Params:
    """`Params` with the overrides of a file applied (``base`` or the defaults when None)."""
    base = Params() if base is None else base
    if path is None:
        return base
    return base.replace(**read_param_overrides(path))


def read_fit_document(path: str | os.PathLike) -> dict[str, Any]:
    """The whole JSON document of a ``params.json`` written by ``ieha fit``."""
    path = Path(path)
    read_param_overrides(path)  # validates
    return json.loads(path.read_text())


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

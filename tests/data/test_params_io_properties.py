"""Property-based tests of the parameter file reader (`identification.data.params_io`, issue 17).

`read_param_overrides`, `read_params` and `read_fit_document` on valid files in both
forms, on random JSON and on random bytes: a correct load, or a `ParamsFileError`
whose message starts with the file's name. No other exception.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from identification.data.params_io import (ParamsFileError, read_fit_document, read_param_overrides,
                                           read_params)
from ieha_jax import PARAM_NAMES, Params  # noqa: E402

_names = itertools.count()


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("params")


def write_file(folder: Path, payload: bytes) -> Path:
    path = folder / f"p{next(_names)}.json"
    path.write_bytes(payload)
    return path


FINITE = st.floats(allow_nan=False, allow_infinity=False)
OVERRIDES = st.dictionaries(st.sampled_from(PARAM_NAMES), st.one_of(FINITE, st.integers(-10**6, 10**6)))


def fit_document(overrides: dict) -> dict:
    """The shape of ``ieha fit``'s params.json, as far as the reader looks."""
    return {"parameters": {n: {"value": v, "unit": "SI", "free": True} for n, v in overrides.items()},
            "free": sorted(overrides), "cost": 1.0}


@given(overrides=OVERRIDES, form=st.sampled_from(("plain", "fit")),
       encoding=st.sampled_from(("utf-8", "utf-8-sig", "utf-16")), indent=st.sampled_from((None, 2)))
def test_a_valid_file_loads_its_values(folder, overrides, form, encoding, indent):
    doc = overrides if form == "plain" else fit_document(overrides)
    path = write_file(folder, json.dumps(doc, indent=indent).encode(encoding))
    got = read_param_overrides(path)
    assert got == {n: float(v) for n, v in overrides.items()}
    assert all(type(v) is float for v in got.values())
    assert read_params(path) == Params().replace(**got)
    if form == "fit":
        assert read_fit_document(path) == doc


def expected_overrides(doc):
    """What the reader must return for a JSON document, or None where it must refuse."""
    if not isinstance(doc, dict):
        return None
    entries = doc["parameters"] if "parameters" in doc else doc
    if not isinstance(entries, dict):
        return None
    out = {}
    for name, entry in entries.items():
        value = entry.get("value") if isinstance(entry, dict) else entry
        if name not in PARAM_NAMES or isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        try:
            number = float(value)
        except OverflowError:
            return None
        if not math.isfinite(number):
            return None
        out[name] = number
    return out


KEY = st.one_of(st.sampled_from(PARAM_NAMES + ("parameters", "value", "C_D", "")), st.text(max_size=6))
SCALAR = st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.integers(10**308, 10**320),
                   st.text(max_size=6))
JSON = st.recursive(SCALAR, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                    st.dictionaries(KEY, inner, max_size=4)), max_leaves=12)


def check_refusal(path: Path, read) -> ParamsFileError:
    with pytest.raises(ParamsFileError) as info:
        read(path)
    assert str(info.value).startswith(f"{path}: ")
    return info.value


@given(doc=st.one_of(JSON, st.dictionaries(KEY, JSON, max_size=5),
                     st.dictionaries(st.just("parameters"), st.dictionaries(KEY, JSON, max_size=4))))
def test_any_json_loads_as_the_reader_promises_or_is_refused(folder, doc):
    path = write_file(folder, json.dumps(doc).encode())  # NaN and Infinity as JSON's extension writes them
    expected = expected_overrides(doc)
    if expected is None:
        check_refusal(path, read_param_overrides)
        check_refusal(path, read_params)
        check_refusal(path, read_fit_document)
    else:
        assert read_param_overrides(path) == expected
        assert read_params(path) == Params().replace(**expected)
        got = read_fit_document(path)
        assert json.dumps(got) == json.dumps(doc)


@given(payload=st.one_of(st.binary(max_size=200),
                         st.binary(max_size=50).map(lambda b: b'{"C_d": ' + b),
                         st.text(max_size=40).map(lambda s: s.encode("utf-8", "surrogatepass"))))
def test_any_bytes_load_or_are_refused_with_a_params_file_error(folder, payload):
    path = write_file(folder, payload)
    for read in (read_param_overrides, read_params, read_fit_document):
        try:
            read(path)
        except ParamsFileError as err:
            assert str(err).startswith(f"{path}: ")


@pytest.mark.parametrize("text, words", [
    ('{"C_d": 0.6, "C_d": 0.7}', "appears twice"),
    ('{"parameters": {"C_d": {"value": 1' + "0" * 5000 + '}}}', "not valid JSON"),
    ('{"C_d": 1' + "0" * 400 + "}", "expected a finite number"),
    ("[" * 100000 + "]" * 100000, "nested too deeply"),
    ('{"C_d": NaN}', "expected a finite number"),
    ('{"C_d": 1e999}', "expected a finite number"),
    ('{"C_d": 0.6', "line 1, column 12: not valid JSON"),
])
def test_edge_documents_are_refused_with_a_reason(tmp_path, text, words):
    path = tmp_path / "p.json"
    path.write_text(text)
    err = check_refusal(path, read_param_overrides)
    assert words in str(err)


def test_latin1_bytes_and_unreadable_paths_are_refused(tmp_path):
    path = tmp_path / "p.json"
    path.write_bytes(b'{"C_d": 0.6, "note": "caf\xe9"}')
    assert "not a UTF-8 text file" in str(check_refusal(path, read_param_overrides))
    check_refusal(tmp_path / "missing.json", read_param_overrides)
    check_refusal(tmp_path, read_param_overrides)  # a directory
    check_refusal(Path(str(tmp_path / "nul") + "\0.json"), read_param_overrides)

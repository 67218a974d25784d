"""Parameter files with mechanism variants (MODEL.md section 6): `mechanisms` is read with
the values, a file without it loads as MODEL.md v1.1, and a bad list is refused."""

from __future__ import annotations

import json

import pytest

from identification.data.params_io import ParamsFileError, read_fit_document, read_mechanisms, read_params


def _write(tmp_path, doc, name="params.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_a_fit_document_with_variants_loads_them(tmp_path):
    path = _write(tmp_path, {"parameters": {"F_C": {"value": 9.0}, "F_S": {"value": 20.0}, "v_s": {"value": 4e-3},
                                            "K_t": {"value": 1e-10}},
                             "mechanisms": ["turbulent_leak", "stribeck"]})
    p = read_params(path)
    assert p.mechanisms == ("stribeck", "turbulent_leak")
    assert (p.F_S, p.v_s, p.K_t, p.F_C) == (20.0, 4e-3, 1e-10, 9.0)
    assert read_mechanisms(path) == ("stribeck", "turbulent_leak")
    read_fit_document(path)


def test_a_file_without_mechanisms_is_v1_1(tmp_path):
    p = read_params(_write(tmp_path, {"parameters": {"F_C": 9.0}}))
    assert p.mechanisms == () and p.F_C == 9.0
    flat = read_params(_write(tmp_path, {"F_C": 7.0, "mechanisms": ["fill_exponent"], "n_fill": 3.0}, "flat.json"))
    assert flat.mechanisms == ("fill_exponent",) and flat.n_fill == 3.0


@pytest.mark.parametrize("bad", [["stiction"], "stribeck", [1], {"stribeck": True}])
def test_a_bad_mechanisms_entry_is_refused_with_the_file(tmp_path, bad):
    path = _write(tmp_path, {"parameters": {"F_C": 9.0}, "mechanisms": bad})
    with pytest.raises(ParamsFileError, match="params.json"):
        read_params(path)
    with pytest.raises(ParamsFileError):
        read_fit_document(path)

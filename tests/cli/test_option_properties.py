"""Property-based tests of ``ieha fit``'s option parsers (issue 17): ``--fix``, ``--sigma``
and ``--free`` (`identification.cli.fit.parse_fix`, `parse_sigma`, `parse_free`).

Each value is parsed correctly, or refused with the parsers' input error (the command
turns it into exit code 2) whose message names the option. No other exception.
"""

from __future__ import annotations

import math

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from identification.cli.fit import _InputError, parse_fix, parse_free, parse_sigma
from identification.data.csv_files import CHANNELS
from ieha_jax import PARAM_NAMES  # noqa: E402

SPACE = st.sampled_from(("", " ", "  ", "\t"))
NUMBER_TEXT = st.one_of(st.floats(allow_nan=False, allow_infinity=False).map(repr),
                        st.integers(-10**6, 10**6).map(str),
                        st.floats(-1e3, 1e3).map("{:.3e}".format))
ODD = st.sampled_from(("", "=", "==", " = ", "nan", "inf", "-inf", "1e999", "1,5", "0x10", "C_d", "C_d=",
                       "=1", "y_mm", "y_mm=0", "y_mm=-1", "C_d=1=2", "c_d=1", ",", "C_d,,K_leak", "é=1"))


def pair(names):
    return st.tuples(st.sampled_from(names), SPACE, SPACE, NUMBER_TEXT, SPACE).map(
        lambda p: (p[0], f"{p[1]}{p[0]}{p[2]}={p[2]}{p[3]}{p[4]}", float(p[3])))


def check_refused(parse, value, option: str) -> str:
    with pytest.raises(_InputError) as info:
        parse(value)
    message = str(info.value)
    assert message.startswith(option) and len(message) > len(option) + 10, message
    return message


# --- --fix -------------------------------------------------------------------------------

@given(st.lists(pair(PARAM_NAMES), max_size=6, unique_by=lambda p: p[0]))
def test_fix_parses_name_value_pairs(pairs):
    assert parse_fix([item for _, item, _ in pairs]) == {name: value for name, _, value in pairs}


def expected_pairs(items, valid):
    """{name: value} that a pair parser must return, or None where it must refuse."""
    out = {}
    for item in items:
        if "=" not in item:
            return None
        name, _, text = item.partition("=")
        name, text = name.strip(), text.strip()
        try:
            value = float(text)
        except ValueError:
            return None
        if not math.isfinite(value) or name in out or name not in valid:
            return None
        out[name] = value
    return out


ITEMS = st.lists(st.one_of(ODD, pair(PARAM_NAMES + CHANNELS).map(lambda p: p[1]), st.text(max_size=8)),
                 max_size=4)


@given(ITEMS)
def test_fix_parses_or_refuses_any_items(items):
    expected = expected_pairs(items, PARAM_NAMES)
    if expected is None:
        check_refused(parse_fix, items, "--fix")
    else:
        assert parse_fix(items) == expected


def test_fix_refuses_a_repeated_name():
    assert "C_d given twice" in check_refused(parse_fix, ["C_d=0.6", "C_d=0.7"], "--fix")


def test_fix_says_when_the_name_is_empty():
    message = check_refused(parse_fix, ["=1"], "--fix")
    assert "empty" in message or "'=1'" in message


# --- --sigma -----------------------------------------------------------------------------

@given(st.lists(pair(CHANNELS), max_size=4, unique_by=lambda p: p[0]))
def test_sigma_parses_positive_levels_and_refuses_others(pairs):
    items = [item for _, item, _ in pairs]
    if all(value > 0 for _, _, value in pairs):
        assert parse_sigma(items) == {name: value for name, _, value in pairs}
    else:
        assert "must be positive" in check_refused(parse_sigma, items, "--sigma")


@given(ITEMS)
def test_sigma_parses_or_refuses_any_items(items):
    expected = expected_pairs(items, CHANNELS)
    if expected is not None and any(v <= 0 for v in expected.values()):
        expected = None
    if expected is None:
        check_refused(parse_sigma, items, "--sigma")
    else:
        assert parse_sigma(items) == expected


# --- --free ------------------------------------------------------------------------------

@given(st.lists(st.tuples(st.sampled_from(PARAM_NAMES), SPACE, SPACE), min_size=1, max_size=6,
                unique_by=lambda p: p[0]))
def test_free_parses_comma_separated_names(names):
    text = ",".join(f"{left}{name}{right}" for name, left, right in names)
    assert parse_free(text) == tuple(name for name, _, _ in names)


def test_free_absent_is_none():
    assert parse_free(None) is None


@given(st.one_of(ODD, st.text(max_size=12),
                 st.lists(st.one_of(st.sampled_from(PARAM_NAMES), ODD), max_size=4).map(",".join)))
def test_free_parses_or_refuses_any_text(text):
    names = [n.strip() for n in text.split(",")]
    if all(n in PARAM_NAMES for n in names) and len(set(names)) == len(names):
        assert parse_free(text) == tuple(names)
    else:
        check_refused(parse_free, text, "--free")

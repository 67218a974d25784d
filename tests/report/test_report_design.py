"""The design report's sentence on the barrel's peak |E| (identification.report.design)."""

from identification.report.design import _peak_warning


def _doc(peak, limit=0.48, stops=0.5):
    return {"peak_abs_e_mm": peak, "end_stops_mm": stops, "limits": {"e_max_mm": limit}}


def test_a_design_into_the_stops_is_flagged_with_its_depth():
    text = _peak_warning(_doc(0.529))
    assert "reaches the end stops" in text and "29 um" in text


def test_a_design_past_the_limit_short_of_the_stops_says_so():
    assert "past the limit of 0.48 mm" in _peak_warning(_doc(0.49))


def test_a_design_within_the_limit_or_without_one_adds_nothing():
    assert _peak_warning(_doc(0.47)) == ""
    assert _peak_warning(_doc(0.47, limit=None)) == ""
    assert "end stops" in _peak_warning(_doc(0.51, limit=None))

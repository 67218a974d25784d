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


def test_a_limit_of_zero_is_no_limit():
    """`--e-max-mm 0` writes e_max_mm null; 0 passed through is no limit either."""
    assert _peak_warning(_doc(0.49, limit=0)) == ""
    assert _peak_warning(_doc(0.49, limit=None)) == ""


def test_a_depth_under_a_micrometre_is_not_printed_as_zero():
    text = _peak_warning(_doc(0.5003))
    assert "0.3 um into them" in text


def test_the_peak_over_the_shaft_angle_is_judged_too():
    """A design off the stops at angle 0 but in them at another angle says so in the report."""
    from identification.report.design import report_markdown

    names = ["b_e"]
    doc = {
        "free": names, "target": names, "channels": ["p_bar"], "with": [], "criterion": "E",
        "criterion_definition": "log lambda_max(C)",
        "limits": {"duration_s": 0.26, "speed_rpm": 3000.0, "x_max_mm": 0.45, "fc_max_N": 150.0,
                   "bandwidth_hz": 300.0, "e_max_mm": 0.48},
        "peak_abs_e_mm": 0.47, "end_stops_mm": 0.5, "fit_dt_s": 5e-6,
        "predicted_rel_stderr": {"b_e": 0.02}, "predicted_criterion": -7.8, "references": {},
        "predicted_rel_stderr_over_phase": {
            "n_angles": 8, "description": "",
            "b_e": {"min": 0.018, "median": 0.025, "max": 0.039},
            "peak_abs_e_mm": {"min": 0.37, "median": 0.45, "max": 0.53}},
    }
    text = report_markdown(doc, [])
    first = next(line for line in text.splitlines() if line.startswith("The barrel's largest |E|"))
    head, _, over = first.partition("Over the shaft angle")
    assert "end stops**" not in head and "past the limit" not in head
    assert "0.370 .. 0.530 mm" in over and "up to 30 um into the end stops** at some angles" in over
    # without the angles' peaks (a design.json of an earlier version) the sentence is the prior's alone
    del doc["predicted_rel_stderr_over_phase"]["peak_abs_e_mm"]
    assert "Over the shaft angle" not in report_markdown(doc, [])

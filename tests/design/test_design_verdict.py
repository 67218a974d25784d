"""Issue 39, fast tier: the limit on |E| as a constraint (`eccentricity.scale_to_limit`,
`check_limit`'s refinement between angles) and the hand-back bookkeeping (`verdict.choose`,
`verdict.gain`), on stand-in peak functions and made-up candidates (no simulation)."""

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from identification.design.eccentricity import LIMIT_ANGLES, LimitCheck, check_limit, scale_to_limit
from identification.design.verdict import Candidate, choose, gain

E_MAX = 0.48e-3


def _problem():
    return NS(e_max=E_MAX)


def _peak_fn(shape):
    """A stand-in for `make_eccentricity_function`: the peak |E| is 1.2 max|X| times a shape of
    the angle, near-proportional to X's level as the barrel's is."""
    def fn(x, fc, theta):
        return 1.2 * float(np.max(np.abs(np.asarray(x)))) * shape(float(theta))
    return fn


def test_a_test_past_the_limit_is_scaled_in_x_to_keep_it_at_every_judged_angle():
    x = 0.45e-3 * np.sin(np.linspace(0, 20, 500))
    fc = np.zeros_like(x)
    fn = _peak_fn(lambda th: 1.0 + 0.05 * math.cos(th - 1.0))
    held, check = scale_to_limit(_problem(), x, fc, fn)
    assert check.within and check.peak <= E_MAX - check.margin
    assert len(check.angles) >= LIMIT_ANGLES
    assert 0.8 < check.level < 1.0
    np.testing.assert_allclose(held, check.level * x)
    # the largest level that keeps it: within 1 % of the margin's edge, not far inside
    assert check.peak > 0.99 * (E_MAX - check.margin)


def test_a_test_within_the_limit_is_left_as_it_is():
    x = 0.2e-3 * np.ones(100)
    held, check = scale_to_limit(_problem(), x, x, _peak_fn(lambda th: 1.0))
    assert check.level == 1.0 and check.within and held is not None
    np.testing.assert_array_equal(held, x)


def test_the_check_refines_a_narrow_peak_between_the_grid_angles():
    """A spike of the peak |E| between two of the 32 angles (the barrel's overshoot sets in
    over a degree or two, measured): the refinement finds it, the plain grid would not."""
    h = 2 * math.pi / LIMIT_ANGLES
    spike_at = 5.5 * h

    def shape(th):
        return 1.0 + 0.1 * max(0.0, 1.0 - abs(th - spike_at) / (0.8 * h))

    x = 0.35e-3 * np.ones(10)
    fn = _peak_fn(shape)
    plain = check_limit(_problem(), x, x, fn, refine=0)
    refined = check_limit(_problem(), x, x, fn)
    assert plain.peak == pytest.approx(1.2 * 0.35e-3 * (1 + 0.1 * (1 - 0.5 / 0.8)))
    assert refined.peak == pytest.approx(1.2 * 0.35e-3 * 1.1)
    assert refined.worst_angle == pytest.approx(spike_at, abs=h / 16)


def _check(peak, level=1.0):
    return LimitCheck(np.zeros(1), np.array([peak]), E_MAX, 0.005 * E_MAX, level)


def _cand(label, kind, score, worst, peak=0.47e-3, level=1.0, family=None):
    return Candidate(label, kind, np.zeros(3), np.zeros(3), _check(peak, level), score, worst, family)


def test_the_best_admissible_candidate_is_handed_back_and_a_winning_reference_is_named():
    cands = [_cand("design", "design", -6.0, 0.046, level=0.93),
             _cand("chirp (f_end_hz=300, load_hz=25, x_level=0.9)", "reference", -6.2, 0.043, level=0.9,
                   family="chirp"),
             _cand("prbs (hold_ms=3.3, seed=0)", "reference", -9.0, 0.01, peak=0.49e-3, family="prbs")]
    chosen = choose(cands)
    # the PRBS scores best but passes the limit: not admissible
    assert chosen.label.startswith("chirp")
    g = gain(chosen, cands, 8)
    assert g["winner"] == chosen.label and g["winner_kind"] == "reference"
    assert g["sentence"].startswith("The chirp at 0.9 of full level is the best test found")
    assert g["ratio"] == pytest.approx(1.0)


def test_the_gain_in_words_reads_the_ratio_as_bench_time():
    cands = [_cand("design", "design", -7.8, 0.02),
             _cand("chirp (f_end_hz=300, load_hz=25, x_level=0.9)", "reference", -7.1, 0.028, level=0.9,
                   family="chirp"),
             _cand("multisine (tones=16)", "reference", -3.4, 0.18, family="multisine")]
    chosen = choose(cands)
    assert chosen.kind == "design"
    g = gain(chosen, cands, 8)
    assert g["ratio"] == pytest.approx(0.02 / 0.028) and g["duration_factor"] == pytest.approx((0.02 / 0.028) ** 2)
    assert g["best_reference"].startswith("chirp")
    assert g["sentence"].startswith("The design is the best test found")
    assert "the same precision as the chirp in 0.51x its duration" in g["sentence"]
    assert "1/sqrt(duration)" in g["sentence"]


def test_never_worse_the_design_loses_to_a_reference_on_the_same_score():
    """The bookkeeping compares like with like: a design worse on the mean score than a
    reference is not handed back, whatever its own history said."""
    cands = [_cand("design", "design", -4.006, 0.1),
             _cand("chirp (f_end_hz=300, load_hz=25)", "reference", -4.088, 0.09, family="chirp")]
    assert choose(cands).kind == "reference"
    # ties go to the design (listed first)
    tie = [_cand("design", "design", -4.0, 0.1), _cand("chirp", "reference", -4.0, 0.1, family="chirp")]
    assert choose(tie).kind == "design"

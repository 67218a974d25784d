"""The designed and reference signals respect the bench's limits and bandwidth (issue 16, item 3)."""

import numpy as np
import pytest

from identification.design import SAMPLE_RATE, DesignSignals, SignalLimits, reference_signals

LIMITS = SignalLimits(duration=0.1, x_max=0.45e-3, fc_max=150.0, bandwidth=300.0)


def high_band_fraction(v, f_cut):
    """Fraction of a signal's (mean-removed) energy above f_cut."""
    a = np.abs(np.fft.rfft(v - np.mean(v))) ** 2
    f = np.fft.rfftfreq(len(v), 1.0 / SAMPLE_RATE)
    return a[f > f_cut].sum() / a.sum()


@pytest.mark.parametrize("scale", [0.5, 1.5, 20.0])
def test_designed_signals_respect_limits_and_bandwidth(scale):
    # scale 20 saturates tanh into a near-square wave: the worst case for harmonics.
    sig = DesignSignals.build(LIMITS)
    rng = np.random.default_rng(1)
    for _ in range(3):
        x, fc = (np.asarray(a) for a in sig.signals(sig.random_coefficients(rng, scale)))
        assert x.shape == fc.shape == LIMITS.times().shape
        assert np.max(np.abs(x)) <= LIMITS.x_max * (1 + 1e-12)
        assert np.max(np.abs(fc)) <= LIMITS.fc_max * (1 + 1e-12)
        # "No content much above" the bandwidth: under 1 % of the energy above 2 B (the
        # low-pass passes 1/16 of the power there, and tanh's harmonics start at 3 B for
        # an odd-symmetric saturation).
        for v in (x, fc):
            assert high_band_fraction(v, 2 * LIMITS.bandwidth) < 0.01


def test_fourier_basis_stops_at_the_bandwidth():
    sig = DesignSignals.build(LIMITS)
    assert sig.basis.frequencies.max() <= LIMITS.bandwidth + 1e-9
    assert sig.basis.frequencies.max() > LIMITS.bandwidth - 1.0 / LIMITS.duration - 1e-9


def test_references_respect_limits_and_bandwidth():
    for family, refs in reference_signals(LIMITS).items():
        assert refs, family
        for r in refs:
            assert np.max(np.abs(r.x)) <= LIMITS.x_max * (1 + 1e-12), r.label
            assert np.max(np.abs(r.fc)) <= LIMITS.fc_max * (1 + 1e-12), r.label
            # A PRBS or a step is a square edge before the low-pass: allow 2 % there.
            assert high_band_fraction(r.x, 2 * LIMITS.bandwidth) < 0.02, r.label


def test_squashed_tones_respect_limits_and_bandwidth():
    """The screened tone starts (a near-square wave per signal at a basis harmonic, up to the
    bandwidth: tanh's third harmonic of a tone near B lies at 3 B) keep the limits and the band."""
    sig = DesignSignals.build(LIMITS)
    rng = np.random.default_rng(2)
    for _ in range(5):
        c = sig.tone_coefficients(rng, gain_range=(4.0, 4.0))
        n = sig.basis.size
        assert np.count_nonzero(c[:n]) <= 2 and np.count_nonzero(c[n:]) <= 2
        x, fc = (np.asarray(a) for a in sig.signals(c))
        assert np.max(np.abs(x)) <= LIMITS.x_max * (1 + 1e-12)
        assert np.max(np.abs(fc)) <= LIMITS.fc_max * (1 + 1e-12)
        for v in (x, fc):
            assert high_band_fraction(v, 2 * LIMITS.bandwidth) < 0.01

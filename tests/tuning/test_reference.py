"""Reference shapes of a move (`identification.tuning.reference`) and the jerk-limited bounds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from identification.tuning import front as F
from identification.tuning import reference as R

D = 0.01


def _derivatives(y, h):
    v = np.gradient(y, h)
    a = np.gradient(v, h)
    return v, a, np.gradient(a, h)


def test_scurve_meets_its_limits_and_ends_at_the_target():
    """In the classical order (T1 >= T2 + T3, T2 >= T3) the profile's peak speed,
    acceleration and jerk are its three limits (finite differences on a 10 us grid: the
    jerk's jumps smear over a few samples, so the jerk is the median where it is on)."""
    v_max, a_max, j_max = 0.05, 2.0, 200.0
    h = 1e-5
    t = np.arange(0, 0.4, h)
    y = np.asarray(R.reference_samples("scurve", jnp.array([v_max, a_max, j_max]), t, D))
    T = R.reference_duration("scurve", (v_max, a_max, j_max), D)
    assert T == pytest.approx(D / v_max + v_max / a_max + a_max / j_max)
    assert y[0] == 0.0 and y[-1] == pytest.approx(D, rel=1e-12)
    assert np.all(np.diff(y) >= -1e-15)
    v, a, j = _derivatives(y, h)
    assert np.max(v) == pytest.approx(v_max, rel=1e-4)
    assert np.max(a) == pytest.approx(a_max, rel=1e-3)
    on = np.abs(j) > 0.5 * j_max
    assert np.median(np.abs(j[on])) == pytest.approx(j_max, rel=1e-3)
    assert np.mean(on) * t[-1] == pytest.approx(4 * a_max / j_max, rel=2e-2)  # four jerk phases
    assert np.max(np.abs(j[t > T + 1e-4])) == 0.0


def test_scurve_in_any_order_is_a_smooth_move():
    """With v_max too high to be reached (T2 > T1) the profile is still a move from 0 to D
    with a continuous acceleration (C^2 positions)."""
    h = 1e-5
    t = np.arange(0, 0.6, h)
    y = np.asarray(R.reference_samples("scurve", jnp.array([0.5, 1.0, 50.0]), t, D))
    assert y[0] == 0.0 and y[-1] == pytest.approx(D, rel=1e-12)
    v, a, _ = _derivatives(y, h)
    assert np.max(np.abs(np.diff(a))) < 1e-2 * np.max(np.abs(a))


def test_minjerk_endpoints_and_peaks():
    Tm = 0.3
    h = 1e-5
    t = np.arange(0, 0.5, h)
    y = np.asarray(R.reference_samples("minjerk", jnp.array([Tm]), t, D))
    assert y[0] == 0.0 and y[-1] == D
    v, _, j = _derivatives(y, h)
    assert np.max(v) == pytest.approx(1.875 * D / Tm, rel=1e-4)
    assert np.max(np.abs(j[5:-5])) == pytest.approx(60 * D / Tm**3, rel=1e-2)


@pytest.mark.parametrize("kind, shape", [("minjerk", [0.25]), ("scurve", [0.055, 3.0, 400.0]),
                                         ("scurve", [0.3, 1.0, 60.0])])
def test_reference_gradient_matches_central_differences(kind, shape):
    """d/d(log shape) of a smooth score of the samples: jax.grad against central
    differences in float64 (step 1e-6 in log: truncation ~1e-12, round-off ~1e-10)."""
    t = jnp.linspace(0.0, 0.5, 2001)
    w = jnp.sin(40.0 * t)

    def score(theta):
        return jnp.sum(w * R.reference_samples(kind, R.shape_from_theta(kind, theta), t, D)) * 100.0

    th = jnp.asarray(R.shape_theta(kind, shape))
    g = np.asarray(jax.grad(score)(th))
    h = 1e-6
    for i in range(th.shape[0]):
        e = jnp.zeros_like(th).at[i].set(h)
        fd = (score(th + e) - score(th - e)) / (2 * h)
        assert g[i] == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_bounds_are_below_the_fastest_profiles():
    """The reach bound t_J is a lower bound: the S-curve at top speed with T2 = T3 (jerk J)
    reaches 98 % later; it tends to 0.98 D / v_top as J grows; the rest-to-rest minimum
    time is that S-curve's duration."""
    v_top = 0.06
    for J in (100.0, 200.0, 1100.0, 5000.0):
        a = np.sqrt(v_top * J)
        t = np.arange(0, 0.5, 1e-5)
        y = np.asarray(R.reference_samples("scurve", jnp.array([v_top, a, J]), t, D))
        t98 = t[np.argmax(y >= 0.98 * D)]
        assert F.reach_time_bound(D, v_top, J) <= t98
        assert R.jerk_limited_min_time(D, v_top, J) == pytest.approx(
            R.reference_duration("scurve", (v_top, a, J), D), rel=1e-12)
    assert F.reach_time_bound(D, v_top, 1e12) == pytest.approx(0.98 * D / v_top, rel=1e-4)
    # a move too short to reach v_top: the bisection solves the jerk pulse exactly
    assert F.reach_time_bound(1e-6, v_top, 200.0) == pytest.approx((6 * 0.98e-6 / 200.0) ** (1 / 3), rel=1e-9)


def test_jerk_limits_are_geometric():
    lim = F.jerk_limits(4, 100.0, 800.0)
    np.testing.assert_allclose(lim, [100.0, 200.0, 400.0, 800.0])
    with pytest.raises(ValueError):
        F.jerk_limits(0, 1.0, 2.0)

"""Input columns that are measurements: the encoder's shaft angle (issue 26, item 1),
the speed column's noise (item 3)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from identification.data.csv_files import DataError, load_dataset
from identification.data.experiments import make_experiment
from identification.data.measured_inputs import handled_speed, unwrap_shaft_angle
from ieha_jax import RPM, Params, PiecewiseLinearInputs, simulate


def _trace_text(t, x, speed, angle=None) -> str:
    head = "time_s,x_mm,fc_N,speed_rpm,p_bar" + (",shaft_angle_deg" if angle is not None else "")
    rows = [f"{a:.17g},{b:.17g},100,{c:.17g},4.0" + (f",{d:.17g}" if angle is not None else "")
            for a, b, c, d in zip(t, x, speed, angle if angle is not None else t)]
    return "\n".join([head, *rows]) + "\n"


def _write(tmp_path, text, name="enc.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_unwrap_follows_the_speed_across_wraps():
    t = np.linspace(0.0, 0.02, 201)                      # 10 kHz, 3000 rpm: 1.8 deg a sample
    omega = np.full_like(t, 3000 * RPM)
    true = 37.0 + omega * t / (np.pi / 180)              # degrees, unwrapped
    for wrapped in (np.mod(true, 360.0), np.mod(true + 180.0, 360.0) - 180.0, true):
        theta, bad = unwrap_shaft_angle(t, wrapped, omega)
        assert bad is None
        np.testing.assert_allclose(theta, np.deg2rad(true), rtol=0, atol=1e-12)


def test_unwrap_uses_the_speed_when_the_encoder_turns_more_than_half_a_turn_a_sample():
    t = np.linspace(0.0, 0.01, 11)                       # 1 kHz at 6000 rpm: 36 deg a sample ...
    omega = np.full_like(t, 6000 * RPM * 6)              # ... times 6: 216 deg, beyond np.unwrap's reach
    true = omega * t / (np.pi / 180)
    theta, bad = unwrap_shaft_angle(t, np.mod(true, 360.0), omega)
    assert bad is None
    np.testing.assert_allclose(theta, np.deg2rad(true), atol=1e-9)


def test_encoder_equal_to_the_speed_integral_changes_nothing(tmp_path):
    """An encoder that logs exactly the integral of a constant speed (theta linear in t)
    gives the simulation the same angle as without it: same predictions to round-off."""
    t = np.round(np.linspace(0.0, 0.01, 101), 12)
    x = np.where(t >= 0.002, 0.3, 0.0)
    speed = np.full_like(t, 3000.0)
    angle = np.mod(3000 * 6.0 * t, 360.0)               # 3000 rpm = 18000 deg/s
    plain = make_experiment(load_dataset(_write(tmp_path, _trace_text(t, x, speed), "plain.csv")))
    enc = make_experiment(load_dataset(_write(tmp_path, _trace_text(t, x, speed, angle))))
    assert enc.inputs.measured_angle and not plain.inputs.measured_angle
    a, b = plain.predict(Params())["p_bar"], enc.predict(Params())["p_bar"]
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-9, atol=1e-6 * float(np.ptp(a)))


def test_encoder_angle_is_the_column_not_the_speed_integral():
    """With a phase at the first sample and a speed that is not the angle's slope, the
    simulation's theta is the encoder's, linear between samples (MODEL.md section 5)."""
    t = np.linspace(0.0, 0.005, 51)
    theta = 1.1 + 3000 * RPM * t
    u = PiecewiseLinearInputs.open_loop(t, 0.0, 100.0, 2000 * RPM).with_measured_angle(theta)
    traj = simulate(u, Params())
    np.testing.assert_allclose(np.asarray(traj.inputs.theta), theta, atol=1e-12)
    seg = jax.tree_util.tree_map(lambda a: a[3], u.segments())
    mid = u.segment_at(seg, 0.5 * float(seg["h"]))
    assert float(mid.theta) == pytest.approx(0.5 * (theta[3] + theta[4]), abs=1e-12)


def test_an_encoder_that_disagrees_with_the_speed_is_refused_with_its_row(tmp_path):
    t = np.round(np.linspace(0.0, 0.001, 11), 12)
    angle = 18000.0 * t
    angle[6] += 120.0                                    # a glitch: 120 deg off the speed's step
    path = _write(tmp_path, _trace_text(t, np.zeros_like(t), np.full_like(t, 3000.0), angle))
    with pytest.raises(DataError) as info:
        load_dataset(path)
    assert info.value.column == "shaft_angle_deg" and info.value.row == 8   # header is line 1
    assert "unwrapped" in str(info.value)


def test_a_text_cell_in_the_encoder_column_is_refused(tmp_path):
    text = _trace_text([0.0, 0.001], [0.0, 0.0], [3000.0, 3000.0], [0.0, 18.0]).replace(",18\n", ",x\n")
    with pytest.raises(DataError) as info:
        load_dataset(_write(tmp_path, text))
    assert info.value.column == "shaft_angle_deg" and info.value.row == 3


# --- the speed column (issue 26, item 3) ---------------------------------------------------

def _speed(rng, ripple=0.005, noise_rpm=3.0, n=2001, rate=10_000.0):
    t = np.arange(n) / rate
    true = 3000.0 * (1 + ripple * np.sin(2 * np.pi * 50.0 * t + 0.3))   # once a revolution at 3000 rpm
    return t, true * RPM, (true + rng.normal(0.0, noise_rpm, n)) * RPM


def test_a_set_point_speed_is_used_as_is():
    t = np.arange(501) / 1e4
    w = np.full_like(t, 3000 * RPM)
    out, how = handled_speed(t, w)
    assert how.action == "as is" and np.array_equal(out, w)


def test_a_noisy_constant_speed_becomes_its_mean():
    for seed in range(5):
        t, true, logged = _speed(np.random.default_rng(seed), ripple=0.0)
        out, how = handled_speed(t, logged)
        assert how.action == "constant"
        assert how.noise_rpm == pytest.approx(3.0, rel=0.15)       # MAD of 2000 samples: ~3 % sd
        np.testing.assert_allclose(out, np.mean(logged))


def test_a_ripple_once_a_revolution_is_modelled_and_loses_almost_all_noise():
    """A ripple at the shaft's harmonics: the mean and the harmonics of the integrated
    angle. What is left of the error is the mean's (3 rpm / sqrt(2001) ~ 0.07 rpm: a fit's
    speed offset takes it up) and the harmonics' coefficients' (~0.1 rpm each), where
    smoothing keeps ~0.5 rpm below its cut-off."""
    for seed in range(5):
        t, true, logged = _speed(np.random.default_rng(seed))
        out, how = handled_speed(t, logged)
        assert how.action == "harmonic" and 1 in how.orders and max(how.orders) <= 3, how
        err = (out - true) / RPM
        assert np.std(err - np.mean(err)) < 0.25 and abs(np.mean(err)) < 4 * 3.0 / np.sqrt(t.size), err
        basis = np.stack([np.sin(2 * np.pi * 50 * t), np.cos(2 * np.pi * 50 * t), np.ones_like(t)], 1)
        amp = lambda w: np.hypot(*np.linalg.lstsq(basis, w / RPM, rcond=None)[0][:2])  # noqa: E731
        assert amp(out) == pytest.approx(amp(true), rel=0.02)
        assert "ripple at 1x" in how.sentence("a.csv")


def test_a_speed_that_changes_otherwise_is_smoothed_and_keeps_its_ripple():
    """A 1 % ramp over the file is no harmonic of the revolution: the model would leave it
    (not white), so the column is smoothed zero-phase instead, its ripple kept."""
    for seed in range(5):
        t, true, logged = _speed(np.random.default_rng(seed))
        ramp = 1.0 + 0.01 * t / t[-1]
        true, logged = true * ramp, logged * ramp
        out, how = handled_speed(t, logged)
        assert how.action == "smoothed" and 50.0 < how.cutoff_hz < 500.0
        err_raw, err = np.std((logged - true) / RPM), np.std((out - true) / RPM)
        assert err < err_raw / 3.0, (err, err_raw)                  # 3 rpm -> ~0.5 rpm measured
        # The ripple's amplitude survives (a flat passband): its least-squares fit within 2 %.
        basis = np.stack([np.sin(2 * np.pi * 50 * t), np.cos(2 * np.pi * 50 * t), np.ones_like(t), t], 1)
        amp = lambda w: np.hypot(*np.linalg.lstsq(basis, w / RPM, rcond=None)[0][:2])  # noqa: E731
        assert amp(out) == pytest.approx(amp(true), rel=0.02)


def test_a_speed_offset_shifts_omega_and_drifts_theta_unless_an_encoder_gives_it():
    from ieha_jax import PiecewiseLinearInputs

    t = np.linspace(0.0, 0.01, 11)
    u = PiecewiseLinearInputs.open_loop(t, 0.0, 100.0, 300.0)
    v = u.with_speed_offset(2.0)
    np.testing.assert_allclose(np.asarray(v.omega), 302.0)
    np.testing.assert_allclose(np.asarray(v.theta - u.theta), 2.0 * t, atol=1e-15)
    enc = u.with_measured_angle(np.asarray(u.theta) + 0.5)
    w = enc.with_speed_offset(2.0)
    np.testing.assert_allclose(np.asarray(w.theta), np.asarray(enc.theta))
    np.testing.assert_allclose(np.asarray(w.omega), 302.0)

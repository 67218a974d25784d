"""Input columns that are measurements (issue 26, items 1 and 3).

MODEL.md section 1 treats a trace's inputs as known signals. Two of them are, on a
bench, sensor readings:

* the shaft angle, where an encoder logs it (``shaft_angle_deg``; MODEL.md section 5:
  "theta(t) is that column (piecewise linear, unwrapped), not the integral of omega
  from 0"): `unwrap_shaft_angle` turns a wrapped or unwrapped column into theta [rad];
* the shaft speed ``speed_rpm``, whose noise and ripple feed the pump's flow and, through
  theta, the pistons' force (`speed_noise`, `smoothed_speed`).

Pure functions of numpy arrays; the readers (`csv_files`) turn a failure into a
`csv_files.DataError` with the file, row and column.
"""

from __future__ import annotations

import dataclasses

import numpy as np

DEGREE = np.pi / 180.0
"""SI value of one file unit of ``shaft_angle_deg`` [rad]."""

ENCODER_TOLERANCE_DEG = 90.0
"""Largest departure [deg] of one sample interval's encoder increment from the speed
column's (trapezoid) increment: beyond it the unwrapping is ambiguous (the encoder is
sampled too slowly for the speed, or one of the two columns is wrong)."""


def unwrap_shaft_angle(t: np.ndarray, degrees: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, int | None]:
    """theta [rad] from an encoder column [deg], unwrapped, and the index of the first
    sample where it cannot be (None where it can).

    Each increment is taken modulo 360 deg nearest to the increment that the speed
    column predicts (the trapezoid 0.5 (omega_k + omega_k+1) h): a column that wraps at
    360 (or at 180, or not at all) gives one theta, and a bench whose encoder turns more
    than half a revolution between samples is still unwrapped by its speed. An increment
    further than `ENCODER_TOLERANCE_DEG` from the predicted one is refused."""
    deg = np.asarray(degrees, dtype=float)
    predicted = 0.5 * (omega[1:] + omega[:-1]) * np.diff(t) / DEGREE
    raw = np.diff(deg)
    step = raw - 360.0 * np.round((raw - predicted) / 360.0)
    bad = np.flatnonzero(np.abs(step - predicted) > ENCODER_TOLERANCE_DEG)
    theta = (deg[0] + np.concatenate([[0.0], np.cumsum(step)])) * DEGREE
    return theta, (int(bad[0]) + 1 if bad.size else None)


# --- the speed column -------------------------------------------------------------------

SPEED_NOISE_FLOOR = 1e-6
"""A speed column whose noise (`speed_noise`) is below this fraction of its level is taken
as exact (a set point written to the file, as in data/): it is used as is."""

LINE_FACTOR = 30.0
"""A periodogram bin is signal where it exceeds the white-noise floor this many times: for
a noise-only bin (exponential, mean 1) the chance is exp(-30) ~ 1e-13, so over the
~1e3-1e4 bins of a trace no noise bin passes, and a ripple of 0.5 % at 3000 rpm under 3 rpm
of noise (its bin ~1e4 times the floor over 2000 samples) does."""


@dataclasses.dataclass(frozen=True)
class SpeedHandling:
    """What was done to a trace's speed column (issue 26, item 3), for the report."""

    action: str
    """"as is" (no noise: a set point), "constant" (constant within its noise: the file's
    mean), "harmonic" (its mean and ripple at the shaft's harmonics ``orders``) or
    "smoothed" (zero-phase, cut-off ``cutoff_hz``)."""
    noise_rpm: float
    """The column's white noise [rpm] (`speed_noise`)."""
    cutoff_hz: float = float("nan")
    removed_rpm: float = 0.0
    """RMS of what was taken out [rpm]."""
    orders: tuple[int, ...] = ()
    """The harmonics of the revolution kept ("harmonic")."""

    def sentence(self, name: str) -> str:
        if self.action == "as is":
            return ""
        what = {"constant": "taken as its mean (constant within its noise)",
                "harmonic": "modelled as its mean and a ripple at "
                            + ", ".join(f"{k}x" for k in self.orders) + " the shaft's revolution (least squares)",
                }.get(self.action, f"smoothed (zero-phase, cut-off {self.cutoff_hz:.4g} Hz, above its last spectral "
                                   "line)")
        return (f"{name}: the speed column carries {self.noise_rpm:.3g} rpm of measurement noise; it was {what}, "
                f"removing {self.removed_rpm:.3g} rpm RMS (issue 26: a noisy speed feeds the pump's flow)")


def speed_noise(omega: np.ndarray) -> float:
    """White noise of a sampled speed [its units], from the median absolute second
    difference (variance 6 sigma^2 for white noise; a smooth speed adds little)."""
    w = np.asarray(omega, dtype=float)
    if w.size < 4:
        return 0.0
    d2 = w[2:] - 2 * w[1:-1] + w[:-2]
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def handled_speed(t: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, SpeedHandling]:
    """The speed a simulation should use, and what was done (`SpeedHandling`).

    * no noise (below `SPEED_NOISE_FLOOR` of the level): as is, bit for bit;
    * no spectral line above the noise (the periodogram of the detrended column below
      `LINE_FACTOR` times the noise floor everywhere): constant within noise, the mean;
    * lines at the shaft's own harmonics only (a ripple once or k times a revolution):
      the mean and those harmonics of the integrated angle, by least squares
      (`_harmonic_speed`), where what that leaves is white noise of the column's level;
      the speed's error is then a few coefficients' (its mean's 3 rpm / sqrt(N)), which a
      fit's speed offset takes up (`initial_state.phase_coords`), not a random walk of
      theta;
    * else zero-phase smoothing: the detrended column (mirrored, so both ends join
      smoothly) loses every Fourier component above a cut-off 1.5 times the highest
      frequency whose bin stands `LINE_FACTOR` above the noise floor, with a raised-cosine
      edge up to 2 times it; the passband is flat, so a ripple keeps its amplitude and
      phase (a Butterworth corner near the ripple, measured, attenuates it and biases the
      fit: docs/real-bench-data.md)."""
    w = np.asarray(omega, dtype=float)
    sigma = speed_noise(w)
    level = float(np.max(np.abs(w))) if w.size else 0.0
    if sigma <= SPEED_NOISE_FLOOR * max(level, 1e-300):
        return w, SpeedHandling("as is", sigma / _RPM_RAD)
    n = w.size
    x = np.arange(n)
    trend = np.polyval(np.polyfit(x, w, 1), x)
    mirrored = np.concatenate([w - trend, (w - trend)[::-1]])
    spectrum = np.fft.rfft(mirrored)
    power = np.abs(spectrum) ** 2 / mirrored.size
    lines = np.flatnonzero(power[1:] > LINE_FACTOR * sigma ** 2) + 1
    h = float(np.median(np.diff(t)))
    freqs = np.fft.rfftfreq(mirrored.size, h)
    if lines.size == 0:
        mean = np.full_like(w, np.mean(w))
        return mean, SpeedHandling("constant", sigma / _RPM_RAD, removed_rpm=_rms(w - mean) / _RPM_RAD)
    harmonic = _harmonic_speed(t, w, freqs[lines], sigma)
    if harmonic is not None:
        model, orders = harmonic
        return model, SpeedHandling("harmonic", sigma / _RPM_RAD, removed_rpm=_rms(w - model) / _RPM_RAD,
                                    orders=orders)
    cutoff = 1.5 * freqs[lines[-1]]
    edge = np.clip((freqs - cutoff) / (0.5 * cutoff), 0.0, 1.0)
    gain = 0.5 * (1.0 + np.cos(np.pi * edge))
    smooth = np.fft.irfft(spectrum * gain, mirrored.size)[:n] + trend
    return smooth, SpeedHandling("smoothed", sigma / _RPM_RAD, float(cutoff), _rms(w - smooth) / _RPM_RAD)


_RPM_RAD = 2.0 * np.pi / 60.0

MAX_HARMONIC = 8
"""Highest harmonic of the revolution a speed model keeps."""
HARMONIC_RMS = 1.1
"""The harmonic model is kept where what it leaves has an RMS within this factor of the
column's noise (`speed_noise`) and no spectral line: white noise, nothing unmodelled."""


def _harmonic_speed(t, w, line_freqs, sigma) -> tuple[np.ndarray, tuple[int, ...]] | None:
    """The speed as its mean plus every harmonic of the revolution up to its highest line's,
    omega = a_0 + sum_k (a_k cos k theta + b_k sin k theta), theta the integral of the
    column (its noise drifts theta by ~1e-3 rad, nothing beside 2 pi); None where that line
    lies above `MAX_HARMONIC` or the model leaves more than white noise (a speed that
    changes otherwise: `handled_speed` then smooths)."""
    h = np.diff(t)
    f0 = float(np.mean(w)) / (2.0 * np.pi)
    if not f0 > 0 or line_freqs.size == 0:
        return None
    # Every harmonic up to the highest line's: a strong line leaks into the bins around it
    # (~6 bins above LINE_FACTOR for a 0.5 % ripple under 3 rpm), so the lines themselves do
    # not name the orders; the test of what the model leaves does.
    top = max(1, int(round(float(np.max(line_freqs)) / f0)))
    if top > MAX_HARMONIC:
        return None
    orders = list(range(1, top + 1))
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * h)])
    design = np.stack([np.ones_like(w)] + [f(k * theta) for k in orders for f in (np.cos, np.sin)], axis=1)
    model = design @ np.linalg.lstsq(design, w, rcond=None)[0]
    rest = w - model
    if _rms(rest) > HARMONIC_RMS * sigma:
        return None
    mirrored = np.concatenate([rest, rest[::-1]])
    if np.any(np.abs(np.fft.rfft(mirrored))[1:] ** 2 / mirrored.size > LINE_FACTOR * sigma ** 2):
        return None
    return model, tuple(orders)


def _rms(a) -> float:
    return float(np.sqrt(np.mean(np.square(a))))

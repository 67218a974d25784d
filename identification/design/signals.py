"""Bench input signals of an experiment design: the designed ones and the references (issue 16).

A designed signal (the spool command X(t) or the load force F_c(t)) is built in three
steps, each chosen so that the bench's limits hold by construction, not by a penalty:

1. a Fourier series s(t) = a_0 + sum_k a_k cos(2 pi f_k t) + b_k sin(2 pi f_k t) with
   f_k = k / T up to the valve drive's bandwidth B (unconstrained coefficients, the
   optimiser's variables);
2. the squashing map limit * tanh(s(t)): smooth, and never beyond +-limit;
3. a Gaussian low-pass (`smooth_band_limit`): a convolution with a non-negative kernel of
   unit sum is a convex combination of the squashed samples, so it keeps the limit, and
   it removes the harmonics that tanh adds to a saturated s(t) (gain 1/sqrt(2) at B,
   1/4 at 2 B, 0.04 at 3 B).

The references (`reference_signals`) are the classic excitations of the same duration
and limits, each with a small sweep of its settings: the seed's valve step followed by
a sine with a periodic load (MODEL.md section 5, `identification.data.synthetic`), a chirp,
a band-limited PRBS and a Schroeder multisine; they pass through the same low-pass.

Signals are sampled on the bench's 10 kHz grid (`SAMPLE_RATE`), SI units.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

SAMPLE_RATE = 10_000.0
"""Samples per second of design.csv (the bench's logging rate, as in data/)."""


@dataclasses.dataclass(frozen=True)
class SignalLimits:
    """What the bench allows: duration [s], shaft speed [rad/s], the limits on X [m] and
    F_c [N], and the valve drive's bandwidth [Hz]."""

    duration: float = 0.26
    omega: float = 3000.0 * 2.0 * math.pi / 60.0
    x_max: float = 0.45e-3
    fc_max: float = 150.0
    bandwidth: float = 300.0

    def times(self) -> np.ndarray:
        """The 10 kHz sample grid from 0 to the duration."""
        n = int(round(self.duration * SAMPLE_RATE))
        return np.arange(n + 1) / SAMPLE_RATE

    def as_dict(self) -> dict[str, float]:
        return {"duration_s": self.duration, "speed_rpm": self.omega * 60.0 / (2.0 * math.pi),
                "x_max_mm": self.x_max * 1e3, "fc_max_N": self.fc_max, "bandwidth_hz": self.bandwidth}


def smoothing_kernel(bandwidth: float, rate: float = SAMPLE_RATE) -> np.ndarray:
    """Gaussian kernel (unit sum) whose frequency response is 1/sqrt(2) at ``bandwidth``:
    exp(-(2 pi f s)^2 / 2) with s = sqrt(ln 2) / (2 pi B)."""
    s = math.sqrt(math.log(2.0)) / (2.0 * math.pi * bandwidth) * rate
    half = max(1, int(math.ceil(4.0 * s)))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / s) ** 2)
    return k / k.sum()


def smooth_band_limit(samples, kernel: np.ndarray):
    """The convolution of the samples with the kernel, renormalised at the ends (the kernel's
    weights inside the record sum to one there too): a convex combination of samples, so
    every limit the samples respect is kept (traceable)."""
    ones = np.ones(samples.shape[-1])
    norm = np.convolve(ones, kernel, mode="same")
    return jnp.convolve(samples, jnp.asarray(kernel), mode="same") / jnp.asarray(norm)


@dataclasses.dataclass(frozen=True)
class FourierBasis:
    """cos/sin columns at f_k = k / T, k = 1 .. K with K / T <= bandwidth, plus a constant."""

    matrix: np.ndarray
    """(n_samples, 2 K + 1): [1, cos(2 pi f_1 t), sin(2 pi f_1 t), ...]."""
    frequencies: np.ndarray

    @classmethod
    def for_limits(cls, limits: SignalLimits) -> "FourierBasis":
        t = limits.times()
        period = t[-1] - t[0]
        n_harm = max(1, int(math.floor(limits.bandwidth * period + 1e-9)))
        f = np.arange(1, n_harm + 1) / period
        cols = [np.ones_like(t)]
        for fk in f:
            cols += [np.cos(2 * math.pi * fk * t), np.sin(2 * math.pi * fk * t)]
        return cls(np.stack(cols, axis=1), f)

    @property
    def size(self) -> int:
        return self.matrix.shape[1]


@dataclasses.dataclass(frozen=True)
class DesignSignals:
    """Maps the optimiser's coefficients (X's, then F_c's) to the sampled X(t) [m] and F_c(t) [N]."""

    limits: SignalLimits
    basis: FourierBasis
    kernel: np.ndarray

    @classmethod
    def build(cls, limits: SignalLimits) -> "DesignSignals":
        return cls(limits, FourierBasis.for_limits(limits), smoothing_kernel(limits.bandwidth))

    @property
    def n_coefficients(self) -> int:
        return 2 * self.basis.size

    def signals(self, coefficients, offset=None):
        """(X, F_c) samples from the coefficients (traceable); ``offset``: (2, n_samples)
        added to s(t) of X and of F_c before the squashing map (`offset_of`; None: zero)."""
        n = self.basis.size
        B = jnp.asarray(self.basis.matrix)
        s_x = B @ coefficients[:n]
        s_f = B @ coefficients[n:]
        if offset is not None:
            s_x, s_f = s_x + offset[0], s_f + offset[1]
        x = smooth_band_limit(self.limits.x_max * jnp.tanh(s_x), self.kernel)
        fc = smooth_band_limit(self.limits.fc_max * jnp.tanh(s_f), self.kernel)
        return x, fc

    def offset_of(self, reference: "Reference", level: float = 0.99) -> np.ndarray:
        """The squashed-domain offset that makes zero coefficients reproduce ``level`` times
        the reference (its unit signals before the low-pass, so the low-pass is applied
        once): artanh(level * unit) for X, then for F_c. The descent's warm start: a
        band-limited perturbation of the reference inside tanh."""
        return np.stack([np.arctanh(level * np.clip(u, -1.0, 1.0)) for u in (reference.x_unit, reference.fc_unit)])

    def random_coefficients(self, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
        """Coefficients whose s(t) is band-limited noise of standard deviation ``scale``:
        tanh then spans most of the limit without saturating flat."""
        n = self.basis.size
        c = rng.standard_normal(2 * n) * scale / math.sqrt(n)
        c[0] = c[n] = 0.0
        return c

    def tone_coefficients(self, rng: np.random.Generator, gain_range: tuple[float, float] = (2.0, 6.0)) -> np.ndarray:
        """Coefficients of one squashed tone per signal: s(t) = g sin(2 pi f_k t + phase), a
        random harmonic f_k of the basis up to half the bandwidth for X and another for F_c,
        random phases, a gain g drawn from ``gain_range``: tanh makes a near-square wave of
        it whose switching times the descent can still move (the series' other coefficients
        start at zero). 300 draws of gains 1.5-4 and tones up to B: best -11.48, the best
        ten all with g > 2.8 and X's tone at 80-170 Hz.
        Measured at 260 ms (prior fitted on data/, E criterion): square-wave pairs near the
        shaft's second harmonic scored -12.4 against the best reference's -10.0, the
        criterion varying by 4 units with the phases (the barrel's cos(theta) forcing)."""
        n = self.basis.size
        n_harm = max(1, (n - 1) // 4)
        c = np.zeros(2 * n)
        for first in (0, n):
            k = int(rng.integers(1, n_harm + 1))
            g, phase = rng.uniform(*gain_range), rng.uniform(0.0, 2.0 * math.pi)
            c[first + 2 * k - 1], c[first + 2 * k] = g * math.sin(phase), g * math.cos(phase)
        return c


# --- reference excitations ------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Reference:
    """A reference excitation at one setting: its family, the setting and its samples."""

    family: str
    setting: dict
    x: np.ndarray
    fc: np.ndarray
    x_unit: np.ndarray
    """X / x_max before the low-pass (in [-1, 1])."""
    fc_unit: np.ndarray

    @property
    def label(self) -> str:
        return f"{self.family} (" + ", ".join(f"{k}={v:g}" for k, v in self.setting.items()) + ")"


REFERENCE_FAMILIES = ("step+sine", "chirp", "prbs", "multisine")


def _finish(limits: SignalLimits, family: str, setting: dict, x_unit, fc_unit) -> Reference:
    """Scale unit signals (|.| <= 1) to the limits and pass them through the low-pass."""
    k = smoothing_kernel(limits.bandwidth)
    x_unit, fc_unit = np.clip(x_unit, -1, 1), np.clip(fc_unit, -1, 1)
    x = np.asarray(smooth_band_limit(jnp.asarray(limits.x_max * x_unit), k))
    fc = np.asarray(smooth_band_limit(jnp.asarray(limits.fc_max * fc_unit), k))
    return Reference(family, setting, x, fc, x_unit, fc_unit)


def step_sine(limits: SignalLimits, sine_hz: float, load_ratio: float = 0.5) -> Reference:
    """The seed's pair in one test (data/valve_step.csv then data/sine_force.csv): X steps
    0 -> the limit at 5 ms against a constant load (a fraction of the limit), for a fifth of
    the test; then X is a sine of ``sine_hz`` and F_c a sine at half that frequency."""
    t = limits.times()
    t_switch = 0.2 * t[-1]
    step = np.where(t >= 0.005, 1.0, 0.0)
    ts = t - t_switch
    sine_x = np.sin(2 * math.pi * sine_hz * ts)
    sine_f = np.sin(math.pi * sine_hz * ts)
    x = np.where(t < t_switch, step, sine_x)
    fc = np.where(t < t_switch, load_ratio, sine_f)
    return _finish(limits, "step+sine", {"sine_hz": sine_hz}, x, fc)


def chirp(limits: SignalLimits, f_end_hz: float, load_hz: float, f_start_hz: float = 5.0) -> Reference:
    """X: a linear chirp from f_start to f_end at the limit; F_c: a sine at ``load_hz``
    (the issue's plain chirp with a periodic load)."""
    t = limits.times()
    T = t[-1]
    phase = 2 * math.pi * (f_start_hz * t + 0.5 * (f_end_hz - f_start_hz) * t ** 2 / T)
    return _finish(limits, "chirp", {"f_end_hz": f_end_hz, "load_hz": load_hz},
                   np.sin(phase), np.sin(2 * math.pi * load_hz * t))


def prbs(limits: SignalLimits, hold_s: float, seed: int = 0) -> Reference:
    """Pseudo-random binary X and F_c at +-limit, switching on a clock of ``hold_s``
    (independent sequences), low-passed like every signal."""
    t = limits.times()
    rng = np.random.default_rng(seed)
    n_hold = int(math.ceil(t[-1] / hold_s)) + 1
    bits_x = rng.choice([-1.0, 1.0], size=n_hold)
    bits_f = rng.choice([-1.0, 1.0], size=n_hold)
    idx = np.minimum((t / hold_s).astype(int), n_hold - 1)
    return _finish(limits, "prbs", {"hold_ms": hold_s * 1e3, "seed": seed}, bits_x[idx], bits_f[idx])


def multisine(limits: SignalLimits, n_tones: int, f_min_hz: float = 5.0) -> Reference:
    """Schroeder-phased multisines of ``n_tones`` log-spaced tones from f_min to the bandwidth
    (low crest factor), scaled to the limit; F_c's tones are interleaved with X's."""
    t = limits.times()
    f = np.geomspace(f_min_hz, limits.bandwidth, 2 * n_tones)

    def tones(freqs):
        k = np.arange(1, len(freqs) + 1)
        phases = -math.pi * k * (k - 1) / len(freqs)
        s = np.sum(np.sin(2 * math.pi * np.outer(t, freqs) + phases), axis=1)
        return s / np.max(np.abs(s))

    return _finish(limits, "multisine", {"tones": n_tones}, tones(f[0::2]), tones(f[1::2]))


def with_x_level(limits: SignalLimits, reference: Reference, level: float) -> Reference:
    """The reference with its X scaled to ``level`` of the limit (its setting gains
    ``x_level``): a standard excitation at a smaller amplitude, which keeps the barrel off
    its end stops where the full one does not (the barrel overshoots X by ~25 %)."""
    if level == 1.0:
        return reference
    return _finish(limits, reference.family, {**reference.setting, "x_level": level}, level * reference.x_unit,
                   reference.fc_unit)


def reference_signals(limits: SignalLimits, x_levels=(1.0,)) -> dict[str, list[Reference]]:
    """Every family's sweep of settings ({family: [Reference, ...]}), each at the X levels
    ``x_levels`` (`with_x_level`)."""
    b = limits.bandwidth
    families = {
        "step+sine": [step_sine(limits, f) for f in (10.0, 20.0, 40.0)],
        "chirp": [chirp(limits, fe, fl) for fe in (0.5 * b, b) for fl in (10.0, 25.0)],
        "prbs": [prbs(limits, h, seed) for h in (1.0 / b, 3.0 / b) for seed in (0, 1)],
        "multisine": [multisine(limits, n) for n in (8, 16, 32)],
    }
    return {fam: [with_x_level(limits, r, lv) for r in refs for lv in x_levels] for fam, refs in families.items()}

"""SYNTHETIC held-out traces for validations (issue 37): a loaded step and a two-tone
trace, each starting at rest at a shaft angle drawn at random, logging y_mm, p_bar and
e_mm with data/'s noise levels. What ``ieha validate``'s tests and
experiments/validation_study.py predict from a fit of other files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ieha_jax import Params

from .synthetic import GENERATION_DT, NOISE, _simulated_trace, add_noise, sample_times, write_csv

RATE = 10_000.0


def loaded_step_signal(t):
    """(x_mm, fc_N, speed_rpm): X steps 0 -> 0.2 mm at 10 ms against a 200 N load, 3000 rpm."""
    return np.where(t >= 0.01, 0.2, 0.0), 200.0, 3000.0


def two_tone_signal(t):
    """(x_mm, fc_N, speed_rpm): X = 0.3 sin(2 pi 15 Hz t) + 0.15 sin(2 pi 55 Hz t), a 7 Hz
    load of 50 N, 3000 rpm."""
    x = 0.3 * np.sin(2 * math.pi * 15.0 * t) + 0.15 * np.sin(2 * math.pi * 55.0 * t)
    return x, 50.0 * np.sin(2 * math.pi * 7.0 * t), 3000.0


def held_out_clean(truth: Params, seed: int) -> dict[str, dict[str, np.ndarray]]:
    """The noise-free traces (file name -> columns), at shaft angles drawn from ``seed``."""
    rng = np.random.default_rng([seed, 37])
    out = {}
    for name, signal, duration in (("loaded_step.csv", loaded_step_signal, 0.06),
                                   ("two_tone.csv", two_tone_signal, 0.2)):
        t = sample_times(duration, RATE)
        out[name] = _simulated_trace(t, *signal(t), truth, dt=GENERATION_DT,
                                     theta0=float(rng.uniform(0.0, 2.0 * math.pi)))[0]
    return out


def held_out_set(truth: Params, seed: int, *, clean: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
    """`held_out_clean` with white noise at data/'s levels (``default_rng([seed, 3700])``);
    ``clean``: the noise-free columns of these angles computed before."""
    rng = np.random.default_rng([seed, 3700])
    clean = held_out_clean(truth, seed) if clean is None else clean
    return {name: add_noise(cols, NOISE, rng) for name, cols in clean.items()}


def write_held_out(out, truth: Params, seed: int, *, overwrite: bool = False) -> list[Path]:
    """Write `held_out_set` into ``out``; refuses to overwrite unless asked."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [write_csv(out / name, cols, overwrite=overwrite) for name, cols in held_out_set(truth, seed).items()]

"""Synthetic file sets whose truth has mechanism variants (MODEL.md section 6; issue 36).

A real actuator is never exactly MODEL.md section 3. These sets are made from a truth
that may carry `stribeck`, `turbulent_leak` and `fill_exponent`, with the experiments
that show each one:

* two steady curves, a flow-speed curve (14 speeds, 10 bar) and a dense flow-pressure
  curve (21 pressures, 0-80 bar): the leakage's shape in pressure (`turbulent_leak`) and
  the fill's in speed (`fill_exponent`);
* data/'s valve step and sine-force trace;
* a slow sweep: the valve moved by a 2 Hz sine of 0.1 mm, so that the payload's velocity
  passes slowly through zero every quarter second, through the Stribeck range (a few
  mm/s), where breakaway friction shows on the pressure.

`variant_set(truth, seed)` gives the noisy columns of every file; `write_variant_set`
writes them as CSV files with a README. They serve the tests, the false-alarm study
(`experiments/variant_study.py`) and docs/model-structure.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ieha_jax import Params

from .synthetic import (NOISE, TRUE_VALUES, add_noise, sample_times, sine_force_columns, steady_columns,
                        trace_columns, valve_step_columns, write_csv)
from .params_io import write_text_atomic

VARIANT_TRUTH = {"F_S": 2.2 * TRUE_VALUES["F_C"], "v_s": 6e-3, "K_t": 1.5e-10, "n_fill": 2.0}
"""The section 6 values of the variant truth: breakaway friction 2.2 F_C with a 6 mm/s
Stribeck velocity, and turbulent leakage of 1.5e-10 m^3/(s Pa^0.5) (at 80 bar it leaks
0.026 L/min, about 60 % of the total beside data/'s laminar 8e-14)."""

SWEEP_S, SWEEP_RATE = 0.5, 2_000.0
"""The slow sweep's duration [s] and sample rate [Hz]."""


def variant_truth(mechanisms=("stribeck", "turbulent_leak")) -> Params:
    """data/'s true values with these variants active at `VARIANT_TRUTH`'s values."""
    return Params(mechanisms=tuple(mechanisms)).replace(**TRUE_VALUES, **VARIANT_TRUTH)


def slow_sweep_signal(t):
    """(x_mm, fc_N, speed_rpm) of the slow sweep: X = 0.1 mm sin(2 pi 2 Hz t), no load,
    3000 rpm; the payload's velocity crosses zero every 0.25 s."""
    return 0.1 * np.sin(2 * math.pi * 2.0 * t), 0.0, 3000.0


def noise_free_columns(truth: Params) -> dict[str, dict[str, np.ndarray]]:
    """The set's noise-free columns, file name -> columns."""
    speeds = np.array([300, 500, 750, 1000, 1250, 1500, 1750, 2000, 2500, 3000, 3500, 4000, 4500, 5000], float)
    t = sample_times(SWEEP_S, SWEEP_RATE)
    return {
        "flow_vs_speed.csv": steady_columns(speeds, 10.0, 0.25, truth),
        "flow_vs_pressure.csv": steady_columns(3000.0, np.linspace(0.0, 80.0, 21), 0.13, truth),
        "valve_step.csv": valve_step_columns(truth),
        "sine_force.csv": sine_force_columns(truth),
        "slow_sweep.csv": trace_columns(t, *slow_sweep_signal(t), truth),
    }


def variant_set(truth: Params, seed: int, *, clean: dict | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The set's files with white noise at data/'s levels (`synthetic.NOISE`), drawn from
    ``default_rng([seed, 36])``; ``clean``: `noise_free_columns(truth)` computed before
    (a noise study draws many sets of one truth)."""
    rng = np.random.default_rng([seed, 36])
    clean = noise_free_columns(truth) if clean is None else clean
    return {name: add_noise(cols, NOISE, rng) for name, cols in clean.items()}


def write_variant_set(out, truth: Params, seed: int, *, overwrite: bool = False) -> list[Path]:
    """Write `variant_set` into ``out`` (with a README naming the truth); refuses to
    overwrite an existing file unless asked."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [write_csv(out / name, cols, overwrite=overwrite) for name, cols in variant_set(truth, seed).items()]
    values = ", ".join(f"{n} = {float(getattr(truth, n)):.4g}" for n in truth.active_names
                       if n in (*TRUE_VALUES, *VARIANT_TRUTH))
    readme = out / "README.md"
    if readme.exists() and not overwrite:
        raise FileExistsError(f"{readme} exists; pass overwrite=True to replace it")
    write_text_atomic(readme, "\n".join([
        "# SYNTHETIC files with mechanism variants (identification.data.variant_sets)", "",
        f"Truth: MODEL.md section 3 with the variants {', '.join(truth.mechanisms) or 'none'} of section 6; "
        f"{values} (SI). Seed {seed}; noise at data/'s levels.", ""]) + "\n")
    return paths

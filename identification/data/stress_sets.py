"""The stress sets of issue 24: bench files of other truths, sampling rates, late starts,
unknown shaft phases and a closed loop, each made by `synthetic.realistic_datasets` with
data/realistic's sensor offsets and pressure spikes.

A user remedies such files with ``ieha fit ... --offsets p_bar,e_mm --loss huber
--initial-state fit``; every set must then recover every loss parameter within
`Z_LIMIT` standard errors of its truth. `experiments/stress_suite.py` fits them all
(the table: docs/multiple-shooting.md), the slow tests two of them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from ieha_jax import Params

from .synthetic import TRUE_VALUES, realistic_datasets, write_csv

Z_LIMIT = 3.5
"""Issue 24's criterion: |estimate - truth| / standard error at most this."""

TRUTHS = {
    "T0": dict(TRUE_VALUES),
    "T1": {"C_d": 0.70, "K_leak": 1.2e-13, "omega_c": 30.0, "F_C": 8.0, "b_v": 500.0, "b_e": 1.2},
    "T2": {"C_d": 0.62, "K_leak": 6e-14, "omega_c": 60.0, "F_C": 15.0, "b_v": 800.0, "b_e": 0.5},
    "T3": {"C_d": 0.68, "K_leak": 1.0e-13, "omega_c": 38.0, "F_C": 10.0, "b_v": 720.0, "b_e": 1.0},
}
"""True values of the loss parameters (SI): data/'s (T0) and three others."""

SINE, STEP, LOOP = "sine_force.csv", "valve_step.csv", "position_step.csv"


def set_files(where: Path, make: Callable[[], dict[str, dict]], comment: str) -> list[Path]:
    """A set's CSV files in ``where``: read if there, else ``make()``'s {file name: columns}
    written with ``comment`` (never overwritten); sorted by name either way, the order of
    ``ieha fit DIR/*.csv``, so that a rerun fits what the first run fitted. (The order of
    the experiments reaches the fit, the cause not isolated: stress set S6 in make()'s
    order ended at its iteration cap, 2.03 standard errors off at worst; sorted it
    converged, 2.02 off.)"""
    where = Path(where)
    where.mkdir(parents=True, exist_ok=True)
    existing = sorted(where.glob("*.csv"))
    if existing:
        return existing
    return sorted(write_csv(where / name, cols, comment=comment) for name, cols in make().items())


def z_scores(truth: dict[str, float], uncertainty) -> dict[str, float]:
    """(estimate - truth) / standard error of each loss parameter of ``truth`` (SI), from
    a fit's `Uncertainty`."""
    return {n: (float(v) - truth[n]) / float(e)
            for n, v, e in zip(uncertainty.names, uncertainty.values, uncertainty.stderr) if n in truth}


@dataclasses.dataclass(frozen=True)
class StressSet:
    """One set: `realistic_datasets`' options (file name -> value) and its truth."""

    name: str
    what: str
    truth: str
    """A key of `TRUTHS`."""
    seed: int
    rates: dict = dataclasses.field(default_factory=dict)
    """Sampling rate per trace file [Hz] (default 10 kHz)."""
    late: dict = dataclasses.field(default_factory=dict)
    """How long after its test began a trace's recording starts [s]."""
    phases: dict = dataclasses.field(default_factory=dict)
    """The shaft angle at a test's start [rad]."""
    closed_loop: bool = False
    """Add the closed-loop position step (`synthetic.CLOSED_LOOP_SIGNALS`)."""

    @property
    def params(self) -> Params:
        return Params().replace(**TRUTHS[self.truth])

    def z_scores(self, uncertainty) -> dict[str, float]:
        """`z_scores` of this set's truth."""
        return z_scores(TRUTHS[self.truth], uncertainty)

    def write(self, where: Path) -> list[Path]:
        """The set's CSV files in ``where`` (`set_files`)."""
        comment = (f"SYNTHETIC stress set {self.name} (issue 24): {self.what}; truth {self.truth} "
                   f"{TRUTHS[self.truth]}; seed {self.seed}")
        return set_files(where, lambda: realistic_datasets(
            self.seed, params=self.params, late_start_s=self.late, rates=self.rates or None,
            phases=self.phases or None, closed_loop=self.closed_loop).columns, comment)


SETS = (
    StressSet("S1", "sine 5 kHz, 40 ms late", "T1", 11, rates={SINE: 5e3}, late={SINE: 0.04}),
    StressSet("S2", "sine and step 20 kHz, 30 and 15 ms late", "T2", 12, rates={SINE: 2e4, STEP: 2e4},
              late={SINE: 0.03, STEP: 0.015}),
    StressSet("S3", "sine and step 2 kHz, sine 20 ms late", "T0", 13, rates={SINE: 2e3, STEP: 2e3},
              late={SINE: 0.02}),
    StressSet("S4", "two late traces: sine 5 ms, step 10 ms", "T3", 14, late={SINE: 0.005, STEP: 0.01}),
    StressSet("S5", "sine 60 ms late", "T0", 15, late={SINE: 0.06}),
    StressSet("S6", "unknown phases, on time: sine 1.1 rad, step 4.0 rad", "T1", 16,
              phases={SINE: 1.1, STEP: 4.0}),
    StressSet("S7", "late and phased: sine 25 ms late from 2.5 rad, step 10 ms late from 5.5 rad", "T2", 17,
              late={SINE: 0.025, STEP: 0.01}, phases={SINE: 2.5, STEP: 5.5}),
    StressSet("S8", "closed loop added, 20 ms late", "T0", 18, late={LOOP: 0.02}, closed_loop=True),
    StressSet("S9", "closed loop at 5 kHz, 10 ms late from 3.0 rad; sine 15 ms late", "T3", 19,
              rates={LOOP: 5e3}, late={LOOP: 0.01, SINE: 0.015}, phases={LOOP: 3.0}, closed_loop=True),
    StressSet("S10", "sine 15 kHz, 35 ms late from 0.7 rad; step 5 kHz", "T1", 20,
              rates={SINE: 1.5e4, STEP: 5e3}, late={SINE: 0.035}, phases={SINE: 0.7}),
    StressSet("S11", "sine and step 20 kHz, 30 and 15 ms late (S2 at data/'s truth)", "T0", 21,
              rates={SINE: 2e4, STEP: 2e4}, late={SINE: 0.03, STEP: 0.015}),
    StressSet("S12", "sine 10 kHz, 40 ms late (issue 35's held-out set)", "T1", 50, late={SINE: 0.04}),
    StressSet("S13", "sine 10 kHz, 40 ms late (issue 35's held-out set)", "T2", 51, late={SINE: 0.04}),
    StressSet("S14", "sine 10 kHz, 40 ms late (issue 35's held-out set)", "T0", 52, late={SINE: 0.04}),
)
"""Rates 2-20 kHz, 5-60 ms late, unknown phases, two late traces, a closed loop, four truths;
S12-S14 the design of issue 35's realistic held-out set (its remedied fit within 60 s and 3x
its plain fit: docs/real-bench-data.md)."""

BY_NAME = {s.name: s for s in SETS}

"""The phase-robustness sets of issue 35: clean bench files whose traces start at shaft
angles over the whole circle (0 included), with and without e_mm, steps and sines,
2-20 kHz, under several truths.

Each set is fitted with a plain ``ieha fit FILES`` (the shaft angle at each trace's
first sample fitted, the default). It passes when every loss parameter lands within
`Z_LIMIT` standard errors of its truth and each trace's angle within
max(`ANGLE_TOL`, `Z_LIMIT` standard errors) of its own, as a distance around the circle.
`experiments/phase_suite.py` fits them all (its table: docs/real-bench-data.md), the
slow tier a few (tests/fit/test_phase_sets.py).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ieha_jax import Params

from .stress_sets import SINE, STEP, TRUTHS as STRESS_TRUTHS, Z_LIMIT, set_files, z_scores
from .synthetic import realistic_datasets

ANGLE_TOL = 0.05
"""An angle is recovered within max(this [rad], `Z_LIMIT` standard errors)."""

TRUTHS = {
    **STRESS_TRUTHS,
    "T4": {"C_d": 0.64, "K_leak": 1.0e-13, "omega_c": 40.0, "F_C": 15.0, "b_v": 1500.0, "b_e": 1.0},
    "T5": {"C_d": 0.74, "K_leak": 2.5e-13, "omega_c": 80.0, "F_C": 25.0, "b_v": 2500.0, "b_e": 3.0},
    "T6": {"C_d": 0.55, "K_leak": 2.0e-14, "omega_c": 15.0, "F_C": 3.0, "b_v": 300.0, "b_e": 0.2},
}
"""The stress sets' truths, one with a heavy viscous load (F_C 15 N, b_v 1500 N s/m), and
two far from MODEL.md's defaults on either side (the start of every fit)."""

STEP_S = 0.06
"""The valve step's duration [s]: 60 ms, as the issue's clean set."""


def circle_distance(a: float, b: float) -> float:
    """|a - b| as a distance around the circle [rad], in [0, pi]."""
    d = math.remainder(float(a) - float(b), 2.0 * math.pi)
    return abs(d)


@dataclasses.dataclass(frozen=True)
class PhaseSet:
    """One clean set: the two steady curves of data/ and a step and a sine trace, each
    starting at rest at its own shaft angle; no offsets, spikes or late starts."""

    name: str
    truth: str
    """A key of `TRUTHS`."""
    seed: int
    phases: dict = dataclasses.field(default_factory=dict)
    """The shaft angle at each trace's first sample [rad] (default 0)."""
    rates: dict = dataclasses.field(default_factory=dict)
    """Sampling rate per trace file [Hz] (default 10 kHz)."""
    without_e: tuple = ()
    """Trace files that log no e_mm."""

    @property
    def params(self) -> Params:
        return Params().replace(**TRUTHS[self.truth])

    @property
    def what(self) -> str:
        parts = []
        for f, label in ((STEP, "step"), (SINE, "sine")):
            rate = self.rates.get(f, 1e4) / 1e3
            parts.append(f"{label} {self.phases.get(f, 0.0):.2f} rad, {rate:g} kHz"
                         + (", no e_mm" if f in self.without_e else ""))
        return "; ".join(parts)

    def z_scores(self, uncertainty) -> dict[str, float]:
        """`stress_sets.z_scores` of this set's truth."""
        return z_scores(TRUTHS[self.truth], uncertainty)

    def angle_errors(self, result) -> dict[str, tuple[float, float]]:
        """{trace file: (distance around the circle from its true angle [rad], the
        allowed distance max(ANGLE_TOL, Z_LIMIT * stderr))} of a `FitResult`'s fitted
        shaft angles."""
        out = {}
        for est in result.initial_states:
            if est.name != "initial_theta":
                continue
            file = Path(result.problem.experiments[est.experiment].name).name
            se = est.stderr if math.isfinite(est.stderr) else math.inf
            out[file] = (circle_distance(est.value, self.phases.get(file, 0.0)), max(ANGLE_TOL, Z_LIMIT * se))
        return out

    def write(self, where: Path) -> list[Path]:
        """The set's CSV files in ``where`` (`stress_sets.set_files`)."""
        comment = (f"SYNTHETIC phase set {self.name} (issue 35): {self.what}; truth {self.truth} "
                   f"{TRUTHS[self.truth]}; seed {self.seed}")
        return set_files(where, self._columns, comment)

    def _columns(self) -> dict[str, dict]:
        data = realistic_datasets(self.seed, params=self.params, offsets={}, spikes={}, late_start_s={},
                                  durations={STEP: STEP_S}, rates=self.rates or None, phases=self.phases or None)
        return {name: {c: v for c, v in cols.items() if not (c == "e_mm" and name in self.without_e)}
                for name, cols in data.columns.items()}


SETS = (
    PhaseSet("P1", "T4", 31, without_e=(STEP,)),
    PhaseSet("P2", "T4", 32, phases={STEP: 2.0, SINE: 5.5}, without_e=(STEP,)),
    PhaseSet("P3", "T0", 33, without_e=(STEP,)),
    PhaseSet("P4", "T2", 34, phases={STEP: 3.0, SINE: 0.5}, without_e=(STEP,)),
    PhaseSet("P5", "T1", 35, phases={STEP: 0.79, SINE: 1.57}),
    PhaseSet("P6", "T3", 36, phases={STEP: 4.71, SINE: 3.93}, rates={STEP: 2e4, SINE: 2e4}),
    PhaseSet("P7", "T4", 37, phases={STEP: 5.9, SINE: 2.36}, rates={STEP: 2e3, SINE: 5e3}, without_e=(STEP,)),
    PhaseSet("P8", "T1", 38, phases={STEP: 1.2, SINE: 0.0}, rates={SINE: 2e3}, without_e=(STEP,)),
    PhaseSet("P9", "T0", 39, phases={STEP: 0.0, SINE: 3.14}, rates={STEP: 5e3}),
    PhaseSet("P10", "T2", 40, phases={STEP: 6.2, SINE: 4.4}, rates={STEP: 1e4, SINE: 1.5e4}, without_e=(STEP,)),
    PhaseSet("P11", "T3", 41, phases={STEP: 2.6, SINE: 6.0}, without_e=(STEP, SINE)),
    PhaseSet("P12", "T4", 42, phases={STEP: 0.0, SINE: 0.0}, rates={STEP: 2e4}),
    PhaseSet("P13", "T5", 43, without_e=(STEP,)),
    PhaseSet("P14", "T6", 44, without_e=(STEP,)),
    PhaseSet("P15", "T5", 45, phases={STEP: 1.0, SINE: 4.0}, without_e=(STEP,)),
    PhaseSet("P16", "T6", 46, phases={STEP: 5.0, SINE: 2.0}, rates={STEP: 5e3, SINE: 2e4}),
)
"""Truths T0-T6; angles over the circle (0 in seven sets); ten steps without e_mm, one
set without e_mm at all; rates 2-20 kHz."""

BY_NAME = {s.name: s for s in SETS}

"""The closed-loop experiment the gains are tuned on: a position step, and a force step.

The seed adjusts its gains "after several trials" (k_p = 0.01, k_i = 0.3, read in SI
units: X = k_p e + k_i z with e in m and z in m s, MODEL.md section 4 and issue 5;
`SEED_GAINS`). Here the gains minimise a cost (`identification.tuning.cost`) of the
simulated closed-loop response to a position step, optionally followed by a step of
the external force F_c (the seed's Figs. 7 and 8 are closed-loop runs with an external
force): `StepScenario` is that experiment (step size, duration, force step, time grid,
dt).

Sample interval (measured)
--------------------------
The cost is integrated over a record of every second implicit step (``sample_dt =
2e-4`` s, 10,001 samples for 2 s; `simulate`'s ``record_every`` is not needed). A 1 ms
record (10 steps a sample) was tried first: the payload's ringing at the hydraulic
resonance (~130 Hz) sampled at 1 kHz makes the trapezoid sum of jerk^2 depend on the
sampling phase, i.e. ripples of ~1e-3 relative in J along the gains, local minima in
which L-BFGS stopped 3 % above Nelder-Mead on the load-step study. At 0.1, 0.2 and
0.5 ms the same scan of k_p is smooth (monotone slopes); 0.2 ms keeps a margin.

Time step (measured: default scenario, 0.2 ms samples, SDIRK2; `DT_STUDY`)
-------------------------------------------------------------------------
SDIRK2 is L-stable, so a coarse step stays stable; tuning runs at dt = 1e-4 s (20,000
implicit steps). Against dt = 1e-5 s (200,000 steps):

* seed's gains: J = 138.7074 against 138.7177 (-7e-5 relative); rise time 0.176541
  against 0.176529 s, overshoot 75.617 against 75.620 %, peak |jerk| 4486.1 against
  4486.1 m/s^3.
* tuned gains (0.5415, 1.3e-6): J = 0.55926 against 0.52678 (+6 %), nearly all from the
  jerk term (the barrel's impact on its end stop, a 1e4 rad/s event, is smoothed by
  the coarse step); rise time 0.132491 s at both, settling time 0.174014 against
  0.174049 s (-2e-4), peak |jerk| 27,290 against 27,633 m/s^3 (-1.2 %). The offset is
  almost uniform in the gains: dJ/dlog k_p at the dt = 1e-4 optimum is -5.8e-4 at
  dt = 1e-5 (-1.8e-4 at 1e-4) for a curvature of ~0.045, i.e. the optimal k_p moves by
  about 1 %.
* with a 1 ms record, at dt = 5e-4 s the tuned loop was no longer resolved (the
  simulation rang up to J ~ 1e17): the CLI refuses dt above 2e-4 s.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params, PiecewiseLinearInputs


SEED_GAINS = (0.01, 0.3)
"""The seed's gains (k_p [m/m], k_i [1/s]), section 3.3, read in SI units (issue 5)."""

DT_STUDY: dict[str, Any] = {
    "scenario": "nominal model, 10 mm step, no force, X_max = 1 mm, 2 s, 0.2 ms samples, default weights",
    "seed (0.01, 0.3)": {
        "objective": {1e-5: 138.7177, 2e-5: 138.71597, 5e-5: 138.71126, 1e-4: 138.70741},
        "rise_time_s": {1e-5: 0.176529, 2e-5: 0.176531, 5e-5: 0.176536, 1e-4: 0.176541},
        "overshoot_pct": {1e-5: 75.620, 2e-5: 75.619, 5e-5: 75.618, 1e-4: 75.617},
        "peak_jerk_m_s3": {1e-5: 4486.1, 2e-5: 4486.0, 5e-5: 4486.3, 1e-4: 4486.1},
    },
    "tuned (0.54147, 1.3e-6)": {
        "objective": {1e-5: 0.52677603, 2e-5: 0.53226174, 5e-5: 0.55145436, 1e-4: 0.55926315},
        "dJ_dlog_kp": {1e-5: -5.813e-4, 2e-5: -2.096e-4, 5e-5: -6.754e-5, 1e-4: -1.818e-4},
        "rise_time_s": {1e-5: 0.132491, 1e-4: 0.132491},
        "settling_time_s": {1e-5: 0.174049, 2e-5: 0.174035, 5e-5: 0.174031, 1e-4: 0.174014},
        "peak_jerk_m_s3": {1e-5: 27633, 2e-5: 27620, 5e-5: 27236, 1e-4: 27290},
    },
    "cost_s": {"forward run": 0.263, "value and gradient, forward mode": 0.294,
               "value and gradient, reverse mode": 0.798},
}
"""The time-step study of the module docstring (measured with ``experiments/tune_gains.py
--dt-study``), kept as data."""


@dataclasses.dataclass(frozen=True)
class StepScenario:
    """A closed-loop position step, optionally followed by a step of the external force.

    The reference jumps from 0 to ``y_step`` at t = 0 (MODEL.md section 5: the plant starts
    at rest, E = 0, z = 0). When ``force`` is not zero, F_c rises from 0 to ``force`` with a
    raised-cosine ramp of ``force_ramp`` seconds starting at ``force_time`` (default: half
    the duration, after the step has settled), a load that opposes positive motion
    (MODEL.md section 1). A ramp, not a jump: a jump of F_c is an infinite payload jerk
    that no controller can remove.

    The time grid has one sample every ``sample_dt`` seconds: it is the input grid, the
    recorded grid and the grid of the cost's integrals; the integrator takes
    ``sample_dt / dt`` sub-steps of at most ``dt`` between samples.
    """

    y_step: float = 0.01
    """Position step DY [m] (default 10 mm)."""
    duration: float = 2.0
    """Simulated time [s]."""
    force: float = 0.0
    """Amplitude of the external force step F_c [N] (0: no force)."""
    force_time: float | None = None
    """Start of the force ramp [s]; None: half the duration."""
    force_ramp: float = 0.01
    """Duration of the raised-cosine force ramp [s]."""
    sample_dt: float = 2e-4
    """Sample (input, record and cost) interval [s]; default: every second implicit step
    (module docstring: a 1 ms record aliases the jerk's ringing into ripples of the cost)."""
    dt: float = 1e-4
    """Maximal integration step [s] (SDIRK2, L-stable; see `DT_STUDY`)."""
    anti_windup: bool = False
    """Back-calculation anti-windup of the integrator (MODEL.md has none: off)."""
    method: str = "sdirk2"
    """Integration method of `ieha_jax.simulate`."""

    def __post_init__(self):
        checks = [
            (math.isfinite(self.y_step) and self.y_step != 0.0, f"the step y_step must be a non-zero finite length, got {self.y_step}"),
            (math.isfinite(self.duration) and self.duration > 0.0, f"the duration must be positive, got {self.duration}"),
            (math.isfinite(self.force), f"the force must be finite, got {self.force}"),
            (self.sample_dt > 0.0 and self.dt > 0.0, "sample_dt and dt must be positive"),
            (self.dt <= self.sample_dt * (1 + 1e-9), f"dt ({self.dt}) must not exceed sample_dt ({self.sample_dt})"),
            (self.force_ramp >= 0.0, f"the force ramp must be >= 0, got {self.force_ramp}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        n = self.duration / self.sample_dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 2:
            raise ValueError(
                f"the duration ({self.duration} s) must be a whole number (>= 2) of samples of "
                f"{self.sample_dt} s")
        if self.force != 0.0:
            tf = self.t_force
            if not (0.0 <= tf < self.duration):
                raise ValueError(f"the force step time ({tf} s) must lie in [0, duration)")

    @property
    def n_segments(self) -> int:
        return int(round(self.duration / self.sample_dt))

    @property
    def n_substeps(self) -> int:
        return max(1, math.ceil(self.sample_dt / self.dt - 1e-9))

    @property
    def t_force(self) -> float:
        """Start of the force ramp [s] (``duration`` when there is no force)."""
        if self.force == 0.0:
            return self.duration
        return 0.5 * self.duration if self.force_time is None else float(self.force_time)

    def times(self) -> np.ndarray:
        """The sample times [s]."""
        return np.linspace(0.0, self.n_segments * self.sample_dt, self.n_segments + 1)

    def force_samples(self) -> np.ndarray:
        """F_c at the samples [N]: the raised-cosine ramp."""
        t = self.times()
        if self.force == 0.0:
            return np.zeros_like(t)
        if self.force_ramp == 0.0:
            return np.where(t >= self.t_force, self.force, 0.0)
        s = np.clip((t - self.t_force) / self.force_ramp, 0.0, 1.0)
        return self.force * 0.5 * (1.0 - np.cos(np.pi * s))

    def inputs(self, params: Params) -> PiecewiseLinearInputs:
        """Closed-loop inputs at the shaft speed ``params.omega`` (MODEL.md section 1)."""
        t = self.times()
        return PiecewiseLinearInputs.closed_loop(
            jnp.asarray(t), Y_ref=jnp.full(t.shape, self.y_step), F_c=jnp.asarray(self.force_samples()),
            omega=params.omega)

    def replace(self, **changes) -> "StepScenario":
        return dataclasses.replace(self, **changes)




__all__ = ["DT_STUDY", "SEED_GAINS", "StepScenario"]

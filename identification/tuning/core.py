"""PI gain tuning by gradient descent on the closed-loop simulation (seed section 3.3).

The seed adjusts its gains "after several trials" (k_p = 0.01, k_i = 0.3, read in SI
units: X = k_p e + k_i z with e in m and z in m s, MODEL.md section 4 and issue 5).
Here the gains minimise a differentiable cost of the simulated closed-loop response
to a position step, optionally followed by a step of the external force F_c (the
seed's Figs. 7 and 8 are closed-loop runs with an external force).

The pieces, each a pure function or a frozen dataclass:

* `StepScenario`: the experiment (step size, duration, force step, time grid, dt).
* `CostWeights`: the weights of the four cost terms.
* `top_speed`, `min_travel_time`, `bang_response`, `travel_bounds`: the bound no
  controller can beat.
* `cost_terms`, `objective`, `make_objective`: the cost of a trajectory, and of the
  gains in log space, for one parameter set or averaged over a batch (`jax.vmap`).
* `step_metrics`: rise time, settling time, overshoot... of a simulated response.
* `iter_tuning` / `tune_gains`: L-BFGS (`optax.lbfgs`, zoom line search) or Adam with a
  cosine schedule, one record per iteration, with a stop criterion.
* `grid_search`, `nelder_mead`: the baselines on the same objective, with their
  number of simulations.
* parameter sets drawn from a fit's covariance come from `identification.sampling`.

The cost (all terms dimensionless, so that the weights are comparable)
---------------------------------------------------------------------
With the step DY = ``y_step``, the normalised error e_n = (Y_ref - Y) / DY and the
time scale t_min = |DY| / v_max (`min_travel_time`, the fastest possible travel):

* tracking, ITAE:  J_track = (1/t_min^2) integral t |e_n| dt, with the smooth
  |x| ~ sqrt(x^2 + eps^2) - eps (eps = 1e-4, so the gradient is finite at e = 0).
  An ideal response, travelling at v_max from t = 0 and stopping dead at Y_ref, scores
  1/6. ITAE rather than ISE: ISE weights the early error (which the saturation makes
  unavoidable) most and favours fast, ringing responses; the t-weight of ITAE puts the
  price on a slow or oscillating tail, i.e. on the settling time.
* overshoot:  J_os = (1/t_min) integral relu_s(o_n)^2 dt, o_n = (Y - Y_ref)/DY the
  normalised overshoot, relu_s(x) = softplus(beta x)/beta with beta = 200 (a corner
  0.5 % of the step wide), a smooth penalty that is zero without overshoot.
* control effort:  J_effort = (1/t_min) integral (X / X_max)^2 dt (X the saturated
  spool command; a bang-bang travel scores about 1).
* payload jerk:  J_jerk = (1/t_min) integral (Y''' / jerk_scale)^2 dt, with Y''' the
  jerk of the vector field along the trajectory (MODEL.md section 3), not a finite
  difference.

J = w_track J_track + w_overshoot J_os + w_effort J_effort + w_jerk J_jerk. The
integrals are trapezoid sums over the recorded samples. The gains enter as
theta = (log k_p, log k_i), so that they stay positive and a step in theta is a
relative change of the gains. The saturation clip(., -X_max, X_max) of MODEL.md
section 3 stays in the loop (where it is active, that instant contributes no gradient
through k_p, k_i, which is the true derivative).

What the optimum looks like (nominal model, default weights, measured)
---------------------------------------------------------------------
Without a load the plant is an integrator (the pump's flow fills the actuator), so a
proportional law has no steady-state error and integral action only adds overshoot:
the optimum is on the boundary k_i -> 0 (L-BFGS stops at k_i ~ 1e-6 1/s, within
~1e-6 of the limit's cost) with k_p = 0.541 m/m, the gain at which the travel at
top speed ends without overshoot: a 10 mm step settles (2 %) in 0.174 s against the
0.165 s of the fastest possible travel, with no overshoot, where the seed's gains
overshoot by 76 % and do not settle within 2 s. Above k_p ~ 2 the loop limit-cycles
(valve and barrel lags), a cliff in the cost. With a 200 N load step the leakage needs
E != 0 at rest and the optimum is interior: k_p = 0.612, k_i = 1.5e-3 1/s.

Cost of a simulation and of its gradient
----------------------------------------
The cost is integrated over a record of every second implicit step (``sample_dt =
2e-4`` s, 10,001 samples for 2 s; `simulate`'s ``record_every`` is not needed). A 1 ms
record (10 steps a sample) was tried first: the payload's ringing at the hydraulic
resonance (~130 Hz) sampled at 1 kHz makes the trapezoid sum of jerk^2 depend on the
sampling phase, i.e. ripples of ~1e-3 relative in J along the gains, local minima in
which L-BFGS stopped 3 % above Nelder-Mead on the load-step study. At 0.1, 0.2 and
0.5 ms the same scan of k_p is smooth (monotone slopes); 0.2 ms keeps a margin.
With two gains, forward mode (`forward_mode`: the primal and both tangents in one
pass) costs little more than a forward run, 0.29 against 0.26 s (the 20,000-step loop
is latency-bound, so the batched tangents are nearly free), and stores no residuals;
reverse mode (`jax.grad` of `objective`) gives the same numbers in 0.80 s (2 s at
dt = 1e-4, 2-core CPU shared with other jobs, +-30 %).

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
from typing import Any, Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ieha_jax import Params, PiecewiseLinearInputs, simulate
from ieha_jax.pump import fill_efficiency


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


# --------------------------------------------------------------------------------------
# Scenario and weights
# --------------------------------------------------------------------------------------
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


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights of the cost terms (see the module docstring for the terms' definitions)."""

    track: float = 1.0
    """Weight of the ITAE tracking term (an ideal travel scores 1/6)."""
    overshoot: float = 100.0
    """Weight of the smooth overshoot penalty."""
    effort: float = 0.01
    """Weight of the control effort (mean square of X / X_max over t_min)."""
    jerk: float = 1.0
    """Weight of the payload jerk term."""
    jerk_scale: float = 1e4
    """Normalisation of the jerk [m/s^3]."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"the weight {f.name!r} must be a finite number >= 0, got {v!r}")
        if self.jerk_scale <= 0.0:
            raise ValueError(f"jerk_scale must be positive, got {self.jerk_scale}")

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def parse(cls, text: str) -> "CostWeights":
        """From ``"track=1,overshoot=100,jerk=0.01"`` (unspecified names keep their default)."""
        names = {f.name for f in dataclasses.fields(cls)}
        changes: dict[str, float] = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            if "=" not in item:
                raise ValueError(f"weights: expected NAME=VALUE, got {item!r}")
            key, value = (s.strip() for s in item.split("=", 1))
            if key not in names:
                raise ValueError(f"weights: unknown name {key!r}; the names are {', '.join(sorted(names))}")
            try:
                changes[key] = float(value)
            except ValueError:
                raise ValueError(f"weights: {key}={value!r} is not a number") from None
        return cls(**changes)


# --------------------------------------------------------------------------------------
# The bound no controller can beat
# --------------------------------------------------------------------------------------
def top_speed(params: Params, force: float = 0.0, *, eccentricity: float | None = None) -> float:
    """Steady payload speed with the barrel held at E_max [m/s] (MODEL.md section 3).

    At steady motion the payload does not accelerate, S_v P_v = F_c + F_f(v), and the
    chamber volume does not compress, S_v v = Q(E_max, P_v) with
    Q = 2 N_p S_p n E_max eta_fill(omega) - K_leak P_v. Hence v solves

        S_v v = q_0 - (K_leak / S_v) (F_c + F_C tanh(v / v_eps) + b_v v),
        q_0 = 2 N_p S_p (omega / 2 pi) E_max eta_fill(omega),

    solved here by Newton's method (the left side minus the right is increasing in v).
    Nominal model, F_c = 0: q_0 = 1.412e-5 m^3/s, v_max = 0.060042 m/s (the leakage
    costs 0.08 %), so a 10 mm step takes at least 0.1665 s.

    ``eccentricity`` replaces E_max (e.g. `held_eccentricity`, the end stop's compliance).
    """
    p = params
    E = float(p.E_max) if eccentricity is None else float(eccentricity)
    q0 = 2.0 * float(p.N_p) * float(p.S_p) * float(p.omega) / (2.0 * math.pi) * E \
        * float(fill_efficiency(float(p.omega), p))
    kl, Sv = float(p.K_leak), float(p.S_v)
    v = q0 / Sv
    for _ in range(50):
        th = math.tanh(v / float(p.v_eps))
        g = Sv * v - q0 + kl / Sv * (force + float(p.F_C) * th + float(p.b_v) * v)
        dg = Sv + kl / Sv * (float(p.F_C) * (1.0 - th * th) / float(p.v_eps) + float(p.b_v))
        step = g / dg
        v -= step
        if abs(step) <= 1e-15 * max(1.0, abs(v)):
            break
    return v


def held_eccentricity(params: Params) -> float:
    """The eccentricity at which the fully open valve holds the barrel on its stop [m].

    The end stop is a spring (MODEL.md section 3): the valve's largest force,
    2 S_e phi with phi = P0/2, balances k_stop softplus_k(E - E_max), so
    E = E_max + log(exp(k S_e P0 / k_stop) - 1) / k; nominal: E_max + 1.43 um (+0.29 %).
    A speed 0.29 % above `top_speed` is thus reachable (and reached, measured).
    """
    p = params
    k = 1e6  # softplus_k sharpness of MODEL.md section 3 [1/m]
    f = float(p.S_e) * float(p.P0) / float(p.k_stop)
    return float(p.E_max) + math.log(math.expm1(k * f)) / k


def min_travel_time(params: Params, y_step: float, force: float = 0.0) -> float:
    """|DY| / v_max [s] (`top_speed`): the time to travel DY at top speed from t = 0."""
    return abs(y_step) / top_speed(params, force)


def bang_response(params: Params, scenario: StepScenario) -> dict[str, float]:
    """The step metrics of the fastest possible travel: the barrel on its stop from t = 0.

    Open loop with X = 2 E_max sign(DY) for all t: the rest state of MODEL.md section 5
    puts E at E_max at t = 0 and the open valve holds it there (at `held_eccentricity`).
    It adds to `min_travel_time` the payload's acceleration and the stop's compliance; a
    controller, whose eccentricity starts at 0, cannot arrive sooner. Returns
    ``bang_rise_time`` (10-90 %), ``bang_reach_time`` (98 %) and ``bang_travel_time``
    (100 %) [s], ``inf`` when not reached within the duration.
    """
    t = scenario.times()
    sgn = 1.0 if scenario.y_step > 0 else -1.0
    u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), X=2.0 * float(params.E_max) * sgn,
                                        F_c=jnp.asarray(scenario.force_samples()), omega=params.omega)
    traj = simulate(u, params, dt=scenario.dt, method=scenario.method, n_substeps=scenario.n_substeps)
    y = np.asarray(traj.state.Y)
    m = step_metrics(t, y, scenario.y_step)
    return {"bang_rise_time": m["rise_time"], "bang_reach_time": m["reach_time"],
            "bang_travel_time": first_crossing(t, y * sgn, abs(scenario.y_step))}


def travel_bounds(params: Params, scenario: StepScenario, *, simulate_bang: bool = True) -> dict[str, float]:
    """The bounds no controller can beat, for the step of ``scenario`` (SI units).

    ``top_speed`` [m/s] (`top_speed` at the load F_c(0)), ``min_travel_time`` [s] =
    |DY| / v_max, and with ``simulate_bang`` the metrics of `bang_response` (one
    open-loop simulation), which a closed loop starting from E = 0 cannot beat:
    ``bang_rise_time`` bounds the rise time and ``bang_reach_time`` the 2 % settling
    time. (The analytic 0.8 |DY| / v_max is no strict bound on the rise time: the stop's
    compliance lets the barrel go 0.29 % beyond E_max, see `held_eccentricity`.)
    """
    f0 = float(scenario.force_samples()[0])
    v = top_speed(params, f0)
    out = {"top_speed": v, "min_travel_time": abs(scenario.y_step) / v}
    if simulate_bang:
        out.update(bang_response(params, scenario))
    return out


METRIC_UNITS = {
    "rise_time": "s", "settling_time": "s", "reach_time": "s", "overshoot": "%",
    "steady_state_error": "m", "peak_jerk": "m/s^3", "peak_X": "m",
    "disturbance_peak": "m", "recovery_time": "s",
    "top_speed": "m/s", "min_travel_time": "s", "bang_rise_time": "s", "bang_reach_time": "s",
    "bang_travel_time": "s",
}
"""Units of the keys of `step_metrics`, `disturbance_metrics` and `travel_bounds`."""


# --------------------------------------------------------------------------------------
# Cost
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CostScales:
    """The fixed normalisations of the cost (plain floats, shared by a whole batch)."""

    y_step: float
    """Step DY [m]."""
    t_min: float
    """min_travel_time of the nominal model [s]."""
    X_max: float
    """Saturation of the command [m]."""

    @classmethod
    def for_scenario(cls, params: Params, scenario: StepScenario) -> "CostScales":
        return cls(float(scenario.y_step), min_travel_time(params, scenario.y_step),
                   float(params.X_max))


_ABS_EPS = 1e-4
_OS_BETA = 200.0


def _trapz(y, t):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * (t[1:] - t[:-1]))


def cost_terms(traj, scales: CostScales) -> dict[str, Any]:
    """The four dimensionless cost terms of a closed-loop trajectory (module docstring)."""
    t = traj.t
    e_n = (traj.inputs.Y_ref - traj.state.Y) / scales.y_step
    abs_e = jnp.sqrt(e_n * e_n + _ABS_EPS**2) - _ABS_EPS
    os = jax.nn.softplus(-_OS_BETA * e_n) / _OS_BETA
    tm = scales.t_min
    return {
        "track": _trapz(t * abs_e, t) / tm**2,
        "overshoot": _trapz(os * os, t) / tm,
        "effort": _trapz((traj.X / scales.X_max) ** 2, t) / tm,
        "jerk": _trapz(traj.jerk**2, t) / tm,  # divided by jerk_scale^2 in `total_cost`
    }


def total_cost(terms: dict[str, Any], weights: CostWeights):
    """The weighted sum J of the terms of `cost_terms`."""
    return (weights.track * terms["track"] + weights.overshoot * terms["overshoot"]
            + weights.effort * terms["effort"] + weights.jerk * terms["jerk"] / weights.jerk_scale**2)


def with_gains(params: Params, log_gains) -> Params:
    """``params`` with k_p = exp(theta[0]), k_i = exp(theta[1])."""
    return params.replace(k_p=jnp.exp(log_gains[0]), k_i=jnp.exp(log_gains[1]))


def simulate_step(params: Params, scenario: StepScenario):
    """The closed-loop `Trajectory` of a scenario (gains and X_max taken from ``params``)."""
    return simulate(scenario.inputs(params), params, dt=scenario.dt, method=scenario.method,
                    n_substeps=scenario.n_substeps, anti_windup=scenario.anti_windup)


def objective(log_gains, params: Params, scenario: StepScenario, weights: CostWeights,
              scales: CostScales):
    """J(theta) for one parameter set; ``inf`` where the simulation did not stay finite."""
    traj = simulate_step(with_gains(params, log_gains), scenario)
    J = total_cost(cost_terms(traj, scales), weights)
    return jnp.where(traj.finite, J, jnp.inf)


AGGREGATES = ("mean", "max", "logsumexp")


def aggregate(costs, how: str = "mean", temperature: float = 0.1):
    """Combine the costs of a batch of parameter sets.

    ``"mean"``: the average; ``"max"``: the worst case (its gradient is the worst set's);
    ``"logsumexp"``: the smooth worst case T log(mean exp(J / T)), between the mean
    (T -> inf) and the max (T -> 0), with T = ``temperature`` in units of J.
    """
    if how == "mean":
        return jnp.mean(costs)
    if how == "max":
        return jnp.max(costs)
    if how == "logsumexp":
        return temperature * (jax.nn.logsumexp(costs / temperature) - math.log(costs.shape[0]))
    raise ValueError(f"unknown aggregate {how!r}; choose one of {AGGREGATES}")


def batch_size(params: Params) -> int | None:
    """The leading batch size of a parameter set built by `sample_params` (None: unbatched)."""
    sizes = {np.shape(v)[0] for v in params.as_dict().values() if np.ndim(v) > 0}
    if not sizes:
        return None
    if len(sizes) > 1:
        raise ValueError(f"inconsistent batch sizes in the parameter set: {sorted(sizes)}")
    return sizes.pop()


def make_objective(params: Params, scenario: StepScenario, weights: CostWeights, *,
                   scales: CostScales | None = None, robust: str = "mean",
                   temperature: float = 0.1) -> Callable:
    """theta -> J, for one parameter set or, batched, aggregated over the batch by `jax.vmap`.

    ``params`` is a plain `Params` or a batch (fields with a leading axis N, as made by
    `sample_params`); a batch is evaluated with `jax.vmap` and combined by `aggregate`.
    The scales come from the nominal model (the batch's first member if not given).
    """
    n = batch_size(params)
    if scales is None:
        p0 = params if n is None else jax.tree_util.tree_map(lambda a: np.ravel(a)[0] if np.ndim(a) else a, params)
        scales = CostScales.for_scenario(p0, scenario)
    if n is None:
        return lambda lg: objective(lg, params, scenario, weights, scales)
    axes = Params(**{k: (0 if np.ndim(v) > 0 else None) for k, v in params.as_dict().items()})

    def batched(lg):
        costs = jax.vmap(lambda p: objective(lg, p, scenario, weights, scales), in_axes=(axes,))(params)
        return aggregate(costs, robust, temperature)

    return batched


def forward_mode(fun: Callable) -> Callable:
    """``fun`` with its gradient computed in forward mode even under `jax.grad`.

    For the two gains a forward-mode Jacobian (the primal and two tangents of the scan
    in one pass, `jax.jvp` under `jax.vmap`) costs about one forward run against ~3.5 for
    reverse mode (measured: 0.30, 0.29 and 1.0 s for 2 s at dt = 1e-4 on a 2-core CPU),
    and it stores no residuals of the 20,000 implicit steps. The wrapper is a `jax.custom_vjp`, so that optimisers
    that call `jax.value_and_grad` (optax's line search) get forward mode. Only first
    derivatives are supported.
    """

    @jax.custom_vjp
    def f(x):
        return fun(x)

    def f_fwd(x):
        pushfwd = jax.vmap(lambda v: jax.jvp(fun, (x,), (v,)), out_axes=(None, 0))
        value, jac = pushfwd(jnp.eye(x.shape[0], dtype=x.dtype))
        return value, jac

    def f_bwd(jac, g):
        return (g * jac,)

    f.defvjp(f_fwd, f_bwd)
    return f


# --------------------------------------------------------------------------------------
# Step-response metrics
# --------------------------------------------------------------------------------------
def first_crossing(t, y, level) -> float:
    """First time y reaches ``level`` (linear interpolation between samples), inf if never."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    above = y >= level
    if not above.any():
        return math.inf
    i = int(np.argmax(above))
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    return float(t[i - 1] + (level - y0) / (y1 - y0) * (t[i] - t[i - 1]))


def _settling(t, dev, band) -> float:
    """Time after which |dev| stays <= band (interpolated), inf if it is outside at the end."""
    t, dev = np.asarray(t, float), np.abs(np.asarray(dev, float))
    out = dev > band
    if out[-1]:
        return math.inf
    if not out.any():
        return float(t[0])
    i = int(np.nonzero(out)[0][-1])  # last sample outside; i + 1 is inside
    d0, d1 = dev[i], dev[i + 1]
    return float(t[i] + (d0 - band) / (d0 - d1) * (t[i + 1] - t[i]))


def step_metrics(t, y, y_step, *, jerk=None, X=None, t_end: float | None = None,
                 band: float = 0.02, tail: float = 0.1) -> dict[str, float]:
    """Metrics of a response y(t) to a step from 0 to ``y_step`` at t[0].

    Computed on the window t <= t_end (default: the whole record; use the force-step time
    so that the disturbance does not count as the step's settling):

    * ``rise_time`` [s]: 10 % to 90 % of the step (first crossings, interpolated);
    * ``settling_time`` [s]: from t[0] until |y - y_step| stays within ``band`` |y_step|
      (2 %), inf when still outside at the window's end;
    * ``reach_time`` [s]: first entry into the band, to compare with the travel bound;
    * ``overshoot`` [%]: max(0, max (y - y_step) / y_step) x 100;
    * ``steady_state_error`` [m]: mean of y_step - y over the last ``tail`` (10 %) of
      the window (the mean averages the shaft-frequency ripple);
    * ``peak_jerk`` [m/s^3], ``peak_X`` [m]: max |jerk| and max |X| over the whole record.
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    if t_end is None:
        t_end = float(t[-1])
    w = t <= t_end + 1e-12
    tw, yw = t[w] - t[0], y[w] * np.sign(y_step)
    a = abs(y_step)
    t10, t90 = first_crossing(tw, yw, 0.1 * a), first_crossing(tw, yw, 0.9 * a)
    n_tail = max(1, int(round(tail * tw.size)))
    out = {
        "rise_time": t90 - t10,
        "settling_time": _settling(tw, yw - a, band * a),
        "reach_time": first_crossing(tw, yw, (1.0 - band) * a),
        "overshoot": max(0.0, float(np.max(yw) - a) / a * 100.0),
        "steady_state_error": float(np.mean(a - yw[-n_tail:])) * float(np.sign(y_step)),
    }
    if jerk is not None:
        out["peak_jerk"] = float(np.max(np.abs(jerk)))
    if X is not None:
        out["peak_X"] = float(np.max(np.abs(X)))
    return out


def disturbance_metrics(t, y, y_ref, t_force: float, *, band: float) -> dict[str, float]:
    """Response to the force step: peak deviation |Y - Y_ref| [m] after ``t_force`` and the
    recovery time [s] from ``t_force`` until the deviation stays within ``band`` [m]."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    w = t >= t_force - 1e-12
    dev = np.asarray(y_ref, float)[w] - y[w]
    return {"disturbance_peak": float(np.max(np.abs(dev))),
            "recovery_time": _settling(t[w] - t_force, dev, band)}


def trajectory_metrics(traj, scenario: StepScenario) -> dict[str, float]:
    """`step_metrics` (and `disturbance_metrics` with a force step) of a trajectory."""
    t = np.asarray(traj.t)
    y = np.asarray(traj.state.Y)
    m = step_metrics(t, y, scenario.y_step, jerk=np.asarray(traj.jerk), X=np.asarray(traj.X),
                     t_end=min(scenario.t_force, float(t[-1])))
    if scenario.force != 0.0:
        m.update(disturbance_metrics(t, y, np.asarray(traj.inputs.Y_ref), scenario.t_force,
                                     band=0.02 * abs(scenario.y_step)))
    return m


# --------------------------------------------------------------------------------------
# Optimisation
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """One iteration of the optimiser (what a progress line shows)."""

    iteration: int
    kp: float
    ki: float
    cost: float
    grad_norm: float
    """Infinity norm of dJ/dtheta, theta = (log k_p, log k_i)."""
    simulations: int
    """Cumulative number of objective evaluations (one closed-loop simulation each,
    with its forward-mode tangents)."""


@dataclasses.dataclass(frozen=True)
class TuneResult:
    kp: float
    ki: float
    cost_before: float
    cost_after: float
    history: tuple[IterationRecord, ...]
    simulations: int
    converged: bool
    reason: str
    """Why the optimiser stopped (gradient tolerance, cost tolerance, iteration limit...)."""
    finite: bool = True
    """False when a simulation of the run did not stay finite (the status, not an exception)."""


OPTIMIZERS = ("lbfgs", "adam")


def iter_tuning(fun: Callable, x0, *, optimizer: str = "lbfgs", max_iter: int = 60,
                gtol: float = 1e-5, ftol: float = 1e-6, patience: int = 3, ki_scale: float = 0.1,
                max_escapes: int = 2, learning_rate: float = 0.2, max_linesearch_steps: int = 16
                ) -> Iterator[IterationRecord | TuneResult]:
    """Minimise ``fun(theta)``, yielding an `IterationRecord` per iteration and the
    `TuneResult` last.

    Args:
      fun: theta -> J (e.g. `make_objective`); differentiated in forward mode
        (`forward_mode`).
      x0: starting log gains (log k_p, log k_i).
      optimizer: ``"lbfgs"`` (`optax.lbfgs`, memory 10, with its zoom line search; every
        line-search trial is one simulation) or ``"adam"`` (`optax.adam` with a cosine
        decay of the step from ``learning_rate`` over ``max_iter`` iterations; one
        simulation per iteration).
      max_iter: the iteration limit.
      gtol: stop when |dJ/dtheta|_inf < gtol: a 1 % change of either gain then changes J
        by less than gtol / 100 (at the k_i -> 0 boundary, J is within ~gtol of its limit).
      ftol: stop when the last ``patience`` iterations together lowered J by less than
        ftol (1 + |J|) (L-BFGS only: Adam's steps are not monotone).
      ki_scale: a typical integral gain [1/s] for the test below (default 0.1).

    The k_i -> 0 plateau. In log space dJ/dlog k_i = k_i dJ/dk_i vanishes as k_i -> 0
    whatever the slope dJ/dk_i: a line search that overshoots towards small k_i lands on
    a plateau where both tests above would stop, although J still falls as k_i grows
    back (measured: the load-step study stopped 0.9 % above Nelder-Mead at k_i = 6e-6).
    Both stops therefore also require the bound condition of k_i >= 0 (Karush-Kuhn-
    Tucker) where k_i is far below its natural scale (k_i < ki_scale / 100): the slope in
    natural units, dJ/dk_i * ki_scale = dJ/dlog k_i * ki_scale / k_i, must not be below
    -gtol (J must not ask for a larger k_i). At the boundary (no load: k_i -> 0 is
    optimal) dJ/dk_i is positive and the usual tests end the run. On the plateau L-BFGS
    would crawl out by itself (it did, in ~80 simulations, measured), so up to
    ``max_escapes`` times the run probes k_i = ki_scale x (0.1, 0.01, 0.001) where that is
    10x above the current k_i (one simulation each) and restarts L-BFGS from the best
    probe that lowers J (an iteration record of its own); when none does, the run stops.

    The record of iteration 0 is the starting point. Every record is a plain-Python value
    (the caller prints; the library does not).

    Example:
      >>> from ieha_jax import Params
      >>> from identification import tuning as T
      >>> sc = T.StepScenario(y_step=2e-3, duration=0.2)
      >>> fun = T.make_objective(Params(), sc, T.CostWeights())
      >>> for rec in T.iter_tuning(fun, np.log(T.SEED_GAINS), max_iter=3):  # doctest: +SKIP
      ...     print(rec)
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {optimizer!r}; choose one of {OPTIMIZERS}")
    f = forward_mode(fun)
    x = jnp.asarray(x0, dtype=jnp.result_type(float))
    if optimizer == "lbfgs":
        opt = optax.lbfgs(memory_size=10,
                          linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=max_linesearch_steps))
    else:
        opt = optax.adam(optax.cosine_decay_schedule(learning_rate, max(1, max_iter), alpha=0.05))
    state = opt.init(x)
    value_and_grad = jax.jit(jax.value_and_grad(f))

    @jax.jit
    def lbfgs_step(x, state, value, grad):
        updates, state = opt.update(grad, state, x, value=value, grad=grad, value_fn=f)
        x = optax.apply_updates(x, updates)
        # The line search leaves the value and gradient at the new point in the state.
        value = optax.tree_utils.tree_get(state, "value")
        grad = optax.tree_utils.tree_get(state, "grad")
        n_ls = optax.tree_utils.tree_get(state, "num_linesearch_steps")
        return x, state, value, grad, n_ls

    @jax.jit
    def adam_step(x, state, grad):
        updates, state = opt.update(grad, state, x)
        return optax.apply_updates(x, updates), state

    value, grad = value_and_grad(x)
    sims = 1
    v0 = float(value)
    rec = _record(0, x, value, grad, sims)
    best = (rec.cost, x)
    costs = [rec.cost]
    yield rec
    reason, converged, finite = f"iteration limit ({max_iter})", False, math.isfinite(v0)
    if not finite:
        reason, max_iter = "the simulation at the starting point did not stay finite", 0
    elif rec.grad_norm < gtol and not _on_plateau(rec, grad, ki_scale, gtol):
        reason, converged, max_iter = f"gradient below {gtol:g} at the start", True, 0
    it, escapes = 0, 0
    while it < max_iter:
        it += 1
        if optimizer == "lbfgs":
            x, state, value, grad, n_ls = lbfgs_step(x, state, value, grad)
            sims += int(n_ls)
        else:
            x, state = adam_step(x, state, grad)
            value, grad = value_and_grad(x)
            sims += 1
        rec = _record(it, x, value, grad, sims)
        costs.append(rec.cost)
        yield rec
        if not math.isfinite(rec.cost):
            reason, finite = "a simulation did not stay finite", False
            break
        if rec.cost < best[0]:
            best = (rec.cost, x)
        ki_ok = not _on_plateau(rec, grad, ki_scale, gtol)
        small_grad = rec.grad_norm < gtol
        flat = (optimizer == "lbfgs" and it >= patience
                and costs[-1 - patience] - rec.cost < ftol * (1.0 + abs(rec.cost)))
        if (small_grad or flat) and ki_ok:
            reason = (f"gradient below {gtol:g}" if small_grad
                      else f"cost decrease over {patience} iterations below {ftol:g} (relative)")
            converged = True
            break
        if (small_grad or flat) and optimizer == "lbfgs" and escapes < max_escapes and it < max_iter:
            # On the plateau: probe larger k_i (natural scale) and restart L-BFGS from the best.
            cands = [ki_scale * 10.0 ** -j for j in (1, 2, 3) if ki_scale * 10.0 ** -j > 10.0 * rec.ki]
            trials = [(xv, value_and_grad(xv)) for xv in
                      (jnp.stack([x[0], jnp.log(jnp.asarray(k, x.dtype))]) for k in cands)]
            sims += len(trials)
            escapes += 1
            better = [(float(v), xv, v, g) for xv, (v, g) in trials if float(v) < rec.cost]
            if not better:
                reason, converged = ("gradient or cost change below tolerance (probes of larger k_i "
                                     "did not lower the cost)"), True
                break
            _, x, value, grad = min(better, key=lambda c: c[0])
            state = opt.init(x)
            it += 1
            rec = _record(it, x, value, grad, sims)
            costs.append(rec.cost)
            yield rec
            if rec.cost < best[0]:
                best = (rec.cost, x)
    cost, xb = best
    yield TuneResult(kp=float(jnp.exp(xb[0])), ki=float(jnp.exp(xb[1])), cost_before=v0,
                     cost_after=float(cost), history=(), simulations=sims, converged=converged,
                     reason=reason, finite=finite)


def _on_plateau(rec, grad, ki_scale, gtol) -> bool:
    """k_i far below its natural scale, and J falls as k_i grows (dJ/dk_i ki_scale < -gtol)."""
    return rec.ki < 1e-2 * ki_scale and float(grad[1]) * ki_scale / rec.ki < -gtol


def _record(it, x, value, grad, sims) -> IterationRecord:
    g = np.asarray(grad, float)
    gn = float(np.max(np.abs(g))) if np.all(np.isfinite(g)) else math.inf
    return IterationRecord(iteration=it, kp=float(jnp.exp(x[0])), ki=float(jnp.exp(x[1])),
                           cost=float(value), grad_norm=gn, simulations=sims)


def tune_gains(fun: Callable, x0=None, *, callback: Callable[[IterationRecord], Any] | None = None,
               **options) -> TuneResult:
    """Run `iter_tuning` to the end; ``callback(record)`` after each iteration.

    ``x0`` defaults to the seed's gains, log(0.01), log(0.3). Returns the `TuneResult`
    with the whole history; its gains are those of the lowest cost seen.
    """
    if x0 is None:
        x0 = np.log(np.asarray(SEED_GAINS))
    history = []
    for item in iter_tuning(fun, x0, **options):
        if isinstance(item, TuneResult):
            return dataclasses.replace(item, history=tuple(history))
        history.append(item)
        if callback is not None:
            callback(item)
    raise AssertionError("iter_tuning ended without a result")  # pragma: no cover


# --------------------------------------------------------------------------------------
# Baselines
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BaselineResult:
    """A derivative-free search on the same objective."""

    method: str
    kp: float
    ki: float
    cost: float
    simulations: int
    """Objective evaluations (forward runs, no gradients)."""
    trace: tuple[float, ...] = ()
    """The cost of every evaluation, in order."""
    grid: dict | None = None
    """For the grid search: ``{"kp": (n,), "ki": (n,), "cost": (n, n)}`` (numpy arrays)."""


def grid_search(fun: Callable, *, kp_range=(1e-3, 3.0), ki_range=(1e-4, 10.0), n: int = 12,
                chunk: int = 8) -> BaselineResult:
    """Best of an n x n grid of log-spaced gains: n^2 forward simulations (in `vmap` chunks).

    The default box spans the seed's gains and three decades around them
    (k_p in [1e-3, 3], k_i in [1e-4, 10]); above k_p ~ 2 the nominal loop limit-cycles.
    """
    if n < 2:
        raise ValueError(f"the grid needs at least 2 points per gain, got {n}")
    kps = np.geomspace(*kp_range, n)
    kis = np.geomspace(*ki_range, n)
    grid = np.log(np.array([(a, b) for a in kps for b in kis]))
    f = jax.jit(jax.vmap(fun))
    costs = []
    for i in range(0, len(grid), chunk):
        block = grid[i:i + chunk]
        pad = chunk - len(block)
        xb = np.concatenate([block, np.repeat(block[-1:], pad, axis=0)]) if pad else block
        costs.append(np.asarray(f(jnp.asarray(xb)))[:len(block)])
    costs = np.concatenate(costs)
    costs = np.where(np.isfinite(costs), costs, np.inf)
    k = int(np.argmin(costs))
    return BaselineResult("grid", float(np.exp(grid[k, 0])), float(np.exp(grid[k, 1])),
                          float(costs[k]), len(grid), tuple(float(c) for c in costs),
                          {"kp": kps, "ki": kis, "cost": costs.reshape(n, n)})


def nelder_mead(fun: Callable, x0=None, *, xatol: float = 1e-3, fatol: float = 1e-7,
                max_evals: int = 400) -> BaselineResult:
    """scipy's Nelder-Mead on theta = (log k_p, log k_i) from the seed's gains (forward runs).

    Stops when the simplex is smaller than ``xatol`` in theta (0.1 % in the gains) and the
    costs of its vertices differ by less than ``fatol``. scipy is a development
    dependency: it is imported here, and `ImportError` is raised when it is missing
    (the CLI then falls back to `grid_search`).
    """
    from scipy.optimize import minimize  # lazy: dev/test-only dependency

    if x0 is None:
        x0 = np.log(np.asarray(SEED_GAINS))
    f = jax.jit(fun)
    trace: list[float] = []

    def g(x):
        v = float(f(jnp.asarray(x)))
        trace.append(v)
        return v if math.isfinite(v) else 1e30

    res = minimize(g, np.asarray(x0, float), method="Nelder-Mead",
                   options=dict(xatol=xatol, fatol=fatol, maxfev=max_evals))
    return BaselineResult("nelder-mead", float(np.exp(res.x[0])), float(np.exp(res.x[1])),
                          float(res.fun), len(trace), tuple(trace))


__all__ = [
    "first_crossing",
    "AGGREGATES", "METRIC_UNITS", "OPTIMIZERS", "SEED_GAINS", "BaselineResult", "CostScales", "CostWeights",
    "IterationRecord", "StepScenario", "TuneResult", "aggregate", "bang_response", "held_eccentricity",
    "batch_size", "cost_terms", "disturbance_metrics", "forward_mode", "grid_search", "iter_tuning",
    "make_objective", "min_travel_time", "nelder_mead", "objective", "simulate_step", "step_metrics", "top_speed", "total_cost", "trajectory_metrics", "travel_bounds",
    "tune_gains", "with_gains",
]

"""Synthetic measurement files from the model (for `data/`, the tests and benchmarks).

These are *made* measurements: the model of MODEL.md simulated with stated "true"
parameter values, sampled like the seed's bench (10 kHz), plus white Gaussian noise
of stated levels per channel. Columns follow MODEL.md section 5.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import (RPM, Params, PiecewiseLinearInputs, State, delivered_flow, first_order_lag, rest_state,
                      simulate)

from .params_io import write_text_atomic

TRUE_VALUES = {"C_d": 0.66, "K_leak": 8e-14, "omega_c": 45.0, "F_C": 12.0, "b_v": 650.0, "b_e": 0.8}
"""The "true" loss parameters of the synthetic actuator in data/ (SI)."""

NOISE = {"flow_lpm": 0.003, "y_mm": 0.005, "p_bar": 0.05, "e_mm": 0.002}
"""Noise standard deviation per channel, in file units: 3 mL/min, 5 um, 50 mbar, 2 um."""

GENERATION_DT = 2.5e-6
"""Step used to make the files: finer than any fit's, so the files carry no integrator error
of the fit's own step (avoids the 'inverse crime')."""


def steady_columns(speed_rpm, pressure_bar, eccentricity_mm, params: Params) -> dict[str, np.ndarray]:
    """Noise-free columns of a steady flow curve (MODEL.md section 5)."""
    speed_rpm, pressure_bar, eccentricity_mm = np.broadcast_arrays(
        np.asarray(speed_rpm, float), np.asarray(pressure_bar, float), np.asarray(eccentricity_mm, float))
    q = delivered_flow(jnp.asarray(eccentricity_mm) * 1e-3, jnp.asarray(pressure_bar) * 1e5,
                       jnp.asarray(speed_rpm) * RPM, params)
    return {"speed_rpm": speed_rpm, "pressure_bar": pressure_bar, "eccentricity_mm": eccentricity_mm,
            "flow_lpm": np.asarray(q) * 60000.0}


def trace_columns(t, x_mm, fc_N, speed_rpm, params: Params, *, dt: float = GENERATION_DT,
                  closed_loop: bool = False) -> dict[str, np.ndarray]:
    """Noise-free columns of a transient (or, with ``closed_loop``, a closed-loop trace
    where ``x_mm`` is read as ``yref_mm``)."""
    return _simulated_trace(t, x_mm, fc_N, speed_rpm, params, dt=dt, closed_loop=closed_loop)[0]


def _simulated_trace(t, x_mm, fc_N, speed_rpm, params: Params, *, dt: float, closed_loop: bool = False,
                     rest_position: float | None = None, theta0: float = 0.0):
    """(noise-free columns, the `Trajectory`) of a trace simulated from rest at ``t[0]``
    (MODEL.md section 5; with ``rest_position``, at rest at Y = rest_position [m]), the
    shaft at ``theta0`` [rad] there."""
    t = np.asarray(t, float)
    x_mm, fc_N, speed_rpm = (np.broadcast_to(np.asarray(a, float), t.shape) for a in (x_mm, fc_N, speed_rpm))
    maker = PiecewiseLinearInputs.closed_loop if closed_loop else PiecewiseLinearInputs.open_loop
    u = maker(jnp.asarray(t), jnp.asarray(x_mm) * 1e-3, jnp.asarray(fc_N), jnp.asarray(speed_rpm) * RPM)
    if theta0:
        u = u.with_initial_angle(theta0)
    start = None
    if rest_position is not None:
        rest = rest_state(jax.tree_util.tree_map(lambda a: a[0], u.values_at_samples()), params,
                          closed_loop=closed_loop)
        start = dataclasses.replace(rest, Y=rest.Y + rest_position)
    traj = simulate(u, params, dt=dt, initial_state=start).check_finite()
    cols = {"time_s": t, ("yref_mm" if closed_loop else "x_mm"): x_mm, "fc_N": fc_N, "speed_rpm": speed_rpm,
            "y_mm": np.asarray(traj.state.Y) * 1e3, "p_bar": np.asarray(traj.state.P_v) / 1e5,
            "e_mm": np.asarray(traj.state.E) * 1e3}
    return cols, traj


def add_noise(columns: dict[str, np.ndarray], noise: dict[str, float], rng: np.random.Generator):
    """A copy with N(0, noise[c]^2) added to each measured column c present."""
    out = dict(columns)
    for c, s in noise.items():
        if c in out and s > 0:
            out[c] = out[c] + rng.normal(0.0, s, size=np.shape(out[c]))
    return out


def multirate_columns(columns: dict[str, np.ndarray], every: Mapping[str, int]) -> dict[str, np.ndarray]:
    """The columns as a logger at several rates writes them on its fastest channel's time base
    (issue 38): each channel c of ``every`` keeps every ``every[c]``-th row from the first, the
    rows between are missing samples (NaN, which `write_csv` writes as an empty cell)."""
    out = dict(columns)
    for c, k in every.items():
        v = np.array(out[c], dtype=float)
        v[np.arange(v.size) % int(k) != 0] = np.nan
        out[c] = v
    return out


def write_csv(path, columns: dict[str, np.ndarray], *, comment: str | None = None, overwrite=False) -> Path:
    """Write columns as CSV (full float precision), refusing to overwrite unless asked; a
    NaN (a missing sample of a measured channel, `multirate_columns`) as an empty cell."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    lines = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    lines.append(",".join(names))
    lines += [",".join("" if np.isnan(v) else repr(float(v)) for v in row) for row in data]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


# --- the scenarios of the seed's experiments ----------------------------------------

def flow_vs_speed_columns(params: Params):
    """Fig. 9: flow against shaft speed, line held at 10 bar, E = 0.25 mm."""
    speed = np.array([300, 500, 750, 1000, 1250, 1500, 1750, 2000, 2500, 3000, 3500, 4000, 4500, 5000], float)
    return steady_columns(speed, 10.0, 0.25, params)


def flow_vs_pressure_columns(params: Params):
    """Fig. 10: flow against output pressure at 3000 rpm and E = 0.13 mm."""
    pressure = np.linspace(0.0, 60.0, 13)
    return steady_columns(3000.0, pressure, 0.13, params)


def sample_times(duration: float, rate: float, *, start: float = 0.0) -> np.ndarray:
    """Sample times [s] from ``-start`` to ``duration`` at ``rate`` [Hz], exact at 0
    (integer sample counts divided by the rate, so every grid shares the samples of t >= 0)."""
    n_before = int(round(start * rate))
    return (np.arange(n_before + int(round(duration * rate)) + 1) - n_before) / rate


def valve_step_signal(t):
    """Fig. 4-like inputs (x_mm, fc_N, speed_rpm): X steps 0 -> 0.3 mm at 5 ms against a
    constant 100 N load, 3000 rpm (before t = 0: X = 0, the same load and speed)."""
    return np.where(t >= 0.005, 0.3, 0.0), 100.0, 3000.0


def sine_force_signal(t):
    """Fig. 5 inputs (x_mm, fc_N, speed_rpm): X = 0.5 mm sin(2 pi t / 50 ms),
    F_c = 40 kg x g sin(2 pi t / 100 ms), 3000 rpm (the same formulas before t = 0)."""
    return 0.5 * np.sin(2 * math.pi * t / 0.05), 40.0 * 9.81 * np.sin(2 * math.pi * t / 0.1), 3000.0


TRACE_SIGNALS = {"valve_step.csv": (valve_step_signal, 0.05), "sine_force.csv": (sine_force_signal, 0.2)}
"""The transient experiments: file name -> (input signal of time, duration [s])."""


def position_step_signal(t):
    """Closed-loop inputs (yref_mm, fc_N, speed_rpm): Y_ref steps 0 -> 1 mm at 10 ms and
    back to 0.4 mm at 50 ms against a constant 50 N load, 3000 rpm (the PI loop of
    MODEL.md section 4 with its default gains)."""
    return np.where(t >= 0.05, 0.4, np.where(t >= 0.01, 1.0, 0.0)), 50.0, 3000.0


CLOSED_LOOP_SIGNALS = {"position_step.csv": (position_step_signal, 0.08)}
"""Closed-loop traces that `realistic_datasets` adds with ``closed_loop`` (stress sets,
issue 24): file name -> (Y_ref, F_c and speed of time, duration [s])."""


def valve_step_columns(params: Params, *, duration=0.05, rate=10_000.0, dt=GENERATION_DT):
    """Fig. 4-like: X steps 0 -> 0.3 mm at 5 ms against a constant 100 N load, 3000 rpm."""
    t = sample_times(duration, rate)
    return trace_columns(t, *valve_step_signal(t), params, dt=dt)


def sine_force_columns(params: Params, *, duration=0.2, rate=10_000.0, dt=GENERATION_DT):
    """Fig. 5: X = 0.5 mm sin(2 pi t / 50 ms), F_c = 40 kg x g sin(2 pi t / 100 ms), 3000 rpm."""
    t = sample_times(duration, rate)
    return trace_columns(t, *sine_force_signal(t), params, dt=dt)


SCENARIOS = {
    "flow_vs_speed.csv": flow_vs_speed_columns,
    "flow_vs_pressure.csv": flow_vs_pressure_columns,
    "valve_step.csv": valve_step_columns,
    "sine_force.csv": sine_force_columns,
}


# --- the realistic bench variant (issue 13; MODEL.md section 5, last paragraph) ------------

@dataclasses.dataclass(frozen=True)
class Spikes:
    """Isolated spikes on one channel: ``round(fraction * n)`` samples (at least one),
    drawn without replacement, each moved by a magnitude uniform in [low, high] (file
    units) of random sign."""

    fraction: float = 0.003
    low: float = 1.5
    high: float = 3.0
    column: str = "p_bar"


@dataclasses.dataclass(frozen=True)
class LateStart:
    """What a recording that starts after the test began hides (MODEL.md section 5).

    The test ran from rest at t = -``late_start_s``; the file keeps the samples from the
    test's t = 0 on (``n_dropped`` samples dropped), with ``y_mm`` re-referenced to the
    noise-free Y there. ``state`` is the true state at the first recorded sample in the
    simulation's frame (its Y is ``y_shift_mm`` / 1e3, the value subtracted from y_mm:
    0 but for the centring's miss, `late_start_columns`);
    ``theta0`` the true shaft angle there [rad] (the file's speed column integrates from
    0 there, MODEL.md section 1)."""

    late_start_s: float
    n_dropped: int
    state: State
    theta0: float
    y_shift_mm: float
    rest_position: float
    """Y [m] of the rest state the test started from (chosen so that Y is 0 at the first kept sample)."""


@dataclasses.dataclass(frozen=True)
class RealisticDatasets:
    """The realistic bench files' columns and the record of every defect added.

    ``spikes[name]`` is (sample indices, values added [file units]) of that file's spiked
    channel (`Spikes.column`); ``offsets[name]`` the constant added per column."""

    seed: int
    columns: dict[str, dict[str, np.ndarray]]
    offsets: dict[str, dict[str, float]]
    spikes: dict[str, tuple[np.ndarray, np.ndarray]]
    spike_specs: dict[str, Spikes]
    late_starts: dict[str, LateStart]


REALISTIC_OFFSETS = {"valve_step.csv": {"p_bar": 0.15, "e_mm": 0.01},
                     "sine_force.csv": {"p_bar": -0.1, "e_mm": -0.006}}
"""Constant sensor offsets per trace file and channel, file units (bar, mm)."""

REALISTIC_SPIKES = {"valve_step.csv": Spikes(), "sine_force.csv": Spikes()}
"""Spikes on p_bar in both traces: 0.3 % of samples, 1.5-3 bar, random sign."""

REALISTIC_LATE_START_S = {"sine_force.csv": 0.025}
"""The sine-force trace is recorded from 25 ms into the test."""


CENTRING_TOL_M = 1e-10
"""A late trace's Y at its first kept sample is 0 to within this [m] (`late_start_columns`)."""


def late_start_columns(signal, duration: float, late_start_s: float, params: Params, *,
                       rate: float = 10_000.0, dt: float = GENERATION_DT,
                       centring_passes: int = 8, closed_loop: bool = False,
                       theta0: float = 0.0) -> tuple[dict, LateStart]:
    """Noise-free columns of a trace recorded from ``late_start_s`` into its test.

    The test (``signal`` of time, as `valve_step_signal`) is simulated from rest at
    t = -late_start_s, the samples before t = 0 are dropped (the kept times are those
    of the on-time file, exactly) and y_mm is re-referenced to its value at t = 0.

    The rest position is chosen so that the payload is at Y = 0 at the first kept
    sample (at most ``centring_passes`` secant passes, each a simulation, until the miss
    is below `CENTRING_TOL_M`; 0: rest at Y = 0): Y enters the model through the chamber
    volume V_v(Y) = V0 + S_v (L0/2 + Y), and MODEL.md's Y = 0 at the first sample then
    means the same volume in the file as in the simulation that made it. That matters
    more than the volume's size suggests: through the friction at the payload's velocity
    reversals a 1 um shift of Y(0) moves p_bar by 0.17 noise levels rms (data/'s truth,
    sine 30 ms late), and a 3.2 um miss biased K_leak by 4 standard errors on noise-free
    files (stress set S11). Y(0) moves with the rest position with a slope of 0.95-1.13
    (not 1: the payload's history depends on where it started), hence secant steps, not
    fixed-point ones; the miss left is ``LateStart.y_shift_mm``. ``closed_loop``:
    ``signal``'s first column is Y_ref, re-referenced with y_mm (the loop's error is
    unchanged). ``theta0``: the shaft angle at the test's start [rad].
    """
    t = np.asarray(sample_times(duration, rate, start=late_start_s))
    n_dropped = int(np.flatnonzero(t == 0.0)[0])
    rest_position, previous = 0.0, None
    for k in range(centring_passes + 1):
        cols, traj = _simulated_trace(t, *signal(t), params, dt=dt, rest_position=rest_position,
                                      closed_loop=closed_loop, theta0=theta0)
        miss = float(traj.state.Y[n_dropped])
        if k == centring_passes or abs(miss) <= CENTRING_TOL_M:
            break
        slope = 1.0
        if previous is not None and previous[0] != rest_position:
            slope = (miss - previous[1]) / (rest_position - previous[0])
            slope = slope if 0.5 <= slope <= 2.0 else 1.0  # a secant gone wild: a plain step
        previous = (rest_position, miss)
        rest_position -= miss / slope
    cols = {c: np.array(v[n_dropped:]) for c, v in cols.items()}
    y_shift = float(cols["y_mm"][0])
    cols["y_mm"] = cols["y_mm"] - y_shift
    if closed_loop:
        cols["yref_mm"] = cols["yref_mm"] - y_shift
    state = jax.tree_util.tree_map(lambda a: np.asarray(a[n_dropped]), traj.state)
    theta0 = float(traj.inputs.theta[n_dropped])
    return cols, LateStart(late_start_s, n_dropped, state, theta0, y_shift, rest_position)


def add_offsets(columns: dict[str, np.ndarray], offsets: Mapping[str, float]) -> dict[str, np.ndarray]:
    """A copy with the constant ``offsets[c]`` added to each column c (file units)."""
    out = dict(columns)
    for c, value in offsets.items():
        out[c] = out[c] + value
    return out


def add_spikes(columns: dict[str, np.ndarray], spikes: Spikes, rng: np.random.Generator):
    """(a copy with isolated spikes on ``spikes.column``, the spiked sample indices
    (sorted), the values added there)."""
    values = columns[spikes.column]
    n = values.shape[0]
    count = max(1, int(round(spikes.fraction * n)))
    where = np.sort(rng.choice(n, size=count, replace=False))
    added = rng.uniform(spikes.low, spikes.high, size=count) * rng.choice([-1.0, 1.0], size=count)
    out = dict(columns)
    out[spikes.column] = values.copy()
    out[spikes.column][where] += added
    return out, where, added


def realistic_datasets(seed: int = 2026, *, params: Params | None = None,
                       offsets: Mapping[str, Mapping[str, float]] = REALISTIC_OFFSETS,
                       spikes: Mapping[str, Spikes] = REALISTIC_SPIKES,
                       late_start_s: Mapping[str, float] = REALISTIC_LATE_START_S,
                       noise: Mapping[str, float] = NOISE, durations: Mapping[str, float] | None = None,
                       dt: float = GENERATION_DT, rates: Mapping[str, float] | None = None,
                       phases: Mapping[str, float] | None = None, closed_loop: bool = False) -> RealisticDatasets:
    """The four experiments of `SCENARIOS` as a real bench records them (issue 13).

    Each file is made as `SCENARIOS` makes it (true values `TRUE_VALUES` unless
    ``params``), and its noise is drawn from ``default_rng(seed)`` in the same order, so
    with the same seed every on-time file carries exactly the noise of data/. Then, per
    trace file: a late start (``late_start_s[name]`` seconds, `late_start_columns`; the
    noise is drawn after the cut, so it too equals data/'s), constant sensor offsets
    (``offsets[name]``), and isolated spikes (``spikes[name]``, drawn from a second
    generator, ``default_rng([seed, 13])``, so the defects never shift the noise).

    Args:
      durations: trace file name -> duration [s], to make short variants (tests);
        default `TRACE_SIGNALS`'s.
      dt: integration step of the generation [s].
      rates: trace file name -> sampling rate [Hz] (stress sets, issue 24); default 10 kHz.
      phases: trace file name -> the shaft angle at the test's start [rad] (default 0; a
        bench without an encoder index: unknown to the fit, MODEL.md section 5).
      closed_loop: add the closed-loop traces of `CLOSED_LOOP_SIGNALS` (after the others,
        so the others' noise is unchanged); the mappings above may name them.

    Returns:
      A `RealisticDatasets`: the columns and the record of every defect.
    """
    params = Params().replace(**TRUE_VALUES) if params is None else params
    traces = {**TRACE_SIGNALS, **(CLOSED_LOOP_SIGNALS if closed_loop else {})}
    unknown = (set(offsets) | set(spikes) | set(late_start_s) | set(durations or {})
               | set(rates or {}) | set(phases or {})) - set(traces)
    if unknown:
        raise ValueError(f"defects are for the trace files {sorted(traces)}; got {sorted(unknown)}")
    noise_rng, defect_rng = np.random.default_rng(seed), np.random.default_rng([seed, 13])
    columns, late, spiked = {}, {}, {}
    makers = {**SCENARIOS, **{name: None for name in traces if name not in SCENARIOS}}
    for name, make in makers.items():
        if name not in traces:
            cols = make(params)
        else:
            signal, duration = traces[name]
            duration = (durations or {}).get(name, duration)
            rate = (rates or {}).get(name, 10_000.0)
            loop, theta0 = name in CLOSED_LOOP_SIGNALS, float((phases or {}).get(name, 0.0))
            if late_start_s.get(name, 0.0) > 0.0:
                cols, late[name] = late_start_columns(signal, duration, late_start_s[name], params, dt=dt,
                                                      rate=rate, closed_loop=loop, theta0=theta0)
            else:
                t = sample_times(duration, rate)
                cols = _simulated_trace(t, *signal(t), params, dt=dt, closed_loop=loop, theta0=theta0)[0]
        cols = add_offsets(add_noise(cols, dict(noise), noise_rng), offsets.get(name, {}))
        if name in spikes:
            cols, where, added = add_spikes(cols, spikes[name], defect_rng)
            spiked[name] = (where, added)
        columns[name] = cols
    return RealisticDatasets(seed, columns, {k: dict(v) for k, v in offsets.items()}, spiked,
                             dict(spikes), late)


def realistic_readme(data: RealisticDatasets) -> str:
    """The README of data/realistic/: exactly what was added to which file and sample."""
    lines = [
        "# data/realistic/: SYNTHETIC bench files with a real bench's defects (issue 13)",
        "",
        "**These files are not bench measurements.** They were made by",
        f"`experiments/make_synthetic_data.py --realistic` (seed {data.seed}), with",
        "`identification.data.synthetic.realistic_datasets`: the four experiments of `data/`, simulated",
        "with the same true values (`data/README.md`) at the same step (2.5e-6 s), with the same",
        "white noise (the same draws: seed, order and sizes are those of `data/`), and then the",
        "defects of MODEL.md section 5's last paragraph, listed below. There is no other departure",
        "from `data/`: the steady flow curves are `data/`'s values, and `valve_step.csv` is",
        "`data/valve_step.csv` plus its offsets and spikes, up to the last digits (the files of `data/`",
        "were made by an earlier version of the integrator; today's differs from it by ~1e-8 in file",
        "units, far below the noise).",
        "",
        "Sample numbers count from 0 at the first data row (file line = sample + 3: one comment",
        "line and the header come first).",
        "",
        "## Constant sensor offsets (per file, added to every sample)",
        "",
        "| file | column | offset (file units) |",
        "|---|---|---|",
    ]
    for name, offs in data.offsets.items():
        lines += [f"| `{name}` | `{c}` | {v:+g} |" for c, v in offs.items()]
    lines += ["", "## Isolated spikes", ""]
    for name, (where, added) in data.spikes.items():
        spec = data.spike_specs[name]
        t = data.columns[name]["time_s"]
        lines += [f"`{name}`, column `{spec.column}`: {where.size} of {t.size} samples ({spec.fraction:.1%} "
                  f"asked), magnitude uniform in [{spec.low:g}, {spec.high:g}] (file units), random sign.", "",
                  "| sample | time_s | added |", "|---|---|---|"]
        lines += [f"| {i} | {t[i]:.4f} | {v:+.4f} |" for i, v in zip(where, added)]
        lines.append("")
    lines += _late_start_readme(data)
    lines += ["## Regenerate", "",
              "    python experiments/make_synthetic_data.py --realistic --out data/realistic --overwrite", ""]
    return "\n".join(lines)


def _late_start_readme(data: RealisticDatasets) -> list[str]:
    lines = ["## Recordings that start after the test began", ""]
    for name, late in data.late_starts.items():
        s = late.state
        lines += [
            f"`{name}`: the test ran from rest at t = -{late.late_start_s * 1e3:g} ms (MODEL.md section 5's "
            f"rest state there); the first {late.n_dropped} samples were dropped, so the file starts at the "
            "test's t = 0 with the same time column, inputs and noise draws as `data/`'s file.",
            "",
            f"The test's rest position was Y = {late.rest_position * 1e3:+.6f} mm, chosen so that the payload "
            "is at Y = 0 at the first kept sample: Y enters the model through the chamber volume "
            "V_v(Y) = V0 + S_v (L0/2 + Y), so with MODEL.md's Y = 0 at the first sample a fit simulates the "
            "file with the volume that made it (starting at Y = 0 instead would leave a hidden model error "
            "of ~1 % in V_v). `y_mm` was then re-referenced to the noise-free Y at the first kept sample, "
            f"the centring's miss of {late.y_shift_mm:.3g} mm (before the noise was added).",
            "",
            "True state at the first sample (the fit's nuisance quantities):",
            "",
            "| E [m] | dE [m/s] | phi [Pa] | Y [m] | dY [m/s] | P_v [Pa] | z [m s] | theta0 [rad] |",
            "|---|---|---|---|---|---|---|---|",
            "| " + " | ".join(f"{float(getattr(s, k)):.9g}" for k in ("E", "dE", "phi", "Y", "dY", "P_v", "z"))
            + f" | {late.theta0:.9f} |",
            "",
            f"theta0 = {late.theta0:.6f} rad = {late.theta0 / (2 * math.pi):.4f} revolutions "
            f"({math.remainder(late.theta0, 2 * math.pi):+.6f} rad modulo 2 pi): the file's speed column "
            "integrates the shaft angle from 0 at its first sample (MODEL.md section 1), the bench's did not.",
            "",
        ]
    return lines


# --- the bench, round 2 (issue 26): sensor lag, a measured speed, quantisation, an encoder ---

@dataclasses.dataclass(frozen=True)
class BenchDefects2:
    """A real bench's defects of issue 26 (MODEL.md section 5), as `realistic2_datasets` adds them.

    The simulation that makes a trace runs on a grid ``oversample`` times finer than the
    file (the file's inputs interpolated linearly onto it, as the fit reads them), so that
    the sensor lag and the speed ripple act on the model's continuous output, not on the
    fit's own piecewise-linear convention (no inverse crime)."""

    lag_s: Mapping[str, float] = dataclasses.field(default_factory=lambda: {"p_bar": 3e-4})
    """First-order lag tau [s] per channel (a transducer with its anti-alias filter)."""
    ripple: float = 0.005
    """Relative amplitude of the true speed's ripple, once a revolution."""
    speed_noise_rpm: float = 3.0
    """White noise on the logged speed column [rpm] (the speed sensor)."""
    quantum: Mapping[str, float] = dataclasses.field(
        default_factory=lambda: {"p_bar": 0.005, "e_mm": 0.0005, "y_mm": 0.001})
    """ADC step per channel, file units (0.005 bar, 0.5 um, 1 um)."""
    encoder: Mapping[str, float] = dataclasses.field(default_factory=lambda: {"valve_step.csv": 1.1})
    """Trace files that log ``shaft_angle_deg``, and the true shaft angle at their first
    sample [rad] (known from the encoder); the others start at theta = 0."""
    phase: Mapping[str, float] = dataclasses.field(default_factory=lambda: {"sine_force.csv": 4.0})
    """Trace files without an encoder whose shaft is not at theta = 0 at the first sample
    (a bench without an encoder index: the phase is unknown to the fit) [rad]."""
    encoder_quantum_deg: float = 0.1
    oversample: int = 10


def _true_speed(t, rpm: float, ripple: float, theta0: float) -> tuple[np.ndarray, np.ndarray]:
    """(speed [rpm], shaft angle [rad]) of a shaft at ``rpm`` with a ripple once a
    revolution: omega = omega0 (1 + ripple sin(theta)), theta integrated exactly for the
    nominal speed and to first order in the ripple (the ripple's own phase drift, ~ripple
    rad, is below any effect here)."""
    w0 = rpm * RPM
    nominal = theta0 + w0 * t
    theta = nominal + ripple * (np.cos(theta0) - np.cos(nominal))
    return rpm * (1.0 + ripple * np.sin(nominal)), theta


def bench2_trace_columns(signal, duration: float, params: Params, defects: BenchDefects2, theta0: float,
                         rng: np.random.Generator, *, rate: float = 10_000.0, dt: float = GENERATION_DT,
                         noise: Mapping[str, float] = NOISE, encoder: bool = False) -> dict[str, np.ndarray]:
    """A trace as the bench of issue 26 records it (see `BenchDefects2`)."""
    t = sample_times(duration, rate)
    x_mm, fc_N, rpm = (np.broadcast_to(np.asarray(a, float), t.shape) for a in signal(t))
    fine = sample_times(duration, rate * defects.oversample)
    speed_fine, theta_fine = _true_speed(fine, float(rpm[0]), defects.ripple, theta0)
    u = PiecewiseLinearInputs.open_loop(jnp.asarray(fine), jnp.asarray(np.interp(fine, t, x_mm)) * 1e-3,
                                        jnp.asarray(np.interp(fine, t, fc_N)), jnp.asarray(speed_fine) * RPM)
    traj = simulate(u.with_measured_angle(theta_fine), params, dt=dt).check_finite()
    model = {"y_mm": np.asarray(traj.state.Y) * 1e3, "p_bar": np.asarray(traj.state.P_v) / 1e5,
             "e_mm": np.asarray(traj.state.E) * 1e3}
    for c, tau in defects.lag_s.items():
        model[c] = np.asarray(first_order_lag(jnp.asarray(fine), jnp.asarray(model[c]), tau))
    step = defects.oversample
    cols = {"time_s": t, "x_mm": x_mm, "fc_N": fc_N,
            "speed_rpm": speed_fine[::step] + rng.normal(0.0, defects.speed_noise_rpm, t.shape)}
    for c in ("y_mm", "p_bar", "e_mm"):
        v = model[c][::step] + rng.normal(0.0, noise[c], t.shape)
        q = defects.quantum.get(c, 0.0)
        cols[c] = np.round(v / q) * q if q > 0 else v
    if encoder:
        deg = np.rad2deg(theta_fine[::step])
        cols["shaft_angle_deg"] = np.mod(np.round(deg / defects.encoder_quantum_deg) * defects.encoder_quantum_deg,
                                         360.0)
    return cols


def realistic2_datasets(seed: int = 2026, *, params: Params | None = None,
                        defects: BenchDefects2 = BenchDefects2(),
                        durations: Mapping[str, float] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """data/'s four experiments as the bench of issue 26 records them: the steady curves as
    data/ makes them (their speed is a set point), each trace at 10 kHz from rest with the
    defects of ``defects`` (noise from ``default_rng([seed, 26])``)."""
    params = Params().replace(**TRUE_VALUES) if params is None else params
    rng = np.random.default_rng([seed, 26])
    out = {}
    for name, make in SCENARIOS.items():
        if name not in TRACE_SIGNALS:
            out[name] = add_noise(make(params), {"flow_lpm": NOISE["flow_lpm"]}, rng)
            continue
        signal, duration = TRACE_SIGNALS[name]
        out[name] = bench2_trace_columns(signal, (durations or {}).get(name, duration), params, defects,
                                         defects.encoder.get(name, defects.phase.get(name, 0.0)), rng,
                                         encoder=name in defects.encoder)
    return out


def realistic2_readme(seed: int, defects: BenchDefects2) -> str:
    """The README of data/realistic2/: what was added, and how."""
    lags = ", ".join(f"`{c}` {tau * 1e3:g} ms" for c, tau in defects.lag_s.items())
    quanta = ", ".join(f"`{c}` {q:g}" for c, q in defects.quantum.items())
    enc = ", ".join(f"`{n}` (true shaft angle {th:g} rad at its first sample)" for n, th in defects.encoder.items())
    return "\n".join([
        "# data/realistic2/: SYNTHETIC bench files with a real bench's defects, round 2 (issue 26)", "",
        "**These files are not bench measurements.** They were made by",
        f"`experiments/make_synthetic_data.py --realistic2` (seed {seed}) with",
        "`identification.data.synthetic.realistic2_datasets`: data/'s four experiments with data/'s true",
        "values (`data/README.md`) and noise levels, the steady curves as data/ makes them (new draws),",
        "and each trace at 10 kHz from rest with these defects:", "",
        f"* a first-order sensor lag (MODEL.md section 5): {lags};",
        f"* the true shaft speed rippling by {defects.ripple:.1%} once a revolution, and the logged",
        f"  `speed_rpm` that speed plus white noise of {defects.speed_noise_rpm:g} rpm;",
        f"* ADC quantisation (file units): {quanta}, after the white noise;",
        f"* an encoder column `shaft_angle_deg` (0.1 deg steps, wrapped at 360) on {enc or 'no trace'};",
        "  " + (", ".join(f"`{n}` has no encoder and its shaft at {th:g} rad at its first sample (a bench "
                          "without an encoder index: the fit does not know it)" for n, th in defects.phase.items())
                or "the other traces start at theta = 0 (MODEL.md section 1)") + ".", "",
        f"Each trace was simulated on a grid {defects.oversample} times finer than the file (step 2.5e-6 s),",
        "its inputs the file's x_mm and fc_N interpolated linearly (as a fit reads them) and the true",
        "rippling speed; the lag acted on that fine output (the exact filter `ieha_jax.first_order_lag`),",
        "and the file keeps every tenth sample. So the lag and the ripple act on the model's continuous",
        "output, not on the fit's piecewise-linear reading of it.", "",
        "## Regenerate", "",
        "    python experiments/make_synthetic_data.py --realistic2 --out data/realistic2 --overwrite", ""])

"""From a measurement file to a prediction of its measured columns (issue 3, item 2).

Each loaded dataset becomes an `Experiment`: a pure function from `Params` to the
predicted values of the file's measured channels (SI), beside the measured values.

* Steady flow curves predict ``flow_lpm`` through MODEL.md's steady delivered flow
  (section 3, "Micro-pump delivered flow"): with the barrel held by its closed valve,
  the flow averaged over whole revolutions equals that formula (MODEL.md section 5;
  `ieha_jax.bench` checks it against the simulated bench).
* Transient and closed-loop traces predict ``y_mm``, ``p_bar`` and ``e_mm`` with the
  `lax.scan` simulator from MODEL.md's rest state at the first sample, with a step no
  larger than ``dt`` (finer than the file's sampling).

`predict_all` predicts many experiments at once: all traces of one dt and method, open
and closed loop, whatever their sampling rates, run through one
`ieha_jax.simulate_sequence` (each with its own sub-steps per sample), so that a fit
traces and compiles one simulation loop for all of them instead of one per file or per
kind (measured on data/: docs/benchmarks.md).

The input signals are data, not constants of a compiled program (issue 15): every
`Experiment` carries them as a pytree (``inputs``) beside a prediction from
(params, inputs), and `predict_all` takes them as an argument. A fit's compiled
residual function then depends on the files' shapes and static choices only, so files
of the same kinds and lengths with other input signals reuse it (in-process and from
JAX's persistent compilation cache).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from ieha_jax import (Params, PiecewiseLinearInputs, delivered_flow, simulate, simulate_sequence,
                      substeps_for)

from .csv_table import DataError
from .measured_inputs import handled_speed

FIT_DT = 5e-6
"""Default simulation step of a fit [s]: keeps the simulation error near 1e-5 of range
(at 1e-5 s it reaches 5e-4 on valve openings), far below a bench's noise."""

CHANNEL_SI = {"flow_lpm": 1.0 / 60000.0, "y_mm": 1e-3, "p_bar": 1e5, "e_mm": 1e-3}
"""SI value of one file unit of each measured channel."""

CHANNEL_LABEL = {"flow_lpm": "flow [L/min]", "y_mm": "Y [mm]", "p_bar": "P_v [bar]", "e_mm": "E [mm]"}

STEADY_PARAMS = ("K_leak", "omega_c", "K_t", "n_fill")
"""What a steady flow curve informs: its leakage and fill, and their variants (MODEL.md
section 6: `turbulent_leak`, `fill_exponent`)."""
"""The unknowns that MODEL.md's steady delivered flow depends on."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One measurement file as a prediction problem.

    ``predict(params)`` returns {channel: SI array} for the channels in ``measured``;
    it is ``predict_from(params, inputs)``, the same prediction with the input signals
    as an argument (traceable: `predict_all` passes them into a compiled program).
    ``informs`` lists the unknown parameters the experiment's model depends on.
    ``measured`` has NaN at a channel's missing samples (`gaps`); the prediction covers
    every sample, and the fit compares the samples present (`fit.objective`).
    """

    name: str
    kind: str
    measured: dict[str, np.ndarray]
    predict: Callable[[Params], dict[str, Any]]
    informs: tuple[str, ...]
    x: np.ndarray
    """Abscissa for plots: time [s] of a trace, or the row index of a steady curve."""
    dataset: Any = None
    simulation: "TraceSimulation | None" = None
    """How a trace is simulated (None for a steady curve): lets `predict_all` run
    all traces of one dt and method together."""
    inputs: Any = None
    """The input signals as a pytree of arrays: a trace's `PiecewiseLinearInputs`, a steady
    curve's {"speed", "pressure", "eccentricity"} (SI)."""
    predict_from: Callable[[Params, Any], dict[str, Any]] | None = None
    """``predict`` with the input signals as an argument (a pytree like ``inputs``)."""
    speed_handling: Any = None
    """A trace's `measured_inputs.SpeedHandling`: what was done to its noisy speed column
    (None for a steady curve)."""


@dataclasses.dataclass(frozen=True)
class TraceSimulation:
    """The simulation behind a trace experiment: its inputs, step and method."""

    inputs: Any
    dt: float
    method: str
    channels: tuple[str, ...]

    @property
    def group(self) -> tuple:
        """Traces with equal groups share one `simulate_sequence`: the same dt and method
        (the loop kind and the sub-steps per sample may differ: each trace steps as it
        would alone, `n_substeps`)."""
        return (self.dt, self.method)

    @property
    def n_substeps(self) -> int:
        """Sub-steps per sample, from the file's own (concrete) sample times: a compiled
        program that takes the signals as arguments cannot derive it from traced ones."""
        return substeps_for(self.inputs.t, self.dt)

    def predictions(self, traj) -> dict:
        return {c: getattr(traj.state, _STATE_OF_CHANNEL[c]) for c in self.channels}


def steady_experiment(curve) -> Experiment:
    """A steady flow curve: predicted flow = delivered_flow(E, P, omega) per row."""
    inputs = {"speed": jnp.asarray(curve.speed), "pressure": jnp.asarray(curve.pressure),
              "eccentricity": jnp.asarray(curve.eccentricity)}

    def predict_from(params: Params, signals):
        return {"flow_lpm": delivered_flow(signals["eccentricity"], signals["pressure"], signals["speed"], params)}

    return Experiment(
        name=str(curve.path), kind="steady", measured={"flow_lpm": np.asarray(curve.flow)},
        predict=lambda params: predict_from(params, inputs), informs=STEADY_PARAMS,
        x=np.arange(len(curve.flow)), dataset=curve, inputs=inputs, predict_from=predict_from)


_STATE_OF_CHANNEL = {"y_mm": "Y", "p_bar": "P_v", "e_mm": "E"}

MAX_SAMPLE_INTERVAL_S = 0.01
"""A trace sampled more sparsely than this (its median interval) is refused for a fit,
a validation or a design: the model's transients (the valve and the pressures, within
milliseconds; the position loop within tens) fall between its samples, which cannot
inform them, while every interval is simulated in steps of ``dt`` (at `FIT_DT`, 2,000 an
interval here). Measured: a 10 s trace of 10 samples at rest (1 Hz) beside data/'s
flow curve took 6.5 s an iteration (1.8e6 steps) and had not ended after 36 iterations
(250 s), its shaft angle and the friction undetermined by anything in it."""


def check_sampling(trace, *, max_interval_s: float = MAX_SAMPLE_INTERVAL_S) -> None:
    """`DataError` for a trace whose median sample interval exceeds ``max_interval_s``."""
    t = np.asarray(trace.t, float)
    if t.size < 2:
        return
    median = float(np.median(np.diff(t)))
    if median > max_interval_s:
        raise DataError(trace.path, f"sampled every {median:.3g} s (the median interval), more sparsely than "
                                    f"every {max_interval_s:g} s: the model's transients (milliseconds) fall "
                                    "between the samples, which cannot inform them; record a transient at "
                                    f"{1 / max_interval_s:g} Hz or faster, or give steady states as a steady "
                                    "flow curve (speed_rpm, pressure_bar, eccentricity_mm, flow_lpm)", column="time_s")


STILL_POSITION_CHANNELS = ("y_mm", "e_mm")
"""The channels `check_positions_move` looks at: MODEL.md moves the barrel (E) towards
the spool whenever the valve opens, and the rod (Y) with the pump's flow."""

STILL_MOVE_M = 1e-4
"""`check_positions_move` refuses a channel that never changes where the model, at the
fit's starting parameters, moves it by more than this [m] (0.1 mm: ten steps of a
sensor read to 0.01 mm, so that a coarse reading that stays in one step is not taken for
a stuck sensor). Below it a still reading can be the truth: in the 40-row valve step of
tests/data/odd/short_step_row_dropped.csv the model moves the rod by 0.019 mm, and a fit
holds it still to round-off; in still_rod_valve_sine.csv, by 0.76 mm."""


def check_positions_move(experiment: "Experiment", params: Params) -> None:
    """`DataError` for a trace whose measured ``y_mm`` or ``e_mm`` has one value at every
    sample present while the model at ``params`` moves it by more than `STILL_MOVE_M`: a
    stuck or disconnected sensor, or a column written as a constant. The model could only
    misfit the channel, and with no scatter in it the channel's noise level is its floor:
    a 5 s trace at 10 kHz with y_mm at 0 while x_mm swings +-0.1 mm ran its first fit to
    the 60-iteration cap (285 s), at a cost still falling by 1e-6 an iteration toward a
    closed valve, and then into the fallback (over 15 minutes in all)."""
    still = []
    for c in STILL_POSITION_CHANNELS:
        values = np.asarray(experiment.measured.get(c, ()), float)
        values = values[np.isfinite(values)]
        if values.size >= 2 and np.ptp(values) == 0.0:
            still.append((c, float(values[0]), values.size))
    if not still or experiment.simulation is None:
        return
    predicted = experiment.predict(params)  # one simulation, only for a channel that never moves
    for c, value, n in still:
        moves = float(np.ptp(np.asarray(predicted[c], float)))
        if moves > STILL_MOVE_M:
            raise DataError(experiment.name, f"{c} is {value / CHANNEL_SI[c]:.6g} mm at all {n} samples, while "
                                             f"the model moves {'Y' if c == 'y_mm' else 'E'} by {moves * 1e3:.3g} "
                                             "mm over this trace at the fit's starting parameters: a stuck or "
                                             "disconnected sensor? The model can only misfit this channel; "
                                             "check the sensor, or leave the column out", column=c)


def trace_experiment(trace, *, dt: float = FIT_DT, method: str = "sdirk2") -> Experiment:
    """A transient or closed-loop trace predicted by the simulator from rest, its speed
    column as `measured_inputs.handled_speed` reads it (a set point as is; a noisy column
    smoothed or, constant within its noise, its mean); `check_sampling`'s `DataError` for
    a trace sampled too sparsely to inform the model."""
    check_sampling(trace)
    omega, handling = handled_speed(np.asarray(trace.t), np.asarray(trace.omega))
    inputs = (trace if handling.action == "as is" else dataclasses.replace(trace, omega=omega)).inputs()
    channels = [c for c in _STATE_OF_CHANNEL if c in trace.measured]
    if not channels:
        raise ValueError(f"{trace.path}: a trace needs at least one measured column (y_mm, p_bar, e_mm)")

    sim = TraceSimulation(inputs, dt, method, tuple(channels))

    n_substeps = sim.n_substeps

    def predict_from(params: Params, signals):
        return sim.predictions(simulate(signals, params, dt=dt, method=method, n_substeps=n_substeps))

    from ieha_jax import UNKNOWN_PARAMS, VARIANT_PARAM_NAMES

    return Experiment(
        name=str(trace.path), kind="closed_loop" if trace.closed_loop else "transient",
        measured={c: np.asarray(trace.measured[c]) for c in channels},
        predict=lambda params: predict_from(params, inputs), informs=(*UNKNOWN_PARAMS, *VARIANT_PARAM_NAMES),
        x=np.asarray(trace.t), dataset=trace, simulation=sim, inputs=inputs, predict_from=predict_from,
        speed_handling=handling)


def make_experiment(dataset, *, dt: float = FIT_DT, method: str = "sdirk2") -> Experiment:
    """The `Experiment` of a loaded dataset (`identification.data`)."""
    if dataset.kind == "steady":
        return steady_experiment(dataset)
    return trace_experiment(dataset, dt=dt, method=method)


def _shifted(inputs, initial):
    """A trace's inputs with its nuisance shaft angle (and speed offset, where given third)."""
    out = inputs.with_initial_angle(initial[1])
    return out.with_speed_offset(initial[2]) if len(initial) > 2 else out


def experiment_inputs(experiments) -> tuple:
    """The input signals of the experiments (a pytree: the ``inputs`` of `predict_all`)."""
    return tuple(e.inputs for e in experiments)


SKIPPED_SUBSTEPS_LIMIT = 1_000_000
"""Skipped sub-step slots a shared loop may carry before its traces are split (`loop_groups`)."""


def loop_groups(n_substeps, segments, members) -> list[list]:
    """``members`` (traces of one dt and method) split into the loops they run in.

    One loop steps every segment through max(n_i) sub-step slots, the ones beyond a
    trace's own n_i skipped by a `lax.cond` (`ieha_jax.simulate_sequence`). A skipped slot
    costs ~85 ns of a Jacobian pass (6 tangents, 2-core machine) against ~1-3 us for a real
    sub-step, and every extra loop ~3-4 s of compile: 10 kHz and 100 Hz traces in one loop
    ran 2.2x slower than apart, 5, 10 and 2 kHz ones faster together. So traces stay in one
    loop unless it would skip more than 10 times its real sub-steps and more than
    `SKIPPED_SUBSTEPS_LIMIT` slots; then the finest-stepped traces are peeled off into
    loops of their own (greedily, largest n_i first). Within a loop the members keep
    their order."""
    order = sorted(range(len(members)), key=lambda k: (-n_substeps[k], k))
    loops: list[list[int]] = []
    for k in order:
        if loops:
            trial = loops[-1] + [k]
            real = sum(segments[j] * n_substeps[j] for j in trial)
            skipped = sum(segments[j] for j in trial) * n_substeps[trial[0]] - real
            if skipped <= max(10 * real, SKIPPED_SUBSTEPS_LIMIT):
                loops[-1] = trial
                continue
        loops.append([k])
    return [[members[j] for j in sorted(loop)] for loop in loops]


def predict_all(experiments, params: Params, initial: dict | None = None, inputs=None) -> list[dict]:
    """``[e.predict(params) for e in experiments]``, with the traces of each group
    (`TraceSimulation.group`: dt and method) simulated together by one
    `simulate_sequence`, open and closed loop at their own sub-steps per sample: one
    traced and compiled loop for the group (unless their sampling rates differ so much that
    one loop would mostly skip, `loop_groups`); the predictions are those of `simulate` alone.

    ``initial``: {experiment index: (State or None (rest), theta0[, speed offset])} for
    traces that start from a given state, shaft angle (and speed offset [rad/s],
    `PiecewiseLinearInputs.with_speed_offset`) instead of rest at theta0 = 0 (a fit's
    nuisance coordinates; traceable).
    ``inputs``: the experiments' input signals (`experiment_inputs`; by default their
    own), traceable: under `jit` they are arguments of the program, not constants."""
    initial = initial or {}
    inputs = experiment_inputs(experiments) if inputs is None else tuple(inputs)
    out: list[Any] = [None] * len(experiments)
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(experiments):
        if e.simulation is None or not isinstance(e.simulation.inputs, PiecewiseLinearInputs):
            out[i] = e.predict(params) if e.predict_from is None else e.predict_from(params, inputs[i])
        else:
            groups.setdefault(e.simulation.group, []).append(i)
    loops = [(key, loop) for key, members in groups.items()
             for loop in loop_groups([experiments[i].simulation.n_substeps for i in members],
                                     [experiments[i].simulation.inputs.t.shape[0] - 1 for i in members],
                                     members)]
    for (dt, method), members in loops:
        sims = [experiments[i].simulation for i in members]
        signals = [inputs[i] if i not in initial else _shifted(inputs[i], initial[i]) for i in members]
        states = [initial[i][0] if i in initial else None for i in members] if initial else None
        trajs = simulate_sequence(signals, params, dt=dt, method=method, initial_states=states,
                                  n_substeps=[s.n_substeps for s in sims])
        for i, s, traj in zip(members, sims, trajs):
            out[i] = s.predictions(traj)
    return out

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

`predict_all` predicts many experiments at once: traces of one kind (open or closed
loop, the same number of sub-steps per sample, dt and method) run through one
`ieha_jax.simulate_sequence`, so that a fit traces and compiles one simulation loop
for all of them instead of one per file (measured on data/: see the README).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from ieha_jax import (Params, PiecewiseLinearInputs, delivered_flow, simulate, simulate_sequence,
                      substeps_for)

FIT_DT = 5e-6
"""Default simulation step of a fit [s]: keeps the simulation error near 1e-5 of range
(at 1e-5 s it reaches 5e-4 on valve openings), far below a bench's noise."""

CHANNEL_SI = {"flow_lpm": 1.0 / 60000.0, "y_mm": 1e-3, "p_bar": 1e5, "e_mm": 1e-3}
"""SI value of one file unit of each measured channel."""

CHANNEL_LABEL = {"flow_lpm": "flow [L/min]", "y_mm": "Y [mm]", "p_bar": "P_v [bar]", "e_mm": "E [mm]"}

STEADY_PARAMS = ("K_leak", "omega_c")
"""The unknowns that MODEL.md's steady delivered flow depends on."""


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One measurement file as a prediction problem.

    ``predict(params)`` returns {channel: SI array} for the channels in ``measured``.
    ``informs`` lists the unknown parameters the experiment's model depends on.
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
    traces of one kind together."""


@dataclasses.dataclass(frozen=True)
class TraceSimulation:
    """The simulation behind a trace experiment: its inputs, step and method."""

    inputs: Any
    dt: float
    method: str
    channels: tuple[str, ...]

    @property
    def group(self) -> tuple:
        """Traces with equal groups can share one `simulate_sequence`: same loop kind,
        same sub-steps per sample (so each steps exactly as it would alone), dt and method."""
        return (bool(self.inputs.closed_loop), substeps_for(self.inputs.t, self.dt), self.dt, self.method)

    def predictions(self, traj) -> dict:
        return {c: getattr(traj.state, _STATE_OF_CHANNEL[c]) for c in self.channels}


def steady_experiment(curve) -> Experiment:
    """A steady flow curve: predicted flow = delivered_flow(E, P, omega) per row."""
    speed = jnp.asarray(curve.speed)
    pressure = jnp.asarray(curve.pressure)
    ecc = jnp.asarray(curve.eccentricity)

    def predict(params: Params):
        return {"flow_lpm": delivered_flow(ecc, pressure, speed, params)}

    return Experiment(
        name=str(curve.path), kind="steady", measured={"flow_lpm": np.asarray(curve.flow)},
        predict=predict, informs=STEADY_PARAMS, x=np.arange(len(curve.flow)), dataset=curve)


_STATE_OF_CHANNEL = {"y_mm": "Y", "p_bar": "P_v", "e_mm": "E"}


def trace_experiment(trace, *, dt: float = FIT_DT, method: str = "sdirk2") -> Experiment:
    """A transient or closed-loop trace predicted by the simulator from rest."""
    inputs = trace.inputs()
    channels = [c for c in _STATE_OF_CHANNEL if c in trace.measured]
    if not channels:
        raise ValueError(f"{trace.path}: a trace needs at least one measured column (y_mm, p_bar, e_mm)")

    sim = TraceSimulation(inputs, dt, method, tuple(channels))

    def predict(params: Params):
        return sim.predictions(simulate(inputs, params, dt=dt, method=method))

    from ieha_jax import UNKNOWN_PARAMS

    return Experiment(
        name=str(trace.path), kind="closed_loop" if trace.closed_loop else "transient",
        measured={c: np.asarray(trace.measured[c]) for c in channels}, predict=predict,
        informs=tuple(UNKNOWN_PARAMS), x=np.asarray(trace.t), dataset=trace, simulation=sim)


def make_experiment(dataset, *, dt: float = FIT_DT, method: str = "sdirk2") -> Experiment:
    """The `Experiment` of a loaded dataset (`identification.data`)."""
    if dataset.kind == "steady":
        return steady_experiment(dataset)
    return trace_experiment(dataset, dt=dt, method=method)


def predict_all(experiments, params: Params, initial: dict | None = None) -> list[dict]:
    """``[e.predict(params) for e in experiments]``, with the traces of each group
    (`TraceSimulation.group`) simulated together by one `simulate_sequence`: one traced
    and compiled loop for the group; the predictions are those of `simulate` alone.

    ``initial``: {experiment index: (State, theta0)} for traces that start from a given
    state and shaft angle instead of rest (a fit's nuisance coordinates; traceable)."""
    initial = initial or {}
    out: list[Any] = [None] * len(experiments)
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(experiments):
        if e.simulation is None or not isinstance(e.simulation.inputs, PiecewiseLinearInputs):
            out[i] = e.predict(params)
        else:
            groups.setdefault(e.simulation.group, []).append(i)
    for (_, _, dt, method), members in groups.items():
        sims = [experiments[i].simulation for i in members]
        signals = [s.inputs if i not in initial else s.inputs.with_initial_angle(initial[i][1])
                   for i, s in zip(members, sims)]
        states = [initial[i][0] if i in initial else None for i in members] if initial else None
        trajs = simulate_sequence(signals, params, dt=dt, method=method, initial_states=states)
        for i, s, traj in zip(members, sims, trajs):
            out[i] = s.predictions(traj)
    return out

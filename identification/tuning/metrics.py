"""Step-response metrics of a simulated (or any sampled) response, in SI units.

Plain numpy on the recorded samples (no gradients): `first_crossing` (interpolated),
`step_metrics` (rise time, settling time, overshoot...), `disturbance_metrics` (the
response to the force step), `trajectory_metrics` (both, of a closed-loop `Trajectory`
of a `StepScenario`), and `METRIC_UNITS`, the units of their keys and of
`travel_bounds`'.
"""

from __future__ import annotations

import math

import numpy as np

from .scenario import StepScenario


METRIC_UNITS = {
    "rise_time": "s", "settling_time": "s", "reach_time": "s", "overshoot": "%",
    "steady_state_error": "m", "peak_jerk": "m/s^3", "peak_X": "m",
    "disturbance_peak": "m", "recovery_time": "s",
    "top_speed": "m/s", "min_travel_time": "s", "bang_rise_time": "s", "bang_reach_time": "s",
    "bang_travel_time": "s",
}
"""Units of the keys of `step_metrics`, `disturbance_metrics` and `travel_bounds`."""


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


__all__ = ["METRIC_UNITS", "disturbance_metrics", "first_crossing", "step_metrics", "trajectory_metrics"]

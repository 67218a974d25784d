"""Synthetic measurement files from the model (for `data/`, the tests and benchmarks).

These are *made* measurements: the model of MODEL.md simulated with stated "true"
parameter values, sampled like the seed's bench (10 kHz), plus white Gaussian noise
of stated levels per channel. Columns follow MODEL.md section 5.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ieha_jax import RPM, Params, PiecewiseLinearInputs, delivered_flow, simulate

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
    t = np.asarray(t, float)
    x_mm, fc_N, speed_rpm = (np.broadcast_to(np.asarray(a, float), t.shape) for a in (x_mm, fc_N, speed_rpm))
    maker = PiecewiseLinearInputs.closed_loop if closed_loop else PiecewiseLinearInputs.open_loop
    u = maker(jnp.asarray(t), jnp.asarray(x_mm) * 1e-3, jnp.asarray(fc_N), jnp.asarray(speed_rpm) * RPM)
    traj = simulate(u, params, dt=dt).check_finite()
    cols = {"time_s": t, ("yref_mm" if closed_loop else "x_mm"): x_mm, "fc_N": fc_N, "speed_rpm": speed_rpm,
            "y_mm": np.asarray(traj.state.Y) * 1e3, "p_bar": np.asarray(traj.state.P_v) / 1e5,
            "e_mm": np.asarray(traj.state.E) * 1e3}
    return cols


def add_noise(columns: dict[str, np.ndarray], noise: dict[str, float], rng: np.random.Generator):
    """A copy with N(0, noise[c]^2) added to each measured column c present."""
    out = dict(columns)
    for c, s in noise.items():
        if c in out and s > 0:
            out[c] = out[c] + rng.normal(0.0, s, size=np.shape(out[c]))
    return out


def write_csv(path, columns: dict[str, np.ndarray], *, comment: str | None = None, overwrite=False) -> Path:
    """Write columns as CSV (full float precision), refusing to overwrite unless asked."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    lines = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    lines.append(",".join(names))
    lines += [",".join(repr(float(v)) for v in row) for row in data]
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


def valve_step_columns(params: Params, *, duration=0.05, rate=10_000.0, dt=GENERATION_DT):
    """Fig. 4-like: X steps 0 -> 0.3 mm at 5 ms against a constant 100 N load, 3000 rpm."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    x = np.where(t >= 0.005, 0.3, 0.0)
    return trace_columns(t, x, 100.0, 3000.0, params, dt=dt)


def sine_force_columns(params: Params, *, duration=0.2, rate=10_000.0, dt=GENERATION_DT):
    """Fig. 5: X = 0.5 mm sin(2 pi t / 50 ms), F_c = 40 kg x g sin(2 pi t / 100 ms), 3000 rpm."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    x = 0.5 * np.sin(2 * math.pi * t / 0.05)
    fc = 40.0 * 9.81 * np.sin(2 * math.pi * t / 0.1)
    return trace_columns(t, x, fc, 3000.0, params, dt=dt)


SCENARIOS = {
    "flow_vs_speed.csv": flow_vs_speed_columns,
    "flow_vs_pressure.csv": flow_vs_pressure_columns,
    "valve_step.csv": valve_step_columns,
    "sine_force.csv": sine_force_columns,
}

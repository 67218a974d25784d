"""Input columns that are measurements (issue 26, items 1 and 3).

MODEL.md section 1 treats a trace's inputs as known signals. Two of them are, on a
bench, sensor readings:

* the shaft angle, where an encoder logs it (``shaft_angle_deg``; MODEL.md section 5:
  "theta(t) is that column (piecewise linear, unwrapped), not the integral of omega
  from 0"): `unwrap_shaft_angle` turns a wrapped or unwrapped column into theta [rad];
* the shaft speed ``speed_rpm``, whose noise and ripple feed the pump's flow and, through
  theta, the pistons' force (`speed_noise`, `smoothed_speed`).

Pure functions of numpy arrays; the readers (`csv_files`) turn a failure into a
`csv_files.DataError` with the file, row and column.
"""

from __future__ import annotations

import numpy as np

DEGREE = np.pi / 180.0
"""SI value of one file unit of ``shaft_angle_deg`` [rad]."""

ENCODER_TOLERANCE_DEG = 90.0
"""Largest departure [deg] of one sample interval's encoder increment from the speed
column's (trapezoid) increment: beyond it the unwrapping is ambiguous (the encoder is
sampled too slowly for the speed, or one of the two columns is wrong)."""


def unwrap_shaft_angle(t: np.ndarray, degrees: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, int | None]:
    """theta [rad] from an encoder column [deg], unwrapped, and the index of the first
    sample where it cannot be (None where it can).

    Each increment is taken modulo 360 deg nearest to the increment that the speed
    column predicts (the trapezoid 0.5 (omega_k + omega_k+1) h): a column that wraps at
    360 (or at 180, or not at all) gives one theta, and a bench whose encoder turns more
    than half a revolution between samples is still unwrapped by its speed. An increment
    further than `ENCODER_TOLERANCE_DEG` from the predicted one is refused."""
    deg = np.asarray(degrees, dtype=float)
    predicted = 0.5 * (omega[1:] + omega[:-1]) * np.diff(t) / DEGREE
    raw = np.diff(deg)
    step = raw - 360.0 * np.round((raw - predicted) / 360.0)
    bad = np.flatnonzero(np.abs(step - predicted) > ENCODER_TOLERANCE_DEG)
    theta = (deg[0] + np.concatenate([[0.0], np.cumsum(step)])) * DEGREE
    return theta, (int(bad[0]) + 1 if bad.size else None)

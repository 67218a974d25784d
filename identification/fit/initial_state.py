"""A first guess of the state at a trace's first sample, for recordings that start late.

MODEL.md section 5 starts every trace at rest; a real recording may start after its
test began, so the state at its first sample (E, dE, phi, dY, P_v, z) is a nuisance
quantity of the file that a fit estimates (issue 13). `initial_state_guess` gives the
fit its starting point from the first samples of the measured channels and the model's
own balances (MODEL.md section 3), evaluated at the given parameters:

* E, dE (and ddE) from a quadratic least-squares fit to the first samples of ``e_mm``;
  P_v (and dP_v/dt) from one to ``p_bar``. Each fit leaves out the one sample that fits
  worst, so an isolated spike in the window (MODEL.md section 5) does not move it.
* dY from the actuator chamber's flow balance, (V_v(0)/B) dP_v/dt = Q - S_v dY, with the
  pump's Q at the fitted E and P_v: a pressure slope carries dY ~15x more precisely
  than the slope of ``y_mm`` at the bench's noise levels (data/README.md); without
  ``p_bar`` or ``e_mm``, the slope of ``y_mm``, else 0.
* phi from the barrel's force balance (seed eq. 12 / 36 with damping and end stops):
  2 S_e phi = m_e ddE - S_p P_v cos(theta0) + b_e dE - F_stop.
* z (closed loop) from the PI law at the valve's steady state, the spool where the
  barrel is (X = E): z = (E - k_p (Y_ref(0) - Y(0))) / k_i.
* Y = 0: ``y_mm`` is the displacement from the first sample (MODEL.md section 5).

A channel that is missing falls back on MODEL.md's rest state for what it would give. A
channel with missing samples (issue 38) is fitted on its samples present, the window
counted in those; one with fewer than 6 of them counts as missing.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params, State, delivered_flow, stop_force

from ..data.csv_files import Trace
from ..data.gaps import count_present, present

WINDOW_S = 1.5e-3
"""Span of the first samples fitted for E and P_v [s]: 16 samples at 10 kHz. Over it the
pressure of a moving actuator bends (P_v changes by ~1 bar per ms in data/'s sine test),
so a quadratic still follows it, while the noise on the slope falls as span^-1.5."""

Y_WINDOW_S = 3e-3
"""Span fitted for dY when it comes from ``y_mm`` (the payload's time constant m / b_v is
~15 ms, so a quadratic over 3 ms follows it)."""


def initial_state_guess(trace: Trace, params: Params, *, theta0: float = 0.0,
                        offsets: Mapping[str, float] | None = None,
                        window_s: float = WINDOW_S) -> State:
    """A first guess of the state at the trace's first sample (MODEL.md sections 2, 5).

    Args:
      trace: a transient or closed-loop `Trace` that may start after its test began.
      params: the model parameters the balances are evaluated at (a fit's current values).
      theta0: the shaft angle at the first sample [rad] (unknown unless an encoder is
        logged; it enters phi through the pistons' force S_p P_v cos(theta0)).
      offsets: per measured column (``"p_bar"``, ``"e_mm"``, ``"y_mm"``), a sensor offset
        in SI units to remove first (a fit's current estimate); default none.
      window_s: span of the first samples fitted for E and P_v [s].

    Returns:
      A `State` of float64 numbers, Y = 0.

    Example:
      >>> from identification import load_trace                          # doctest: +SKIP
      >>> s0 = initial_state_guess(load_trace("data/realistic/sine_force.csv"), Params())  # doctest: +SKIP
    """
    p = params
    measured = {c: np.asarray(v, float) - float((offsets or {}).get(c, 0.0)) for c, v in trace.measured.items()
                if count_present(v) >= min(6, len(v))}
    t = np.asarray(trace.t, float) - float(trace.t[0])
    omega0 = float(trace.omega[0])
    if "e_mm" in measured:
        E, dE, ddE = _robust_quadratic(t, measured["e_mm"], window_s)
    else:  # MODEL.md's rest state: the barrel at X(0) (open loop) or centred (closed loop)
        E = 0.0 if trace.closed_loop else float(np.clip(trace.X[0], -p.E_max, p.E_max))
        dE = ddE = 0.0
    if "p_bar" in measured:
        P_v, dP_v, _ = _robust_quadratic(t, measured["p_bar"], window_s)
    else:
        P_v, dP_v = float(trace.F_c[0]) / float(p.S_v), None
    dY = _payload_velocity(t, measured, E, P_v, dP_v, omega0, p, have_e="e_mm" in measured)
    force_stop = float(stop_force(E, dE, p))
    phi = (float(p.m_e) * ddE - float(p.S_p) * P_v * math.cos(theta0) + float(p.b_e) * dE
           - force_stop) / (2.0 * float(p.S_e))
    z = _integrator_state(trace, E, p) if trace.closed_loop else 0.0
    return State(E=E, dE=dE, phi=phi, Y=0.0, dY=dY, P_v=P_v, z=z)


def _payload_velocity(t, measured, E, P_v, dP_v, omega0, p: Params, *, have_e: bool) -> float:
    """dY at the first sample: the chamber's flow balance (MODEL.md section 3, at Y = 0)
    when E and dP_v/dt are measured, else the slope of y_mm, else 0 (rest)."""
    if dP_v is not None and have_e:
        Q = float(delivered_flow(E, P_v, omega0, p))
        compliance = (float(p.V0) + float(p.S_v) * float(p.L0) / 2.0) / float(p.B)
        return (Q - compliance * dP_v) / float(p.S_v)
    if "y_mm" in measured:
        return _robust_quadratic(t, measured["y_mm"], Y_WINDOW_S)[1]
    return 0.0


def _integrator_state(trace: Trace, E: float, p: Params) -> float:
    """z from the PI law X = k_p e + k_i z (MODEL.md section 3) at the valve's steady
    state, the spool where the barrel is (X = E, x_v = 0), X clipped to +-X_max (beyond
    saturation z leaves no trace in the data).

    Why not the opening that the valve's flow balance Q_e(x_v, phi) = S_e dE gives:
    where |phi| > P0/2 the flow through the opening reverses on one side and that
    balance has two roots of opposite sign (seen in closed loop: phi = 55 kPa, x_v = +5
    um while dE < 0), and phi's guess is not good enough to choose. The error of X = E
    is the true x_v, a few um in closed loop, i.e. x_v / k_i in z."""
    X = float(np.clip(E, -p.X_max, p.X_max))
    error = float(trace.Y_ref[0])  # Y_ref(0) - Y(0), Y(0) = 0
    return (X - float(p.k_p) * error) / float(p.k_i)


def _robust_quadratic(t, values, window_s: float) -> tuple[float, float, float]:
    """(value, slope, second derivative) at t = 0 of a least-squares quadratic through the
    samples within ``window_s`` of the first (at least 6), leaving out the one sample
    whose omission fits the rest best: a single spike in the window is then ignored,
    and with none the fit loses one sample in ~16 of its precision. Missing samples (NaN)
    are left out: the window holds the samples present."""
    keep = present(values)
    t, values = np.asarray(t)[keep], np.asarray(values)[keep]
    n = max(6, int(np.searchsorted(t, window_s, side="right")))
    n = min(n, t.shape[0])
    tt, vv = t[:n], values[:n]
    design = np.stack([np.ones_like(tt), tt, tt * tt], axis=1)
    best, best_sse = None, math.inf
    for left_out in range(n) if n > 4 else [None]:
        keep = np.ones(n, bool)
        if left_out is not None:
            keep[left_out] = False
        coef = np.linalg.lstsq(design[keep], vv[keep], rcond=None)[0]
        sse = float(np.sum((design[keep] @ coef - vv[keep]) ** 2))
        if sse < best_sse:
            best, best_sse = coef, sse
    return float(best[0]), float(best[1]), 2.0 * float(best[2])


# --------------------------------------------------------------------------------------
# The initial state as nuisance coordinates of a fit (``--initial-state fit``)
# --------------------------------------------------------------------------------------
FITTED_FIELDS = ("E", "dE", "dY", "P_v", "theta")
"""What a fit takes as the free initial state of an open-loop trace (plus ``z`` in
closed loop). phi is not free: the valve chamber relaxes in microseconds (V_e/B against
the orifice's conductance), so its initial value is forgotten at once; its Jacobian
column is ~3e-4 of the others', and a free phi would be an undetermined direction. It
is set from the barrel's force balance at zero acceleration instead, as in
`initial_state_guess`. theta is the shaft angle at the first sample (MODEL.md section 5):
it sets the phase of the pistons' force S_p P_v cos(theta) on the barrel."""
COORD_SCALES = {"E": 1e-4, "dE": 1e-2, "dY": 1e-2, "P_v": 1e5, "z": 1e-4, "theta": 1.0, "speed": 2.0 * math.pi / 60.0}
"""A fitted coordinate is the field divided by this (SI): O(1) steps for the optimiser."""
UNITS = {"E": "m", "dE": "m/s", "phi": "Pa", "dY": "m/s", "P_v": "Pa", "z": "m s", "theta": "rad", "speed": "rad/s"}
THETA_SCAN = 8
"""Shaft angles tried for the first guess (the cost is periodic in theta, and a
Gauss-Newton step from the wrong half-turn climbs the wrong side)."""


def scan_angles() -> np.ndarray:
    """The `THETA_SCAN` shaft angles tried, evenly around the turn [rad]."""
    return 2.0 * np.pi * np.arange(THETA_SCAN) / THETA_SCAN


@dataclasses.dataclass(frozen=True)
class InitialStateCoords:
    """One trace's block of nuisance coordinates: which fields, and their first guess."""

    experiment: int
    fields: tuple[str, ...]
    start: np.ndarray
    """The guess, in coordinates (field / `COORD_SCALES`)."""

    @property
    def size(self) -> int:
        return len(self.fields)

    @property
    def phase_only(self) -> bool:
        """The shaft alone (`phase_coords`: its phase, and its speed offset where the speed
        column is noisy): the trace starts at MODEL.md's rest."""
        return "E" not in self.fields

    def values(self, coords) -> dict:
        """{field: SI value} of coordinates (traceable)."""
        return {f: coords[k] * COORD_SCALES[f] for k, f in enumerate(self.fields)}

    def state(self, coords, params: Params) -> tuple:
        """(the `State` at the first sample, theta0) (traceable; phi from the barrel's
        force balance at zero acceleration); None for the state of a `phase_only` block
        (MODEL.md's rest, its phi balancing the pistons at theta0), and then the speed
        offset [rad/s] third where the block fits one."""
        v = self.values(coords)
        if self.phase_only:
            return (None, v["theta"]) + ((v["speed"],) if "speed" in v else ())
        return State(E=v["E"], dE=v["dE"], phi=quasi_static_phi(v["E"], v["dE"], v["P_v"], v["theta"], params),
                     Y=0.0 * v["E"], dY=v["dY"], P_v=v["P_v"], z=v.get("z", 0.0 * v["E"])), v["theta"]


def quasi_static_phi(E, dE, P_v, theta0, params: Params):
    """phi with the barrel unaccelerated: 2 S_e phi = -S_p P_v cos(theta0) + b_e dE - F_stop
    (seed eq. 12 / 36, MODEL.md section 3); traceable."""
    p = params
    return (-p.S_p * P_v * jnp.cos(theta0) + p.b_e * dE - stop_force(E, dE, p)) / (2.0 * p.S_e)


PHASE_FIELDS = ("theta",)
"""The block of a trace that starts at rest with its shaft phase unknown (issue 26, item 1)."""
SHAFT_FIELDS = ("theta", "speed")
"""The same with a noisy speed column: its phase and the offset of its mean speed."""


def phase_coords(experiment_index: int, theta0: float = 0.0, speed_offset: bool = False) -> InitialStateCoords:
    """The nuisance block of a trace's shaft: MODEL.md section 5's rest state at the first
    sample, theta(0) = theta0 unknown (no encoder); with ``speed_offset`` (a noisy speed
    column) also a constant added to the speed, whose integral drifts theta
    (`PiecewiseLinearInputs.with_speed_offset`). Cheap beside the whole state: one or two
    Jacobian columns per trace."""
    fields = SHAFT_FIELDS if speed_offset else PHASE_FIELDS
    return InitialStateCoords(experiment_index, fields, np.array([float(theta0) / COORD_SCALES["theta"], 0.0][:len(fields)]))


def initial_coords(experiment_index: int, trace: Trace, params: Params, theta0: float = 0.0) -> InitialStateCoords:
    """The nuisance block of a trace, started at `initial_state_guess`."""
    fields = FITTED_FIELDS + (("z",) if trace.closed_loop else ())
    s = initial_state_guess(trace, params, theta0=theta0)
    guess = {"E": s.E, "dE": s.dE, "dY": s.dY, "P_v": s.P_v, "z": s.z, "theta": theta0}
    return InitialStateCoords(experiment_index, fields,
                              np.array([float(guess[f]) / COORD_SCALES[f] for f in fields]))

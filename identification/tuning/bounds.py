"""The bound no controller can beat: the fastest possible travel of a step (MODEL.md section 3).

`top_speed` solves the steady motion with the barrel held at E_max, `held_eccentricity`
is where the end stop's compliance lets it go, `min_travel_time` is |DY| / v_max (the
time scale of the cost, `identification.tuning.cost`), and `bang_response` simulates the
fastest travel (the barrel on its stop from t = 0), which a closed loop starting from
E = 0 cannot beat; `travel_bounds` gathers them for a `StepScenario`.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ieha_jax import Params, PiecewiseLinearInputs, simulate
from ieha_jax.pump import fill_efficiency

from .metrics import first_crossing, step_metrics
from .scenario import StepScenario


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


__all__ = ["bang_response", "held_eccentricity", "min_travel_time", "top_speed", "travel_bounds"]

"""Reproduce the seed paper's simulations (section 3) and experiments (section 4), side by side.

    python experiments/reproduce_paper.py [--out results/paper] [--fast] [--overwrite]

Writes into OUT:

* ``fig4_open_loop_steps.png``: open-loop response to 0.5 mm steps of X (seed Fig. 4);
* ``fig5_sine_force.png``: sine X with a periodic external force, the two intrinsic
  loops X -> E and F_c -> P_v (seed Fig. 5);
* ``fig7_closed_loop_xmax1.png`` and ``fig8_closed_loop_xmax1p5.png``: the PI loop with
  the seed's gains, X_max = 1 mm and 1.5 mm, under a constant load, for both readings
  of the gains' units (seed Figs. 7 and 8);
* ``fig9_flow_vs_speed.png`` and ``fig10_flow_vs_pressure.png``: the fitted model
  against ``data/flow_vs_speed.csv`` and ``data/flow_vs_pressure.csv`` with the seed's
  ideal flow, eq. 1 (seed Figs. 9 and 10);
* ``summary.md``: the seed's numbers beside ours, every number computed by this run;
  ``summary.json``: the same numbers, machine readable.

The fitted parameters come from ``results/fit/params.json`` when it exists (written by
``ieha fit``), otherwise from a fit of the two steady files (K_leak, omega_c; seconds).

``--fast`` shortens the runs and coarsens the step (the summary states both) for a smoke
test. ``--set NAME=VALUE`` (repeatable; SI) changes a model parameter of every
simulation, e.g. ``--set C_d=0.5``: the test uses it to check that the summary follows
the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

G = 9.81
"""Standard gravity used to turn the seed's '40 kg' into a force [m/s^2]."""
LOAD_MASS = 40.0
"""The seed's force amplitude of Fig. 5, a 40 kg weight [kg]."""


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Config:
    """Durations and steps of one run (SI)."""

    mode: str
    dt_open: float
    """Integration step of the open-loop runs (Figs. 4, 5) [s]."""
    sample_open: float
    """Sample (input and record) interval of the open-loop runs [s]."""
    fig4_duration: float
    fig5_duration: float
    dt_closed: float
    """Integration step of the closed-loop runs (Figs. 7, 8) [s]."""
    sample_closed: float
    closed_duration: float
    y_step: float = 0.01
    """Position step of the closed loop [m] (the seed's figures are not legible: 10 mm)."""
    load: float = 100.0
    """Constant external force of the closed loop [N]: below the load at which the pistons'
    force S_p P_v overpowers the valve's hold on the barrel (`barrel_hold_limit`)."""


FULL = Config("full", dt_open=1e-5, sample_open=1e-5, fig4_duration=0.2, fig5_duration=0.2,
              dt_closed=2e-5, sample_closed=1e-3, closed_duration=8.0)
FAST = Config("fast", dt_open=1e-4, sample_open=1e-4, fig4_duration=0.2, fig5_duration=0.1,
              dt_closed=1e-4, sample_closed=1e-3, closed_duration=1.0)

# Fig. 4 staircase of X: (time [s], X [m]); steps of 0.5 mm.
FIG4_STEPS = ((0.005, 0.5e-3), (0.080, 1.0e-3), (0.120, 0.5e-3), (0.160, 0.0))
FIG4_PLATEAU = (0.100, 0.160)
"""Window of the 'final' values of Fig. 4: E on its stop, long after the first step [s]."""


def _say(msg: str) -> None:
    print(f"reproduce_paper: {msg}", file=sys.stderr, flush=True)


def _f(x, digits: int = 4) -> str:
    """A number for the markdown: ``digits`` significant digits, 'not reached' for inf."""
    x = float(x)
    if math.isinf(x):
        return "not reached"
    if math.isnan(x):
        return "n/a"
    if x == 0.0:
        return "0"
    a = abs(x)
    if 1e-3 <= a < 1e5:
        return f"{x:.{digits}g}"
    return f"{x:.{digits - 1}e}"


def _ms(x, digits: int = 4) -> str:
    """A duration in ms (in s from 1 s on)."""
    x = float(x)
    if math.isinf(x):
        return "not reached"
    return _f(x, digits) + " s" if abs(x) >= 1.0 else _f(1e3 * x, digits) + " ms"


# --------------------------------------------------------------------------------------
# Simulations
# --------------------------------------------------------------------------------------
def _jitted_simulate():
    import jax

    from ieha_jax import simulate

    return jax.jit(simulate, static_argnames=("dt", "n_substeps", "record_every"))


def _grid(duration: float, sample: float):
    import numpy as np

    n = int(round(duration / sample))
    return np.linspace(0.0, n * sample, n + 1)


def staircase(t, steps, ramp: float):
    """X(t) for steps [(t_k, X_k)]: each step a linear ramp of ``ramp`` seconds [m]."""
    import numpy as np

    x = np.zeros_like(t)
    prev = 0.0
    for tk, xk in steps:
        s = np.clip((t - tk) / ramp, 0.0, 1.0)
        x = x + (xk - prev) * s
        prev = xk
    return x


def run_fig4(params, cfg: Config, sim):
    """Open loop, no load, steps of X (seed Fig. 4)."""
    import jax.numpy as jnp

    from ieha_jax import PiecewiseLinearInputs

    t = _grid(cfg.fig4_duration, cfg.sample_open)
    X = staircase(t, FIG4_STEPS, cfg.sample_open)
    u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), X=jnp.asarray(X), F_c=0.0, omega=params.omega)
    n_sub = max(1, round(cfg.sample_open / cfg.dt_open))
    tr = sim(u, params, dt=cfg.dt_open, n_substeps=n_sub).check_finite()
    # The same run without actuator friction: the seed's eq. 37 has none, and P_v -> 0.
    tr0 = sim(u, params.replace(F_C=0.0, b_v=0.0), dt=cfg.dt_open, n_substeps=n_sub).check_finite()
    return t, tr, tr0


def run_fig5(params, cfg: Config, sim):
    """Open loop, sine X (50 ms, 0.5 mm) and sine F_c (100 ms, 40 kg weight) (seed Fig. 5)."""
    import jax.numpy as jnp
    import numpy as np

    from ieha_jax import PiecewiseLinearInputs

    t = _grid(cfg.fig5_duration, cfg.sample_open)
    X = 0.5e-3 * np.sin(2 * np.pi * t / 0.05)
    F = LOAD_MASS * G * np.sin(2 * np.pi * t / 0.1)
    u = PiecewiseLinearInputs.open_loop(jnp.asarray(t), X=jnp.asarray(X), F_c=jnp.asarray(F), omega=params.omega)
    n_sub = max(1, round(cfg.sample_open / cfg.dt_open))
    return t, sim(u, params, dt=cfg.dt_open, n_substeps=n_sub).check_finite()


GAIN_READINGS = {
    "SI": dict(label="SI reading: X[m] = 0.01 e[m] + 0.3 z[m s]", factor=1.0),
    "mm": dict(label="mm reading: X[m] = 0.01 e[mm] + 0.3 z[mm s]", factor=1e3),
}
"""The readings of the seed's gains (k_p = 0.01, k_i = 0.3) simulated here; ``factor``
multiplies both gains to express them in SI."""


def run_closed(params, cfg: Config, sim, X_max: float, reading: str):
    """Closed loop: Y_ref steps to ``cfg.y_step`` at t = 0 under the constant load ``cfg.load``."""
    import jax.numpy as jnp

    from ieha_jax import PiecewiseLinearInputs

    t = _grid(cfg.closed_duration, cfg.sample_closed)
    k = GAIN_READINGS[reading]["factor"]
    p = params.replace(k_p=0.01 * k, k_i=0.3 * k, X_max=X_max)
    u = PiecewiseLinearInputs.closed_loop(jnp.asarray(t), Y_ref=cfg.y_step, F_c=cfg.load, omega=params.omega)
    n_sub = max(1, round(cfg.sample_closed / cfg.dt_closed))
    return t, sim(u, p, dt=cfg.dt_closed, n_substeps=n_sub).check_finite()


# --------------------------------------------------------------------------------------
# Metrics (the step-response metrics are identification.tuning's)
# --------------------------------------------------------------------------------------
def whole_period_mean(t, y) -> float:
    """Mean of y over whole periods of its oscillation: between its first and last upward
    crossing of its plain mean (the hydraulic resonance rings undamped without friction)."""
    import numpy as np

    t, y = np.asarray(t, float), np.asarray(y, float)
    d = y - y.mean()
    up = np.nonzero((d[:-1] < 0) & (d[1:] >= 0))[0]
    if up.size < 2:
        return float(y.mean())
    i, j = int(up[0]), int(up[-1])
    ts, ys = t[i:j + 1], y[i:j + 1]
    return float(np.sum(0.5 * (ys[1:] + ys[:-1]) * np.diff(ts)) / (ts[-1] - ts[0]))


def barrel_hold_limit(params) -> float:
    """Load [N] above which the pistons' force S_p P_v (P_v = F_c / S_v) exceeds the largest
    force of the valve chambers on the barrel, 2 S_e (P0 / 2): the open valve then no
    longer holds the barrel on its stop (MODEL.md section 3, barrel equation)."""
    p = params
    return float(p.S_v) * float(p.S_e) * float(p.P0) / float(p.S_p)


def fig4_metrics(t, tr, tr0, params):
    import numpy as np

    from ieha_jax import valve_time_constant

    E = np.asarray(tr.state.E)
    t_step, x_step = FIG4_STEPS[0]
    w = (t >= t_step) & (t < FIG4_STEPS[1][0])
    from identification.tuning import first_crossing

    t63 = first_crossing(t[w] - t_step, E[w], 0.632 * x_step)
    Em = float(params.E_max)
    w2 = (t >= FIG4_STEPS[1][0]) & (t < FIG4_STEPS[2][0])  # X = 1 mm > E_max
    # Final pressure: mean over the last 5 ms of the X = 1 mm plateau (averages the
    # shaft-frequency ripple), with and without friction; and the friction the
    # pressure must balance at that speed, (F_C tanh(v/v_eps) + b_v v) / S_v.
    w_end = (t >= FIG4_PLATEAU[0]) & (t < FIG4_PLATEAU[1])
    v_end = whole_period_mean(t[w_end], np.asarray(tr.state.dY)[w_end])
    P_fric = (float(params.F_C) * math.tanh(v_end / float(params.v_eps)) + float(params.b_v) * v_end) / float(params.S_v)
    return {
        "tau_valve_linear_s": float(valve_time_constant(params)),
        "t63_sim_s": t63,
        "E_peak_m": float(np.max(E[w2])),
        "E_max_m": Em,
        "v_end_m_s": v_end,
        "P_v_end_Pa": whole_period_mean(t[w_end], np.asarray(tr.state.P_v)[w_end]),
        "P_v_end_nofric_Pa": whole_period_mean(t[w_end], np.asarray(tr0.state.P_v)[w_end]),
        "P_v_ripple_nofric_Pa": float(np.ptp(np.asarray(tr0.state.P_v)[w_end])),
        "P_v_friction_Pa": P_fric,
    }


def fig5_metrics(t, tr, params):
    """The two loops of Fig. 5: E's lag and gain against X, S_v P_v against F_c."""
    import numpy as np

    X = np.asarray(tr.X)
    E = np.asarray(tr.state.E)
    F = np.asarray(tr.inputs.F_c)
    SP = float(params.S_v) * np.asarray(tr.state.P_v)
    w = t >= min(0.05, 0.5 * t[-1])  # skip the start transient
    # Lag of E behind X: the shift maximising their cross-correlation.
    dt = float(t[1] - t[0])
    lags = np.arange(0, int(round(0.005 / dt)) + 1)
    xc = [np.dot(X[w][: X[w].size - k], E[w][k:]) for k in lags]
    lag = float(lags[int(np.argmax(xc))] * dt)
    gainE = float(np.ptp(E[w]) / np.ptp(X[w]))
    A = np.vstack([F[w], np.ones(w.sum())]).T
    slope, offset = np.linalg.lstsq(A, SP[w], rcond=None)[0]
    r = float(np.corrcoef(F[w], SP[w])[0, 1])
    return {"window_start_s": float(t[w][0]), "E_lag_s": lag, "E_over_X_ptp": gainE,
            "E_ptp_m": float(np.ptp(E[w])), "SvPv_vs_Fc_slope": float(slope),
            "SvPv_vs_Fc_offset_N": float(offset), "SvPv_vs_Fc_corr": r}


def linear_loop(params, k_p: float, k_i: float) -> dict[str, float]:
    """Small-signal loop: E follows X (valve lag neglected), S_v dY = c_q E, so
    s^2 + c k_p s + c k_i = 0 with c = 2 N_p S_p n eta_fill / S_v [1/s]."""
    from ieha_jax import fill_efficiency, ideal_flow

    p = params
    c = float(ideal_flow(p.omega, 1.0, p) * fill_efficiency(p.omega, p)) / float(p.S_v)
    wn = math.sqrt(c * k_i)
    zeta = c * k_p / (2.0 * wn)
    ts = 4.0 / (zeta * wn) if zeta < 1 else math.nan
    return {"c_per_s": c, "omega_n_rad_s": wn, "zeta": zeta, "settling_2pct_linear_s": ts}


def closed_metrics(t, tr, params, cfg: Config, X_max: float):
    import numpy as np

    from identification.tuning import first_crossing, step_metrics

    y = np.asarray(tr.state.Y)
    m = step_metrics(t, y, cfg.y_step, X=np.asarray(tr.X))
    m["t90"] = first_crossing(t, y * np.sign(cfg.y_step), 0.9 * abs(cfg.y_step))
    X = np.abs(np.asarray(tr.X))
    E = np.abs(np.asarray(tr.state.E))
    m["frac_X_sat"] = float(np.mean(X >= 0.99 * X_max))
    m["frac_E_sat"] = float(np.mean(E >= 0.99 * float(params.E_max)))
    tail = y[-max(2, y.size // 10):]
    m["final_error_m"] = float(cfg.y_step - np.mean(tail))
    m["final_ptp_m"] = float(np.ptp(tail))
    if m["settling_time"] > 0.95 * cfg.closed_duration:
        m["settling_time"] = math.inf  # entered the band only at the very end: not settled
    return m


def steady_prediction(params, speed, pressure, ecc):
    import jax.numpy as jnp
    import numpy as np

    from ieha_jax import delivered_flow

    return np.asarray(delivered_flow(jnp.asarray(ecc), jnp.asarray(pressure), jnp.asarray(speed), params))


def ideal_prediction(params, speed, ecc):
    import jax.numpy as jnp
    import numpy as np

    from ieha_jax import ideal_flow

    return np.asarray(ideal_flow(jnp.asarray(speed), jnp.asarray(ecc), params))


def fitted_params(base, fit_file: Path):
    """(params, source sentence, {name: (value, stderr or None)})."""
    from identification.data.params_io import read_params

    if fit_file.exists():
        doc = json.loads(fit_file.read_text())
        p = read_params(fit_file, base)
        vals = {n: (e["value"] if isinstance(e, dict) else e,
                    e.get("stderr") if isinstance(e, dict) else None)
                for n, e in doc["parameters"].items()}
        return p, f"`{fit_file}` (an `ieha fit` result)", vals, None
    from identification.data.csv_files import load_datasets
    from identification.fit.stages import fit

    ds = load_datasets([ROOT / "data" / "flow_vs_speed.csv", ROOT / "data" / "flow_vs_pressure.csv"])
    t0 = time.perf_counter()
    res = fit(ds, base=base)
    u = res.uncertainty
    vals = {n: (float(getattr(res.params, n)), float(se)) for n, se in zip(u.names, u.stderr)}
    return res.params, ("a fit of `data/flow_vs_speed.csv` and `data/flow_vs_pressure.csv` made by this run "
                        f"(free: {', '.join(res.problem.free)}; {time.perf_counter() - t0:.1f} s)"), vals, ds


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------
def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "legend.fontsize": 8,
                         "axes.grid": True, "grid.alpha": 0.3, "lines.linewidth": 1.3})
    return plt


def _save(fig, path: Path):
    fig.savefig(path, dpi=150, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)


C_X, C_E, C_Y, C_P, C_F = "tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"


def plot_fig4(path, t, tr, tr0, params, m):
    import numpy as np

    plt = _mpl()
    fig, ax = plt.subplots(4, 1, figsize=(7.0, 8.0), sharex=True)
    tm = 1e3 * t
    Em = 1e3 * float(params.E_max)
    ax[0].plot(tm, 1e3 * np.asarray(tr.state.E), color=C_E, lw=2.0, label="E (barrel eccentricity)")
    ax[0].plot(tm, 1e3 * np.asarray(tr.X), color=C_X, ls="--", label="X (valve spool, input)")
    for s in (1, -1):
        ax[0].axhline(s * Em, color="k", ls=":", lw=0.9, label=r"$\pm E_{max}$" if s > 0 else None)
    ax[0].set_ylabel("position [mm]")
    ax[0].legend(loc="lower center", ncol=3)
    ax[1].plot(tm, 1e3 * np.asarray(tr.state.Y), color=C_Y, label="Y (default model)")
    ax[1].plot(tm, 1e3 * np.asarray(tr0.state.Y), color=C_Y, ls="--", label="Y (no actuator friction)")
    ax[1].set_ylabel("payload Y [mm]")
    ax[1].legend(loc="upper left")
    ax[2].plot(tm, 1e3 * np.asarray(tr.state.dY), color="tab:brown", label="dY/dt (default model)")
    ax[2].plot(tm, 1e3 * np.asarray(tr0.state.dY), color="tab:brown", ls="--", label="dY/dt (no actuator friction)")
    ax[2].set_ylabel("payload speed [mm/s]")
    ax[2].legend(loc="lower left")
    ax[3].plot(tm, 1e-5 * np.asarray(tr.state.P_v), color=C_P, lw=0.9, label=r"$P_v$ (default model)")
    ax[3].plot(tm, 1e-5 * np.asarray(tr0.state.P_v), color="k", lw=0.6, alpha=0.6,
               label=r"$P_v$ (no actuator friction)")
    ax[3].axvspan(1e3 * FIG4_PLATEAU[0], 1e3 * FIG4_PLATEAU[1], color="0.85", alpha=0.5, lw=0,
                  label=f"window of the final means: {1e-5 * m['P_v_end_Pa']:.3g} bar / "
                        f"{1e-5 * m['P_v_end_nofric_Pa']:.2g} bar")
    ax[3].set_ylabel(r"load pressure $P_v$ [bar]")
    ax[3].set_xlabel("time [ms]")
    ax[3].legend(loc="upper right")
    ax[0].set_title("Seed Fig. 4: open loop, 0.5 mm steps of X, no load "
                    f"(valve: tau = {_ms(m['tau_valve_linear_s'], 3)}, simulated 63 % rise {_ms(m['t63_sim_s'], 3)})")
    fig.align_ylabels(ax)
    _save(fig, path)


def plot_fig5(path, t, tr, params, m):
    import numpy as np

    plt = _mpl()
    fig, ax = plt.subplots(3, 1, figsize=(7.0, 6.5), sharex=True)
    tm = 1e3 * t
    ax[0].plot(tm, 1e3 * np.asarray(tr.X), color=C_X, label="X (input)")
    ax[0].plot(tm, 1e3 * np.asarray(tr.state.E), color=C_E, ls="--", label="E")
    ax[0].set_ylabel("position [mm]")
    ax[0].set_title(f"loop 1, X -> E: E lags X by {_ms(m['E_lag_s'], 2)}, "
                    f"peak-to-peak ratio {_f(m['E_over_X_ptp'], 3)}", fontsize=9)
    ax[0].legend(loc="upper right", ncol=2)
    ax[1].plot(tm, np.asarray(tr.inputs.F_c), color=C_F, label=r"$F_c$ (external force, input)")
    ax[1].plot(tm, float(params.S_v) * np.asarray(tr.state.P_v), color=C_P, lw=0.9, label=r"$S_v P_v$")
    ax[1].set_ylabel("force [N]")
    ax[1].set_title(f"loop 2, F_c -> P_v: S_v P_v = {_f(m['SvPv_vs_Fc_slope'], 3)} F_c "
                    f"{'+' if m['SvPv_vs_Fc_offset_N'] >= 0 else '-'} {_f(abs(m['SvPv_vs_Fc_offset_N']), 3)} N "
                    f"(correlation {_f(m['SvPv_vs_Fc_corr'], 4)})", fontsize=9)
    ax[1].legend(loc="upper right", ncol=2)
    ax[2].plot(tm, 1e3 * np.asarray(tr.state.Y), color=C_Y, label="Y")
    ax[2].set_ylabel("payload Y [mm]")
    ax[2].set_xlabel("time [ms]")
    ax[2].legend(loc="upper right")
    fig.suptitle("Seed Fig. 5: open loop, X = 0.5 mm sin(2 pi t / 50 ms), "
                 r"$F_c$ = 40 kg $\times$ g sin(2 pi t / 100 ms)", fontsize=10)
    fig.align_ylabels(ax)
    _save(fig, path)


def plot_closed(path, fig_no, X_max, runs, params, cfg: Config, metrics):
    """Two columns (SI reading | mm reading of the gains), rows Y, X and E, P_v."""
    import numpy as np

    plt = _mpl()
    fig, axes = plt.subplots(3, 2, figsize=(11.0, 7.5), sharex=True, sharey="row")
    for col, (reading, (t, tr)) in enumerate(runs.items()):
        ax = axes[:, col]
        m = metrics[reading]
        ax[0].axhspan(1e3 * cfg.y_step * 0.98, 1e3 * cfg.y_step * 1.02, color="0.8", alpha=0.6, lw=0,
                      label="2 % band")
        ax[0].plot(t, 1e3 * cfg.y_step * np.ones_like(t), "k:", label=r"$Y_{ref}$")
        ax[0].plot(t, 1e3 * np.asarray(tr.state.Y), color=C_Y, label="Y")
        ax[0].set_title(f"{GAIN_READINGS[reading]['label']}\n90 %: {_ms(m['t90'], 3)}, 2 % settling: "
                        f"{_ms(m['settling_time'], 3)}, overshoot {_f(m['overshoot'], 3)} %", fontsize=9)
        ax[0].legend(loc="upper right", ncol=3)
        ax[1].plot(t, 1e3 * np.asarray(tr.state.E), color=C_E, lw=0.8, label="E")
        ax[1].plot(t, 1e3 * np.asarray(tr.X), color=C_X, lw=1.0, label="X (PI output)")
        for sgn in (1, -1):
            ax[1].axhline(sgn * 1e3 * X_max, color="k", ls=":", lw=0.9, label=r"$\pm X_{max}$" if sgn > 0 else None)
            ax[1].axhline(sgn * 1e3 * float(params.E_max), color="0.4", ls="-.", lw=0.9,
                          label=r"$\pm E_{max}$" if sgn > 0 else None)
        ax[1].set_title(f"|X| at X_max {_f(100 * m['frac_X_sat'], 3)} % of the time, |E| at E_max "
                        f"{_f(100 * m['frac_E_sat'], 3)} %", fontsize=9)
        ax[1].legend(loc="lower right", ncol=4)
        ax[2].plot(t, 1e-5 * np.asarray(tr.state.P_v), color=C_P, lw=0.7, label=r"$P_v$")
        ax[2].axhline(1e-5 * cfg.load / float(params.S_v), color="k", ls=":", lw=0.9, label=r"$F_c / S_v$")
        ax[2].set_xlabel("time [s]")
        ax[2].legend(loc="upper right", ncol=2)
    axes[0, 0].set_ylabel("payload Y [mm]")
    axes[1, 0].set_ylabel("X, E [mm]")
    axes[2, 0].set_ylabel(r"load pressure $P_v$ [bar]")
    fig.suptitle(f"Seed Fig. {fig_no}: closed loop, k_p = 0.01, k_i = 0.3, X_max = {1e3 * X_max:g} mm, "
                 f"Y_ref: {1e3 * cfg.y_step:g} mm step at t = 0, constant load F_c = {cfg.load:.4g} N "
                 f"({cfg.closed_duration:g} s, dt = {cfg.dt_closed:g} s, 1 ms record)", fontsize=10)
    fig.align_ylabels(axes[:, 0])
    _save(fig, path)


def plot_fig9(path, curve, p_fit, p_ideal, p_true):
    import numpy as np

    from ieha_jax import RPM

    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    E = float(np.median(curve.eccentricity))
    P = float(np.median(curve.pressure))
    w = np.linspace(0.0, 1.05 * float(curve.speed.max()), 400)
    lpm = 60000.0
    ax.plot(w / RPM, lpm * ideal_prediction(p_ideal, w, E), "k-", label="ideal flow, seed eq. 1")
    ax.plot(w / RPM, lpm * steady_prediction(p_fit, w, P, E), color="m", label="fitted model (MODEL.md section 3)")
    if p_true is not None:
        ax.plot(w / RPM, lpm * steady_prediction(p_true, w, P, E), color="0.5", ls="--", lw=1.0,
                label="true model of the synthetic data")
    ax.plot(curve.speed / RPM, lpm * curve.flow, "o", color="m", mfc="white", ms=5, label="data/flow_vs_speed.csv")
    ax.set_xlabel("shaft speed [rpm]")
    ax.set_ylabel("delivered flow Q [L/min]")
    ax.set_xlim(0, None)
    ax.set_ylim(0, None)
    ax.set_title(f"Seed Fig. 9: flow against speed (E = {1e3 * E:g} mm, line at {1e-5 * P:g} bar)")
    ax.legend(loc="upper left")
    _save(fig, path)


def plot_fig10(path, curve, p_fit, p_ideal, p_true):
    import numpy as np

    plt = _mpl()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    E = float(np.median(curve.eccentricity))
    w = float(np.median(curve.speed))
    P = np.linspace(0.0, 1.05 * float(curve.pressure.max()), 200)
    lpm = 60000.0
    q_ideal = float(ideal_prediction(p_ideal, w, E))
    ax.plot(lpm * q_ideal * np.ones_like(P), 1e-5 * P, "k-", label="ideal flow, seed eq. 1")
    ax.plot(lpm * steady_prediction(p_fit, w, P, E), 1e-5 * P, color="m", label="fitted model (MODEL.md section 3)")
    if p_true is not None:
        ax.plot(lpm * steady_prediction(p_true, w, P, E), 1e-5 * P, color="0.5", ls="--", lw=1.0,
                label="true model of the synthetic data")
    ax.plot(lpm * curve.flow, 1e-5 * curve.pressure, "o", color="m", mfc="white", ms=5,
            label="data/flow_vs_pressure.csv")
    ax.set_xlabel("delivered flow Q [L/min]")
    ax.set_ylabel(r"output pressure $P_v$ [bar]")
    ax.set_title(f"Seed Fig. 10: output pressure against flow ({w * 60 / (2 * math.pi):g} rpm, E = {1e3 * E:g} mm)")
    ax.legend(loc="lower left")
    _save(fig, path)


# --------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------
def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def render_summary(R: dict) -> str:
    cfg = R["config"]
    f4, f5 = R["fig4"], R["fig5"]
    cl = R["closed"]
    st = R["steady"]
    bound = R["bound"]
    lin = R["linear"]

    def c(xm, reading):
        return cl[f"{xm}_{reading}"]

    rows = [
        ["valve time response (E following a 0.5 mm step of X)", "about 1.5 ms",
         f"{_ms(f4['tau_valve_linear_s'])} (`valve_time_constant`, linearised); "
         f"{_ms(f4['t63_sim_s'])} (63 % of the 0 -> 0.5 mm step, simulated)",
         "The linear constant S_e / (C_d 2 pi R sqrt(2/rho) sqrt(P0/2)) agrees with the seed. The simulated "
         "rise differs a little: the chambers are compressible (V_e/B) and the pistons' force "
         "S_p P_v cos(theta) and the barrel's inertia act on the barrel."],
    ]
    for xm, seed in (("1", "about 400 ms"), ("1.5", "about 100 ms")):
        si, mm = c(xm, "SI"), c(xm, "mm")
        rows.append([
            f"closed-loop response time, X_max = {xm} mm ({_f(1e3 * cfg['y_step'], 3)} mm step, {_f(cfg['load'], 4)} N load)",
            seed,
            f"SI gains: 90 % at {_ms(si['t90'])}, 10-90 % rise {_ms(si['rise_time'])}, 2 % settling "
            f"{_ms(si['settling_time'])}, overshoot {_f(si['overshoot'], 3)} %; "
            f"mm-reading gains: 90 % at {_ms(mm['t90'])}, 2 % settling {_ms(mm['settling_time'])}, "
            f"overshoot {_f(mm['overshoot'], 3)} %",
            "With the SI gains the command never reaches X_max (peak |X| = "
            f"{_f(1e3 * si['peak_X'], 3)} mm), so X_max changes nothing; the loop is a lightly damped "
            f"second-order one (zeta = {_f(lin['SI']['zeta'], 3)}, linear 2 % settling "
            f"{_f(lin['SI']['settling_2pct_linear_s'], 3)} s). With the mm reading the integrator winds up "
            f"during the saturated travel (overshoot), then the loop limit-cycles about Y_ref "
            f"({_f(1e3 * mm['final_ptp_m'], 3)} mm peak-to-peak over the last 10 % of the run). During the travel the barrel sits on "
            f"its stop and the travel is bounded by the top speed {_f(1e3 * bound['top_speed'], 4)} mm/s "
            f"(E = E_max): {_ms(bound['min_travel_time'])} for the step, whatever X_max. The seed's "
            "100 ms needs a shorter step or a larger E_max.",
        ])
    rows.append([
        "flow at 3000 rpm (Fig. 10 point, E = "
        f"{_f(1e3 * st['E_fig10'], 3)} mm)", "eq. 1 (no loss): " + f"{_f(st['q_ideal_lpm'], 4)} L/min",
        f"fitted: {_f(st['q_fit_0bar_lpm'], 4)} L/min at 0 bar, {_f(st['q_fit_maxbar_lpm'], 4)} L/min at "
        f"{_f(st['p_max_bar'], 3)} bar; data: {_f(st['q_data_0bar_lpm'], 4)} L/min at the lowest pressure",
        f"incomplete stroke eta_fill = {_f(st['eta_fill_3000'], 5)} at 3000 rpm and leakage K_leak P_v "
        f"({_f(st['leak_maxbar_lpm'], 3)} L/min at {_f(st['p_max_bar'], 3)} bar); the seed's eq. 1 has neither.",
    ])
    rows.append([
        "pressure without load converges to zero (Fig. 4)", "P_v -> 0",
        f"final P_v = {_f(1e-5 * f4['P_v_end_Pa'], 4)} bar (default model); without actuator friction "
        f"|mean P_v| = {_f(1e-5 * abs(f4['P_v_end_nofric_Pa']), 3)} bar (ripple {_f(1e-5 * f4['P_v_ripple_nofric_Pa'], 3)} "
        f"bar peak-to-peak); means over whole periods of t in [{_ms(FIG4_PLATEAU[0], 3)}, {_ms(FIG4_PLATEAU[1], 3)}]",
        "our actuator has friction (F_C, b_v): at the steady speed "
        f"{_f(1e3 * f4['v_end_m_s'], 4)} mm/s it needs (F_C tanh(v/v_eps) + b_v v) / S_v = "
        f"{_f(1e-5 * f4['P_v_friction_Pa'], 4)} bar; the seed's eq. 37 has none, and without it the mean P_v does "
        "go to zero. Our chambers are compressible, so without friction the payload-oil resonance rings "
        "undamped about that mean; the seed's incompressible model (eq. 35) has no such mode.",
    ])
    rows.append([
        "E saturating at E_max while X > E_max (Fig. 4)", "E fixed at its maximum",
        f"peak E = {_f(1e3 * f4['E_peak_m'], 4)} mm for E_max = {_f(1e3 * f4['E_max_m'], 3)} mm",
        "the end stop is a stiff spring (k_stop), so the barrel rests slightly beyond E_max.",
    ])
    for xm in ("1", "1.5"):
        si, mm = c(xm, "SI"), c(xm, "mm")
        rows.append([
            f"X and E at their maxima for a long time (X_max = {xm} mm)", "\"both remain for a long time at their maximum\"",
            f"fraction of the {_f(cfg['closed_duration'], 3)} s run with |X| >= 0.99 X_max / |E| >= 0.99 E_max: "
            f"SI gains {_f(100 * si['frac_X_sat'], 3)} % / {_f(100 * si['frac_E_sat'], 3)} %; "
            f"mm reading {_f(100 * mm['frac_X_sat'], 3)} % / {_f(100 * mm['frac_E_sat'], 3)} %",
            f"only the mm reading saturates (SI: peak |X| = {_f(1e3 * si['peak_X'], 3)} mm, below X_max and "
            "barely near E_max); that the seed sees both saturated is evidence for the mm reading "
            "(see the gains' units below).",
        ])
    rows.append([
        "two intrinsic loops (Fig. 5)", "X -> E and F_c -> P_v",
        f"E lags X by {_ms(f5['E_lag_s'], 3)} (E/X peak-to-peak {_f(f5['E_over_X_ptp'], 3)}); "
        f"S_v P_v = {_f(f5['SvPv_vs_Fc_slope'], 4)} F_c {'+' if f5['SvPv_vs_Fc_offset_N'] >= 0 else '-'} "
        f"{_f(abs(f5['SvPv_vs_Fc_offset_N']), 3)} N (correlation {_f(f5['SvPv_vs_Fc_corr'], 4)})",
        "E follows X within the valve lag except where X exceeds E_max; the load pressure carries the "
        "external force (slope near 1), plus the payload's inertia and friction.",
    ])
    table = _table(["quantity", "seed", "ours (this run)", "why they differ"], rows)

    fit_rows = [[n, _f(v, 5), "-" if se is None else _f(se, 3)] for n, (v, se) in R["fit_values"].items()]
    true_rows = R.get("true_values") or {}

    cl_rows = []
    for xm in ("1", "1.5"):
        for reading in ("SI", "mm"):
            m = c(xm, reading)
            cl_rows.append([f"{xm} mm", GAIN_READINGS[reading]["label"], _ms(m["t90"]), _ms(m["rise_time"]),
                            _ms(m["reach_time"]), _ms(m["settling_time"]), _f(m["overshoot"], 3) + " %",
                            _f(1e3 * m["peak_X"], 3) + " mm", _f(1e3 * m["final_error_m"], 3) + " mm", _f(1e3 * m["final_ptp_m"], 3) + " mm",
                            _f(100 * m["frac_X_sat"], 3) + " %", _f(100 * m["frac_E_sat"], 3) + " %"])
    cl_table = _table(["X_max", "gains", "90 % time", "10-90 % rise", "98 % first reach", "2 % settling",
                       "overshoot", "peak abs(X)", "final error", "final ripple (p-p)", "X saturated", "E saturated"], cl_rows)

    lin_rows = [[GAIN_READINGS[k]["label"] if k in GAIN_READINGS else v["label"], _f(v["k_p"], 3), _f(v["k_i"], 3),
                 _f(v["omega_n_rad_s"], 4), _f(v["zeta"], 3),
                 _f(v["settling_2pct_linear_s"], 4) + " s" if math.isfinite(v["settling_2pct_linear_s"]) else "overdamped"]
                for k, v in lin.items()]
    lin_table = _table(["reading", "k_p [SI]", "k_i [SI]", "omega_n [rad/s]", "zeta", "linear 2 % settling"], lin_rows)

    text = f"""# Seed paper reproduced: simulations (section 3) and experiments (section 4)

Made by `experiments/reproduce_paper.py` ({cfg['mode']} mode) in {_f(R['runtime_s'], 3)} s. Every number
below was computed by that run. Model: MODEL.md (compressible chambers, barrel end stops,
friction and pump losses); parameters: MODEL.md's defaults{R['overrides_text']}, and for Figs. 9 and 10 the
fitted values of {R['fit_source']}.

## Runs

| run | duration | integration step | record |
|---|---|---|---|
| Fig. 4 (steps of X) | {_ms(cfg['fig4_duration'])} | {_f(cfg['dt_open'])} s | every {_f(cfg['sample_open'])} s |
| Fig. 5 (sine X, sine force) | {_ms(cfg['fig5_duration'])} | {_f(cfg['dt_open'])} s | every {_f(cfg['sample_open'])} s |
| Figs. 7, 8 (closed loop) | {_f(cfg['closed_duration'], 3)} s | {_f(cfg['dt_closed'])} s | every {_f(cfg['sample_closed'])} s |

Choices where the seed gives no number (its figures are not legible):

* Fig. 4: X steps, each a {_f(1e3 * cfg['sample_open'], 2)} ms ramp, to
  {', '.join(f"{1e3 * x:g} mm at {1e3 * tk:g} ms" for tk, x in FIG4_STEPS)}; no load; 3000 rpm.
* Fig. 5: X = 0.5 mm sin(2 pi t / 50 ms), F_c = {LOAD_MASS:g} kg x {G} m/s^2 sin(2 pi t / 100 ms) =
  {_f(LOAD_MASS * G, 4)} N amplitude; the loop metrics use t >= {_ms(f5['window_start_s'], 3)}.
* Figs. 7, 8: the plant starts at rest with E = 0 and z = 0 (MODEL.md section 5), Y_ref steps
  to {_f(1e3 * cfg['y_step'], 3)} mm at t = 0, and a constant load F_c = {_f(cfg['load'], 4)} N acts from
  t = 0 (the initial pressure balances it). The load stays below {_f(R['hold_limit_N'], 4)} N =
  S_v S_e P0 / S_p, above which the pistons' force S_p P_v exceeds the valve chambers' largest force
  2 S_e (P0/2) and pushes the barrel off its stop at the shaft frequency: the 40 kg weight of Fig. 5
  ({_f(LOAD_MASS * G, 4)} N) is above it, so the valve could not hold E = E_max under it.
* Response time: reported both as the 90 % time (first time Y reaches 90 % of the step) and as the
  2 % settling time (from t = 0 until |Y - Y_ref| stays within 2 % of the step), with the 10-90 %
  rise and overshoot of `identification.tuning.step_metrics`.

## Seed against ours

{table}

## Closed loop in detail (Figs. 7 and 8)

{cl_table}

"Saturated": the fraction of the recorded samples with |X| >= 0.99 X_max (resp. |E| >= 0.99 E_max).
The fastest possible travel (barrel on its stop from t = 0, `identification.tuning.top_speed`):
{_f(1e3 * bound['top_speed'], 4)} mm/s under the load, i.e. {_ms(bound['min_travel_time'])} for the step.

## The units of the PI gains

The seed gives k_p = 0.01 and k_i = 0.3 without units. **We read them in SI** (MODEL.md section 4):
X [m] = k_p e [m] + k_i z [m s]. Reading e in mm and X in mm gives the same law (both gains are ratios
of like units; k_i is per second either way). The plausible alternative is **error in mm, command in
m** (an LVDT read in mm driving a spool position in m): X [m] = 0.01 e [mm] + 0.3 z [mm s], i.e.
k_p = 10 and k_i = 300 in SI. The remaining one, error in m and command in mm, divides both by 1000:
its loop is too slow to matter (table below). Small-signal loop (valve lag neglected; E follows X,
S_v dY/dt = c E with c = {_f(lin['SI']['c_per_s'], 4)} 1/s, so s^2 + c k_p s + c k_i = 0):

{lin_table}

The SI reading gives an oscillating response that never saturates the command, so it cannot show
the seed's "X and E at their maxima for a long time" nor any effect of X_max. The mm reading saturates
X and E during the travel, as the seed describes, and reaches the step at the top speed; near the
target its large gains make the loop (valve and barrel lags) oscillate about Y_ref, see the 2 %
settling time. Neither reading reproduces the seed's 400 ms -> 100 ms change with X_max: in this model
E_max, not X_max, bounds the speed once X >= E_max.

## Fitted steady flow (Figs. 9 and 10)

Parameters from {R['fit_source']}:

{_table(["parameter", "value (SI)", "standard error"], fit_rows)}

{"The data of `data/` are SYNTHETIC (`data/README.md`); their true values: " + ", ".join(f"{k} = {_f(v, 4)}" for k, v in true_rows.items()) + "." if true_rows else ""}
Residual RMS of the fitted model: {_f(st['rms_speed_lpm'], 3)} L/min on `flow_vs_speed.csv`,
{_f(st['rms_pressure_lpm'], 3)} L/min on `flow_vs_pressure.csv`. The seed's ideal flow (eq. 1) exceeds the
data most at low speed (eta_fill = {_f(st['eta_fill_min'], 3)} at {_f(st['speed_min_rpm'], 4)} rpm) and at high
pressure, as the seed observes.

## Figures

* `fig4_open_loop_steps.png`: Fig. 4, open loop, steps of X.
* `fig5_sine_force.png`: Fig. 5, sine X and sine external force; the two loops.
* `fig7_closed_loop_xmax1.png`, `fig8_closed_loop_xmax1p5.png`: Figs. 7 and 8, both readings of the gains.
* `fig9_flow_vs_speed.png`, `fig10_flow_vs_pressure.png`: Figs. 9 and 10, fitted model, data and eq. 1.
"""
    return text


# --------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------
def _parse_set(items) -> dict[str, float]:
    from ieha_jax import PARAM_NAMES

    out = {}
    for item in items or []:
        if "=" not in item:
            raise SystemExit(f"--set expects NAME=VALUE, got {item!r}")
        k, v = (s.strip() for s in item.split("=", 1))
        if k not in PARAM_NAMES:
            raise SystemExit(f"--set: unknown parameter {k!r}; the parameters are {', '.join(PARAM_NAMES)}")
        out[k] = float(v)
    return out


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "results" / "paper"), help="output folder (default results/paper)")
    ap.add_argument("--fast", action="store_true", help="short runs, coarse step (smoke test)")
    ap.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    ap.add_argument("--fit", default=str(ROOT / "results" / "fit" / "params.json"),
                    help="fitted parameters to use when the file exists (default results/fit/params.json)")
    ap.add_argument("--set", action="append", metavar="NAME=VALUE", help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        _say(f"{out} exists and is not a folder")
        return 2
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        _say(f"{out} is not empty; pass --overwrite to write into it")
        return 2

    import ieha_jax.runtime

    ieha_jax.runtime.use_compiled_loops()  # before JAX's first computation
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ieha_jax import RPM, Params, fill_efficiency

    t_start = time.perf_counter()
    cfg = FAST if args.fast else FULL
    overrides = _parse_set(args.set)
    params = Params().replace(**overrides)
    out.mkdir(parents=True, exist_ok=True)
    sim = _jitted_simulate()

    _say(f"{cfg.mode} mode; Fig. 4: open-loop steps of X ({cfg.fig4_duration} s, dt = {cfg.dt_open} s)")
    t4, tr4, tr4_0 = run_fig4(params, cfg, sim)
    m4 = fig4_metrics(t4, tr4, tr4_0, params)
    plot_fig4(out / "fig4_open_loop_steps.png", t4, tr4, tr4_0, params, m4)

    _say(f"Fig. 5: sine X and sine force ({cfg.fig5_duration} s)")
    t5, tr5 = run_fig5(params, cfg, sim)
    m5 = fig5_metrics(t5, tr5, params)
    plot_fig5(out / "fig5_sine_force.png", t5, tr5, params, m5)

    closed = {}
    for fig_no, xm, tag, fname in ((7, 1e-3, "1", "fig7_closed_loop_xmax1.png"),
                                   (8, 1.5e-3, "1.5", "fig8_closed_loop_xmax1p5.png")):
        runs = {}
        for reading in ("SI", "mm"):
            _say(f"Fig. {fig_no}: closed loop, X_max = {tag} mm, {reading} reading of the gains "
                 f"({cfg.closed_duration} s, dt = {cfg.dt_closed} s)")
            t, tr = run_closed(params, cfg, sim, xm, reading)
            runs[reading] = (t, tr)
            closed[f"{tag}_{reading}"] = closed_metrics(t, tr, params, cfg, xm)
        plot_closed(out / fname, fig_no, xm, runs, params, cfg,
                    {r: closed[f"{tag}_{r}"] for r in runs})

    from identification.tuning import top_speed

    v_top = top_speed(params, cfg.load)
    bound = {"top_speed": v_top, "min_travel_time": abs(cfg.y_step) / v_top}
    lin = {}
    for key, k in (("SI", 1.0), ("mm", 1e3), ("m_to_mm", 1e-3)):
        d = linear_loop(params, 0.01 * k, 0.3 * k)
        d.update(k_p=0.01 * k, k_i=0.3 * k,
                 label=GAIN_READINGS[key]["label"] if key in GAIN_READINGS else
                 "error in m, command in mm: X[mm] = 0.01 e[m] + 0.3 z[m s]")
        lin[key] = d

    _say("Figs. 9, 10: steady flow curves")
    from identification.data.csv_files import load_datasets
    from identification.data.synthetic import TRUE_VALUES

    p_fit, fit_source, fit_values, _ = fitted_params(params, Path(args.fit))
    speed_curve, pressure_curve = load_datasets([ROOT / "data" / "flow_vs_speed.csv",
                                                 ROOT / "data" / "flow_vs_pressure.csv"])
    p_ideal = Params.seed_ideal().replace(**overrides)
    synthetic = "SYNTHETIC" in (ROOT / "data" / "flow_vs_speed.csv").read_text()[:200]
    p_true = Params().replace(**TRUE_VALUES) if synthetic else None
    plot_fig9(out / "fig9_flow_vs_speed.png", speed_curve, p_fit, p_ideal, p_true)
    plot_fig10(out / "fig10_flow_vs_pressure.png", pressure_curve, p_fit, p_ideal, p_true)
    lpm = 60000.0
    E10 = float(np.median(pressure_curve.eccentricity))
    w10 = float(np.median(pressure_curve.speed))
    pmax = float(pressure_curve.pressure.max())
    i0 = int(np.argmin(pressure_curve.pressure))

    def rms(curve):
        pred = steady_prediction(p_fit, curve.speed, curve.pressure, curve.eccentricity)
        return float(np.sqrt(np.mean((lpm * (pred - curve.flow)) ** 2)))

    steady = {
        "E_fig10": E10,
        "speed_fig10_rpm": w10 / RPM,
        "q_ideal_lpm": lpm * float(ideal_prediction(p_ideal, w10, E10)),
        "q_fit_0bar_lpm": lpm * float(steady_prediction(p_fit, w10, 0.0, E10)),
        "q_fit_maxbar_lpm": lpm * float(steady_prediction(p_fit, w10, pmax, E10)),
        "q_data_0bar_lpm": lpm * float(pressure_curve.flow[i0]),
        "p_data_0bar_bar": 1e-5 * float(pressure_curve.pressure[i0]),
        "p_max_bar": 1e-5 * pmax,
        "eta_fill_3000": float(fill_efficiency(3000 * RPM, p_fit)),
        "leak_maxbar_lpm": lpm * float(p_fit.K_leak) * pmax,
        "rms_speed_lpm": rms(speed_curve),
        "rms_pressure_lpm": rms(pressure_curve),
        "eta_fill_min": float(fill_efficiency(float(speed_curve.speed.min()), p_fit)),
        "speed_min_rpm": float(speed_curve.speed.min()) / RPM,
    }

    R = {
        "config": {**dataclasses.asdict(cfg)},
        "overrides": overrides,
        "overrides_text": "" if not overrides else " with " + ", ".join(f"{k} = {v:g}" for k, v in overrides.items()),
        "fig4": m4, "fig5": m5, "closed": closed, "bound": bound, "linear": lin, "steady": steady,
        "fit_source": fit_source, "fit_values": fit_values, "hold_limit_N": barrel_hold_limit(params),
        "true_values": TRUE_VALUES if synthetic else None,
    }
    R["runtime_s"] = time.perf_counter() - t_start
    (out / "summary.md").write_text(render_summary(R))
    (out / "summary.json").write_text(json.dumps(R, indent=2, default=float, allow_nan=True))
    _say(f"wrote {out} in {R['runtime_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

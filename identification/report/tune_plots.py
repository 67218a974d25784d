"""The plots of a tuning run (``ieha tune``): step responses, cost history, the cost
landscape of the grid search, the rejection of the force step, the spread over drawn
parameter sets.

These figures use pyplot with the style below (not `report.common.new_figure`), so that
their PNG bytes stay those of the command before issue 12. Each function writes one PNG
file and returns its path.
"""

from __future__ import annotations

import numpy as np

_STYLE = {
    "seed": dict(color="#d95f02", lw=1.2, label="seed gains", zorder=3),
    "seed_xmax_1.5mm": dict(color="#7570b3", lw=1.1, ls="--", label="seed gains, X_max = 1.5 mm"),
    "tuned": dict(color="#1b9e77", lw=1.6, label="tuned gains", zorder=2),
}


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({
        "font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9, "legend.fontsize": 8,
        "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.spines.top": False, "axes.spines.right": False,
        "axes.grid": True, "grid.alpha": 0.25, "grid.linewidth": 0.6, "savefig.dpi": 200,
    })
    return plt


def _coincide(tr_a, tr_b) -> bool:
    ya, yb = np.asarray(tr_a.state.Y), np.asarray(tr_b.state.Y)
    xa, xb = np.asarray(tr_a.X), np.asarray(tr_b.X)
    return ya.shape == yb.shape and np.allclose(ya, yb, rtol=0, atol=1e-9) and np.allclose(xa, xb, rtol=0, atol=1e-9)


def plot_step_responses(path, scenario, bounds, runs, *, params, kp, ki):
    """Y, X, E, P_v and jerk of each run [(label, trajectory, X_max)]: the whole record and,
    when the record is long, a zoom on the first instants."""
    plt = _mpl()
    # A run identical to the seed's (X_max does not bind) is drawn once, with both labels.
    seed = next(r for r in runs if r[0] == "seed")
    merged = []
    for label, tr, xmax in runs:
        if label == "seed_xmax_1.5mm" and _coincide(tr, seed[1]):
            merged.append(("seed", None, xmax))
            continue
        merged.append((label, tr, xmax))
    seed_xmaxes = [xm for lab, _, xm in merged if lab == "seed"]
    runs = [r for r in merged if r[1] is not None]

    t_zoom = min(scenario.duration, max(0.05, 2.2 * bounds["min_travel_time"]))
    zoom = t_zoom < 0.6 * scenario.duration
    ncol = 2 if zoom else 1
    fig, axes = plt.subplots(5, ncol, figsize=(9.0 if zoom else 6.4, 9.0), sharex="col", squeeze=False,
                             gridspec_kw=dict(width_ratios=(1.6, 1.0) if zoom else (1.0,), hspace=0.1, wspace=0.2))
    dy = scenario.y_step * 1e3
    sgn = 1.0 if dy > 0 else -1.0
    windows = (scenario.duration, t_zoom) if zoom else (scenario.duration,)
    handles = []
    for col, tmax in enumerate(windows):
        ax = axes[:, col]
        ax[0].axhspan(0.98 * dy, 1.02 * dy, color="0.8", lw=0, zorder=0)
        ax[0].axhline(dy, color="k", lw=0.7, ls=":", zorder=1)
        ax[0].axvline(bounds["min_travel_time"], color="0.3", lw=0.8, ls="-.", zorder=1)
        if scenario.force:
            for a in ax:
                a.axvline(scenario.t_force, color="0.6", lw=0.7, ls="--", zorder=1)
        for label, tr, xmax in runs:
            st = _STYLE[label]
            if label == "tuned":
                lab = f"tuned gains: k_p = {kp:.3g} m/m, k_i = {ki:.2g} 1/s"
            elif label == "seed":
                xm = " and ".join(f"{x * 1e3:g}" for x in sorted(seed_xmaxes))
                lab = f"seed gains: k_p = 0.01, k_i = 0.3 (X_max = {xm} mm)"
            else:
                lab = st["label"]
            kw = {k_: v for k_, v in st.items() if k_ != "label"}
            t = np.asarray(tr.t)
            k = t <= tmax + 1e-12
            (h,) = ax[0].plot(t[k], np.asarray(tr.state.Y)[k] * 1e3, label=lab, **kw)
            if col == 0:
                handles.append(h)
            ax[1].plot(t[k], np.asarray(tr.X)[k] * 1e3, **kw)
            ax[2].plot(t[k], np.asarray(tr.state.E)[k] * 1e3, **kw)
            ax[3].plot(t[k], np.asarray(tr.state.P_v)[k] * 1e-5, **kw)
            ax[4].plot(t[k], np.asarray(tr.jerk)[k] * 1e-3, **kw)
        for xm in sorted({xmax for _, _, xmax in merged}):
            ax[1].axhline(sgn * xm * 1e3, color="0.45", lw=0.7, ls=":")
        ax[2].axhline(sgn * float(params.E_max) * 1e3, color="0.45", lw=0.7, ls=":")
        for a in ax[1:4]:
            a.axhline(0.0, color="0.6", lw=0.5)
        ax[-1].set_xlim(0.0, tmax)
        ax[-1].set_xlabel("time t [s]")
    labels = ("position\nY [mm]", "spool command\nX [mm]", "eccentricity\nE [mm]", "load pressure\nP$_v$ [bar]",
              "payload jerk\n[10$^3$ m/s$^3$]")
    for i, lab in enumerate(labels):
        axes[i, 0].set_ylabel(lab)
    last = axes[0, -1]
    last.annotate("top-speed\nbound", xy=(bounds["min_travel_time"], 0.02), xycoords=("data", "axes fraction"),
                  xytext=(4, 0), textcoords="offset points", fontsize=7, color="0.3", ha="left", va="bottom")
    last.annotate("2 % band", xy=(1.0, 1.02 * dy), xycoords=("axes fraction", "data"), xytext=(-3, 3),
                  textcoords="offset points", fontsize=7, color="0.3", ha="right", va="bottom")
    axes[2, -1].annotate("E$_{max}$", xy=(1.0, sgn * float(params.E_max) * 1e3), xycoords=("axes fraction", "data"),
                         xytext=(-3, -3 * sgn), textcoords="offset points", fontsize=7, color="0.3", ha="right",
                         va="top" if sgn > 0 else "bottom")
    axes[1, -1].annotate("X$_{max}$", xy=(1.0, sgn * max(x for _, _, x in merged) * 1e3),
                         xycoords=("axes fraction", "data"), xytext=(-3, -3 * sgn), textcoords="offset points",
                         fontsize=7, color="0.3", ha="right", va="top" if sgn > 0 else "bottom")
    if zoom:
        axes[0, 0].set_title("whole record", loc="left")
        axes[0, 1].set_title(f"first {t_zoom * 1e3:.0f} ms", loc="left")
    fig.legend(handles=handles, loc="lower center", ncol=1 if zoom else 1, frameon=False,
               bbox_to_anchor=(0.5, 0.905 if zoom else 0.9))
    fc = f", then F$_c$ = {scenario.force:g} N from {scenario.t_force:g} s" if scenario.force else ", no external force"
    fig.suptitle(f"Closed-loop response to a {dy:g} mm position step{fc}", y=0.985 if len(handles) > 2 else 0.97,
                 fontsize=10)
    fig.align_ylabels(axes[:, 0])
    fig.subplots_adjust(top=0.86 - 0.015 * max(0, len(handles) - 2))
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_cost_history(path, res, baseline, *, n_sets: int = 1, extra_baselines=()):
    """Objective and gains per iteration; best objective against simulations for gradient
    tuning and the derivative-free baseline(s)."""
    plt = _mpl()
    fig, (a, g, b) = plt.subplots(1, 3, figsize=(11.0, 3.3), gridspec_kw=dict(wspace=0.35))
    it = np.array([r.iteration for r in res.history])
    J = np.array([r.cost for r in res.history])
    green = _STYLE["tuned"]["color"]
    a.semilogy(it, J, "o-", color=green, ms=3.5, lw=1.3, label="objective J")
    a.axhline(res.cost_before, color=_STYLE["seed"]["color"], lw=0.9, ls="--", label="seed gains")
    a.set_xlabel("iteration")
    a.set_ylabel("objective J")
    a.set_title("(a) gradient tuning", loc="left")
    a.legend(frameon=False, loc="center right")
    g.semilogy(it, [r.kp for r in res.history], "o-", color="#1f78b4", ms=3, lw=1.2, label="k$_p$ [m/m]")
    g.semilogy(it, [r.ki for r in res.history], "s-", color="#e31a1c", ms=3, lw=1.2, label="k$_i$ [1/s]")
    g.set_xlabel("iteration")
    g.set_ylabel("gain")
    g.set_title("(b) gains", loc="left")
    g.legend(frameon=False)
    sims = np.array([r.simulations for r in res.history]) * n_sets
    b.loglog(sims, np.minimum.accumulate(J), "o-", color=green, ms=3.5, lw=1.3,
             label=f"gradient (L-BFGS): {sims[-1]} simulations")
    styles = iter([dict(color="0.3", ls="-"), dict(color="#7570b3", ls="--"), dict(color="0.6", ls=":")])
    for bl in ([baseline] if baseline is not None else []) + list(extra_baselines):
        tr = np.array(bl.trace, float)
        best = np.minimum.accumulate(np.where(np.isfinite(tr), tr, np.inf))
        n = np.arange(1, len(tr) + 1) * n_sets
        name = "Nelder-Mead" if bl.method == "nelder-mead" else "grid search"
        st = next(styles)
        b.loglog(n, best, lw=1.3, label=f"{name}: {bl.simulations * n_sets} simulations", **st)
        b.plot(n[-1], best[-1], "s", color=st["color"], ms=4)
    lo, hi = b.get_ylim()
    b.set_ylim(lo, hi * 6.0)  # room for the legend above the curves
    b.set_xlabel("simulations")
    b.set_ylabel("best objective so far")
    b.set_title("(c) cost of the search", loc="left")
    b.legend(frameon=False, loc="upper right", fontsize=7.5)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_landscape(path, baseline, res):
    """log10 J over (k_p, k_i) from the grid search, with the gradient path."""
    plt = _mpl()
    g = baseline.grid
    fig, ax = plt.subplots(figsize=(5.6, 4.4))
    # Colour: J over the best J found (grid or gradient), on a log scale whose levels
    # resolve the valley near the optimum (0.1 %) as well as the far field (x 1000).
    finite = np.where(np.isfinite(g["cost"]), g["cost"], np.nan)
    J_ref = min(float(np.nanmin(finite)), res.cost_after)
    ratio = np.maximum(finite / J_ref, 1.0)
    levels = np.array([1.0, 1.001, 1.003, 1.01, 1.03, 1.1, 1.3, 2.0, 5.0, 10.0, 30.0, 100.0, 300.0, 1e3, 1e4])
    levels = levels[: int(np.searchsorted(levels, np.nanmax(ratio))) + 1]
    from matplotlib.colors import BoundaryNorm

    cs = ax.contourf(g["kp"], g["ki"], ratio.T, levels=levels, cmap="viridis",
                     norm=BoundaryNorm(levels, 256), extend="max")
    cb = fig.colorbar(cs, ax=ax, ticks=levels)
    cb.ax.set_yticklabels([f"{v:g}" for v in levels])
    cb.set_label("J / J$_{best}$  (grid of %d x %d)" % ratio.shape)
    ax.set_xscale("log")
    ax.set_yscale("log")
    kp = np.array([r.kp for r in res.history])
    ki = np.array([r.ki for r in res.history])
    lo = g["ki"][0]
    ki_plot = np.maximum(ki, lo)
    kw = dict(clip_on=False, zorder=4)
    ax.plot(kp, ki_plot, "o-", color="w", ms=3, lw=1.0, label="gradient path", **kw)
    ax.plot(kp[0], ki_plot[0], "o", color=_STYLE["seed"]["color"], mec="w", ms=8, label="seed gains", **kw)
    ax.plot(kp[-1], ki_plot[-1], "*", color="#e7298a", mec="w", ms=13, label="tuned gains", **kw)
    ax.plot(baseline.kp, baseline.ki, "s", mfc="none", mec="#e6ab02", mew=1.5, ms=9, label="grid best", **kw)
    if ki.min() < lo:
        ax.annotate(f"path below the grid: k$_i$ down to {ki.min():.1g} 1/s", xy=(0.98, 0.02),
                    xycoords="axes fraction", ha="right", va="bottom", color="w", fontsize=7)
    ax.set_xlabel("k$_p$ [m/m]")
    ax.set_ylabel("k$_i$ [1/s]")
    ax.grid(False)
    leg = ax.legend(frameon=True, loc="upper left", fontsize=7, facecolor="0.15", edgecolor="none", framealpha=0.7)
    for t in leg.get_texts():
        t.set_color("w")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_disturbance(path, scenario, tuned_tr, *, kp, ki, S_v):
    """The tuned loop around the force step: Y_ref - Y [um], X and E [mm], P_v [bar]."""
    plt = _mpl()
    t0 = scenario.t_force
    fig, axes = plt.subplots(4, 1, figsize=(6.4, 6.4), sharex=True, gridspec_kw=dict(hspace=0.1))
    t = np.asarray(tuned_tr.t)
    k = (t >= t0 - 0.02) & (t <= min(scenario.duration, t0 + 0.25))
    tt = (t[k] - t0) * 1e3
    kw = {k_: v for k_, v in _STYLE["tuned"].items() if k_ != "label"}
    err = (np.asarray(tuned_tr.inputs.Y_ref) - np.asarray(tuned_tr.state.Y))[k] * 1e6
    axes[0].plot(tt, err, label=f"tuned gains: k_p = {kp:.3g} m/m, k_i = {ki:.2g} 1/s", **kw)
    band = 0.02 * abs(scenario.y_step) * 1e6
    if np.max(np.abs(err)) > 0.3 * band:
        axes[0].axhline(band, color="0.5", lw=0.7, ls=":")
    axes[1].plot(tt, np.asarray(tuned_tr.X)[k] * 1e3, **kw)
    axes[2].plot(tt, np.asarray(tuned_tr.state.E)[k] * 1e3, **kw)
    axes[3].plot(tt, np.asarray(tuned_tr.state.P_v)[k] * 1e-5, **kw)
    F = scenario.force_samples()[k]
    ax2 = axes[3].twinx()
    ax2.plot(tt, F, color="0.4", lw=0.9, ls="--")
    ax2.set_ylabel("F$_c$ [N] (dashed)", color="0.4")
    ax2.set_ylim(np.asarray(axes[3].get_ylim()) * 1e5 * S_v)  # F_c / S_v on the P_v scale
    ax2.spines["right"].set_visible(True)
    ax2.grid(False)
    for a, lab in zip(axes, ("error Y$_{ref}$ - Y [\u00b5m]", "spool command\nX [mm]", "eccentricity\nE [mm]",
                             "load pressure\nP$_v$ [bar]")):
        a.set_ylabel(lab)
        a.axvline(0.0, color="0.6", lw=0.7, ls="--")
    axes[-1].set_xlabel(f"time after the force step t - {t0:g} s [ms]")
    axes[0].legend(frameon=False, loc="upper right")
    fig.suptitle(f"Rejection of a {scenario.force:g} N load step (ramp {scenario.force_ramp * 1e3:g} ms); "
                 "the seed's gains have not settled by then", fontsize=9, y=0.94)
    fig.align_ylabels(axes)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)


def plot_robust(path, robust, scenario):
    """Y(t) on every drawn parameter set for the seed's and the tuned gains, and the spread
    of the sets around their mean response (``robust``: a `tuning.evaluate.RobustSpread`)."""
    plt = _mpl()
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 5.2), sharex=True, sharey="row",
                             gridspec_kw=dict(wspace=0.08, hspace=0.1, height_ratios=(1.4, 1.0)))
    t = robust.t
    dy = scenario.y_step * 1e3
    for col, label in enumerate(("seed", "tuned")):
        responses = getattr(robust, label)
        Y = responses.Y * 1e3
        ax, ax2 = axes[0, col], axes[1, col]
        ax.axhspan(0.98 * dy, 1.02 * dy, color="0.8", lw=0, zorder=0)
        for y in Y:
            ax.plot(t, y, color=_STYLE[label]["color"], lw=0.8, alpha=0.7)
            ax2.plot(t, (y - Y.mean(axis=0)) * 1e3, color=_STYLE[label]["color"], lw=0.8, alpha=0.7)
        J = responses.cost
        ax.set_title(f"{label} gains, {len(Y)} parameter sets\nJ = {np.mean(J):.4g} (mean), {np.max(J):.4g} (worst)",
                     loc="left")
        ax2.set_xlabel("time t [s]")
    axes[0, 0].set_ylabel("position Y [mm]")
    axes[1, 0].set_ylabel("Y - mean over the sets\n[\u00b5m]")
    fig.align_ylabels(axes[:, 0])
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return str(path)

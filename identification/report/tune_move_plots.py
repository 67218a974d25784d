"""The plots of a move tuning: the responses of the tuned points, and the front of
settling time against peak payload jerk with the seed's and the step-tuned gains and
the bounds. Each function writes one PNG and returns its path."""

from __future__ import annotations

import numpy as np

from .tune_plots import _mpl


def plot_move_responses(run, path) -> str:
    """Y and Y_ref, spool command X and payload jerk of the main point and the front's."""
    plt = _mpl()
    fig, axes = plt.subplots(3, 1, figsize=(7.0, 7.0), sharex=True)
    points = run.front or [run.main]
    cmap = plt.get_cmap("viridis")
    t_end = 0.0
    for i, p in enumerate(points):
        tr = p.trajectory
        t = np.asarray(tr.t)
        c = cmap(i / max(1, len(points) - 1))
        lab = "no limit" if p.jerk_limit is None else f"jerk <= {p.jerk_limit:.0f}"
        axes[0].plot(t, np.asarray(tr.state.Y) * 1e3, color=c, lw=1.2, label=lab)
        axes[0].plot(t, np.asarray(tr.inputs.Y_ref) * 1e3, color=c, lw=0.8, ls="--")
        axes[1].plot(t, np.asarray(tr.X) * 1e3, color=c, lw=1.0)
        axes[2].plot(t, np.asarray(tr.jerk), color=c, lw=0.8)
        ts = p.metrics.get("settling_time", np.inf)
        t_end = max(t_end, ts if np.isfinite(ts) else t[-1])
    axes[0].set_ylabel("Y (solid), Y_ref (dashed) [mm]")
    axes[1].set_ylabel("X [mm]")
    axes[2].set_ylabel("payload jerk [m/s^3]")
    axes[2].set_xlabel("time [s]")
    axes[0].legend(loc="lower right")
    axes[2].set_xlim(0.0, min(float(np.asarray(points[0].trajectory.t)[-1]), 1.6 * t_end))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def plot_front(run, doc, path) -> str:
    """Settling time against peak jerk: the front, the seed's and the step-tuned gains,
    the minimum-time bound and, per jerk limit, the jerk-limited bound of the reference."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    pts = [(p.peak_jerk, p.settling_time) for p in run.front]
    ax.plot([j for j, _ in pts], [t * 1e3 for _, t in pts], "o-", color="#1b9e77", lw=1.4,
            label=f"front ({run.problem.kind}, tuned k_p, k_i, k_ff)")
    for p in run.front:
        ax.axvline(p.jerk_limit, color="#1b9e77", lw=0.5, ls=":", alpha=0.6)
    limits = sorted(run.reach_bounds)
    if limits:
        grid = np.geomspace(min(limits) / 1.5, max(limits) * 30.0, 100)
        v = doc["bound"]["top_speed"]
        from ..tuning.front import reach_time_bound

        ax.plot(grid, [reach_time_bound(run.problem.scenario.y_step, v, J) * 1e3 for J in grid], color="0.4",
                lw=1.0, ls="--", label="jerk-limited minimum time of the reference")
        ax.plot(limits, [run.reach_bounds[J] * 1e3 for J in limits], "x", color="0.3",
                label="  ... at each jerk limit")
    b = doc["bound"].get("bang_reach_time")
    if b:
        ax.axhline(b * 1e3, color="k", lw=1.0, label=f"minimum-time bound ({b * 1e3:.0f} ms)")
    comp = doc["comparison"]
    dur = run.problem.scenario.duration
    for name, c, color in (("seed gains", comp["seed"], "#d95f02"), ("step-tuned gains", comp["step_tuned"], "#7570b3")):
        m = c["metrics"]
        ts = m.get("settling_time")
        shown = (ts if ts is not None else dur) * 1e3
        ax.plot([m.get("peak_jerk")], [shown], "s", color=color,
                label=name + ("" if ts is not None else f" (not settled in {dur:g} s)"))
    ax.set_xscale("log")
    ax.set_xlabel("peak payload jerk [m/s^3]")
    ax.set_ylabel("settling time (2 %) [ms]")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return str(path)


__all__ = ["plot_front", "plot_move_responses"]

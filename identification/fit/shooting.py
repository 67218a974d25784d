"""The first fit by multiple shooting (issue 24; Bock 1981, the PARFIT/VPLAN codes).

Single shooting simulates each trace from its first sample to its last: an error of the
starting parameters, or of a late-started trace's state and shaft phase, builds up along
the whole trace, and the fit's basin of attraction is narrow (a rich excitation, a
recording that starts in motion). Multiple shooting cuts every transient trace into
segments of a few milliseconds (`DEFAULT_SEGMENT_S`), each with its own initial state
as coordinates of the fit:

* every segment starts near the measured state (`segment_guesses`: the measured channels
  smoothed, their slopes, and the model's quasi-steady relations for the rest, as
  `initial_state.initial_state_guess` does at a trace's first sample), so no error has
  time to grow;
* the segments are simulated in parallel: one `jax.vmap` of a segment's scan, not one scan
  of the trace's length, with the exact Jacobian of each segment with respect to the
  parameters and its own state (one forward pass of n_free + 7 tangents; the Jacobian is
  block-sparse, each segment's rows depend on its own state only);
* the continuity defects (a segment's end state minus the next one's start, each state
  scaled by its range over the trace) are residual rows, weighted by a penalty raised
  round by round (`PENALTIES`) until they vanish (`DEFECT_TOL`): at the end the segments
  join into one trajectory, i.e. a single-shooting solution;
* a round from parameters far off can leave segments in a local minimum of their own
  (a segment's state walked off the data: `stuck_segments`), or walk a parameter down a
  flat direction of its log coordinate (`ran_off`): the stuck segments are restarted from
  their predecessors' ends (Bock's forward initialisation) and the round run again, and a
  run-off parameter is put back at its plausible range's end.

phi is not a segment coordinate: the valve chamber forgets it within microseconds, so it
is set from the barrel's force balance (`initial_state.quasi_static_phi`), as for a
fitted initial state. The shaft angle at a segment's start is the trace's phase theta0
plus the integral of the measured speed: theta0 is one coordinate of the trace where it
is fitted (``--initial-state fit``), else 0 (MODEL.md section 5).

The result is a start for single shooting (`stages.fit`): the physical coordinates and
each fitted trace's first-segment state and phase, in the single-shooting problem's
coordinates (`FitProblem.start_coords`). Every statistic (noise rounds, covariance,
profiles, comparison) is then that of the single-shooting fit, as before.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import PiecewiseLinearInputs, State, simulate
from ieha_jax.dynamics import rest_state

from ..data.gaps import present, present_index
from .objective import SEARCH_BOUNDS
from .initial_state import COORD_SCALES, initial_state_guess, quasi_static_phi, scan_angles
from .optimize import OptimResult, Tolerances, levenberg_marquardt
from .phase_scan import theta_columns
from .robust import mad_sigma

DEFAULT_SEGMENT_S = 10e-3
"""Segment length [s]. Long enough that each segment's data determine its state (the
payload's time constant m / b_v is ~15 ms, the pressure's response ~1 ms) and that the
segments' number stays small (a 200 ms trace: 20 segments, 100 state coordinates);
short enough that the error of the starting parameters does not build up within one.
Measured at this length only (data/realistic: docs/multiple-shooting.md); the tests use 5 ms."""
MIN_SEGMENT_SAMPLES = 8
"""A segment spans at least this many samples (a slow recording)."""

STATE_FIELDS = ("E", "dE", "Y", "dY", "P_v", "z")
"""A segment's initial state in the order of the defects (phi is not a coordinate)."""
SEGMENT_SCALES = {**COORD_SCALES, "Y": 1e-3}
"""A segment coordinate is its field divided by this (SI): O(1) steps."""
PENALTIES = (1e1, 1e3, 1e4)
"""The continuity penalty of each round (defect rows = penalty * defect / range).
Measured on data/realistic (docs/multiple-shooting.md): 10, 100, 1000, 10000 took 73
iterations to the same single-shooting optimum that 10, 1000 reach in 15."""
DEFECT_TOL = 2e-3
"""The segments have joined when no defect exceeds this fraction of its state's range
(single shooting from defects of 2e-3 converges in 16 iterations on data/realistic,
from 3e-4 in 13, from 9e-3 in 20)."""
ROUND_TOL = Tolerances(xtol=1e-8, ftol=1e-4, gtol=1e-8, decrement=1.0, max_iter=30, max_step=3.0)
"""Each penalty round's tolerances: a start for single shooting, not an estimate (a
Gauss-Newton step below 1.4 of the shooting problem's standard errors ends a round;
0.14, decrement 1e-2, cost twice the iterations for the same start)."""
STUCK_SCALE = 3.0
"""A segment is stuck after a round when one of its channels' residual scale (1.4826 times
the median absolute residual over the segment's rows, in noise levels) exceeds this, the
threshold of `first_fit.wrong_basin`: its own state wandered off the data while the parameters
were far off, into a local minimum of the segments' problem (data/realistic from starts with
C_d at a bound: one segment of 20 at 30 noise levels on e_mm, the others near 1). The
median: a spike does not make a segment stuck; nor is a padded last one of < 4 samples."""
MAX_RESETS = 3
"""Rounds of resetting stuck segments at one penalty (`reset_stuck_segments`)."""
RUNAWAY_FACTOR = 10.0
"""A loss parameter more than this factor beyond its plausible range after a round has run
off (`into_search_bounds`)."""
_CHANNEL_STATE = {"y_mm": "Y", "p_bar": "P_v", "e_mm": "E"}


@dataclasses.dataclass(frozen=True)
class SegmentedTrace:
    """One trace cut into ``n_segments`` segments of ``length`` sample intervals (padded at
    its end by held inputs, whose rows are dropped)."""

    experiment: int
    inputs: PiecewiseLinearInputs
    """Batched: every field of shape (n_segments, length + 1)."""
    length: int
    n_samples: int
    channels: tuple[str, ...]
    fields: tuple[str, ...]
    """The segment coordinates' fields (z in closed loop only)."""
    guesses: np.ndarray
    """(n_segments, 7) first guesses: `STATE_FIELDS` (SI) and theta0."""
    ranges: np.ndarray
    """(len(STATE_FIELDS),) each state's range over the trace: the defects' scale."""
    n_substeps: int
    dt: float
    method: str
    block: int | None
    """Index of this trace's block in ``problem.initial`` (fitted first state), or None (rest)."""

    @property
    def n_segments(self) -> int:
        return self.guesses.shape[0]

    def row_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(segment, local sample) of each of the trace's samples: a segment predicts its
        own start and the samples before the next one; the last one its end too."""
        j = np.arange(self.n_samples)
        k = np.minimum(j // self.length, self.n_segments - 1)
        return k, j - k * self.length


def segment_length(trace, segment_s: float) -> int:
    """Sample intervals per segment for a trace (at least `MIN_SEGMENT_SAMPLES`)."""
    h = float(np.median(np.diff(np.asarray(trace.t, dtype=float))))
    return max(MIN_SEGMENT_SAMPLES, int(round(segment_s / h)))


def segment_trace(experiment_index: int, experiment, params, segment_s: float, block: int | None) -> SegmentedTrace:
    """The trace of an `Experiment` cut into segments, with each segment's first guess."""
    trace, sim = experiment.dataset, experiment.simulation
    t = np.asarray(trace.t, dtype=float)
    n = t.size
    L = min(segment_length(trace, segment_s), n - 1)
    K = int(math.ceil((n - 1) / L))
    m = K * L + 1
    h = t[-1] - t[-2]
    pad = lambda a: np.concatenate([np.asarray(a, float), np.full(m - n, float(np.asarray(a)[-1]))])  # noqa: E731
    t_pad = np.concatenate([t, t[-1] + h * np.arange(1, m - n + 1)])
    if trace.closed_loop:
        full = PiecewiseLinearInputs.closed_loop(t_pad, pad(trace.Y_ref), pad(trace.F_c), pad(trace.omega))
    else:
        full = PiecewiseLinearInputs.open_loop(t_pad, pad(trace.X), pad(trace.F_c), pad(trace.omega))
    idx = np.arange(K)[:, None] * L + np.arange(L + 1)[None, :]
    batched = jax.tree_util.tree_map(lambda a: a[idx], full)
    guesses = segment_guesses(trace, params, L, K)
    ranges = _state_ranges(guesses)
    fields = ("E", "dE", "Y", "dY", "P_v") + (("z",) if trace.closed_loop else ())
    return SegmentedTrace(experiment_index, batched, L, n, tuple(c for c in _CHANNEL_STATE if c in experiment.measured),
                          fields, guesses, ranges, sim.n_substeps, sim.dt, sim.method, block)


def segment_guesses(trace, params, length: int, n_segments: int) -> np.ndarray:
    """(n_segments, 7): each segment's state at its first sample (`STATE_FIELDS`, SI) from
    the samples that follow it (`initial_state.initial_state_guess`: smoothed values and
    slopes of the measured channels, dY from the chamber's flow balance, z from the PI
    law), Y from the smoothed ``y_mm``; theta0 0. Segment 0 is the guess at the trace's
    first sample (Y = 0 by MODEL.md's convention)."""
    out = np.zeros((n_segments, 7))
    for k in range(n_segments):
        a = min(k * length, trace.t.size - 8)
        part = _slice_trace(trace, a)
        s = initial_state_guess(part, params)
        Y = 0.0
        if k > 0 and "y_mm" in trace.measured:
            Y = _smoothed_start(part.t, part.measured["y_mm"])
        z = s.z
        if trace.closed_loop:  # the PI law's error at this segment: Y_ref - Y, not Y_ref alone
            z = s.z + float(params.k_p) * Y / float(params.k_i)
        out[k] = [s.E, s.dE, Y, s.dY, s.P_v, z, 0.0]
    return out


def _slice_trace(trace, a: int):
    """The trace from sample ``a`` on (what `initial_state_guess` reads at a segment)."""
    cut = (lambda v: None if v is None else np.asarray(v)[a:])  # noqa: E731
    return dataclasses.replace(trace, t=np.asarray(trace.t)[a:], X=cut(trace.X), Y_ref=cut(trace.Y_ref),
                               F_c=cut(trace.F_c), omega=cut(trace.omega),
                               measured={c: cut(v) for c, v in trace.measured.items()}, rows=cut(trace.rows))


def _smoothed_start(t, values, window_s: float = 1.5e-3) -> float:
    """The value at t[0] of a least-squares line through the samples present within ``window_s``."""
    tt, vv = (np.asarray(a, float)[present(values)] for a in (t, values))  # missing samples left out
    n = max(4, int(np.searchsorted(tt - float(t[0]), window_s, side="right")))
    return float(np.polyfit(tt[:n] - float(t[0]), vv[:n], 1)[1]) if tt.size > 1 else 0.0


def _state_ranges(guesses: np.ndarray) -> np.ndarray:
    """Each state's range over the segments' guesses, at least its coordinate scale
    (a state at rest has no range of its own)."""
    floor = np.array([SEGMENT_SCALES[f] for f in STATE_FIELDS])
    return np.maximum(np.ptp(guesses[:, :6], axis=0), floor)


# --- the compiled segments ----------------------------------------------------------

def _segment_function(problem, seg: SegmentedTrace) -> Callable:
    """(u_phys, x7, inputs) -> (predictions (length + 1, channels), end state (6,)) of one
    segment from state x7 = `STATE_FIELDS` and theta0 (traceable)."""
    def one(u_phys, x7, inputs):
        params = problem.params_of(u_phys)
        inputs = inputs.with_initial_angle(x7[6])
        E, dE, Y, dY, P_v, z = (x7[i] for i in range(6))
        phi = quasi_static_phi(E, dE, P_v, inputs.theta[0], params)
        traj = simulate(inputs, params, dt=seg.dt, method=seg.method, n_substeps=seg.n_substeps,
                        initial_state=State(E=E, dE=dE, phi=phi, Y=Y, dY=dY, P_v=P_v, z=z))
        st = traj.state
        pred = jnp.stack([getattr(st, _CHANNEL_STATE[c]) for c in seg.channels], axis=-1)
        end = jnp.stack([getattr(st, f)[-1] for f in STATE_FIELDS])
        return pred, end
    return one


def _group_evaluation(problem, group: list[SegmentedTrace]) -> Callable:
    """(u_phys, X0 (segments, 7), inputs) -> predictions, ends and their Jacobians with
    respect to u_phys and each segment's own x7, for the segments of traces that step
    alike (`_group_key`) stacked: one vmapped forward pass for all of them. Where a trace
    starts at rest, its segment 0's state is MODEL.md's rest state (a function of the
    parameters: its chain rule is added)."""
    one = _segment_function(problem, group[0])
    with_jac = jax.vmap(jax.jacfwd(lambda up, x, inp: (one(up, x, inp),) * 2, argnums=(0, 1), has_aux=True),
                        in_axes=(None, 0, 0))
    closed = bool(group[0].inputs.closed_loop)
    firsts = np.cumsum([0] + [s.n_segments for s in group])[:-1]
    # At rest: no fitted first state, or a fitted shaft phase alone (its theta0 is x7[6]).
    rest_at = [int(f) for f, s in zip(firsts, group) if s.block is None or problem.initial[s.block].phase_only]

    def rest6(up, inputs):
        """The rest states (len(rest_at), 6) of the traces that start at rest."""
        u0 = jax.tree_util.tree_map(lambda a: a[np.asarray(rest_at), 0], inputs.values_at_samples())
        s = jax.vmap(lambda v: rest_state(v, problem.params_of(up), closed_loop=closed))(u0)
        return jnp.stack([jnp.asarray(getattr(s, f), dtype=float) * jnp.ones(len(rest_at)) for f in STATE_FIELDS],
                         axis=-1)

    def evaluate(up, X0, inputs):
        if rest_at:
            X0 = X0.at[np.asarray(rest_at), :6].set(rest6(up, inputs))
        ((Jp_pred, Jx_pred), (Jp_end, Jx_end)), (pred, end) = with_jac(up, X0, inputs)
        if rest_at:
            at = np.asarray(rest_at)
            d_rest = jax.jacfwd(rest6)(up, inputs)  # (rest traces, 6, n_free)
            Jp_pred = Jp_pred.at[at].add(jnp.einsum("klcs,ksp->klcp", Jx_pred[at][..., :6], d_rest))
            Jp_end = Jp_end.at[at].add(jnp.einsum("kfs,ksp->kfp", Jx_end[at][..., :6], d_rest))
        return pred, end, Jp_pred, Jx_pred, Jp_end, Jx_end
    return evaluate


def _group_key(s: SegmentedTrace) -> tuple:
    """Segments with equal keys run in one vmap: the same shapes and static choices."""
    return (s.length, s.n_substeps, bool(s.inputs.closed_loop), s.dt, s.method, s.channels)


@dataclasses.dataclass(frozen=True)
class ShootingProblem:
    """The multiple-shooting least-squares problem over a `FitProblem`'s experiments.

    Its coordinates are the single-shooting problem's (physical, then each fitted trace's
    first-state block) followed by each segmented trace's segments 1.. (``fields`` each,
    `SEGMENT_SCALES`); its rows are the single-shooting problem's, in `FitProblem.blocks`
    order, followed by the continuity defects."""

    problem: object
    traces: tuple[SegmentedTrace, ...]
    evaluate: Callable
    """Compiled: (u_phys, X0s, inputs) -> per trace the outputs of `_trace_evaluation`, and
    the steady curves' predictions with their Jacobian."""
    compile_s: float = 0.0
    """Seconds to trace and compile ``evaluate`` (ahead of its first call; loaded from the
    persistent compilation cache where one is set and holds it)."""

    @property
    def n_single(self) -> int:
        """Coordinates of the single-shooting problem (the first of u)."""
        return self.problem.n_free + sum(b.size for b in self.problem.initial)

    def segment_columns(self) -> list[int]:
        """First column of each trace's segment coordinates."""
        out, k = [], self.n_single
        for s in self.traces:
            out.append(k)
            k += (s.n_segments - 1) * len(s.fields)
        return out

    def start(self, u_single: np.ndarray) -> np.ndarray:
        """u of the multiple-shooting problem from a single-shooting start and the
        segments' guesses."""
        parts = [np.asarray(u_single, dtype=float)]
        for s in self.traces:
            cols = [STATE_FIELDS.index(f) for f in s.fields]
            parts.append((s.guesses[1:, cols] / np.array([SEGMENT_SCALES[f] for f in s.fields])).ravel())
        return np.concatenate(parts)


def build(problem, segment_s: float = DEFAULT_SEGMENT_S) -> ShootingProblem:
    """The `ShootingProblem` of a `FitProblem` (traces of `PiecewiseLinearInputs` only)."""
    params = problem.params_of(jnp.asarray(problem.start_coords()))
    block_of = {b.experiment: j for j, b in enumerate(problem.initial)}
    traces = tuple(segment_trace(i, e, params, segment_s, block_of.get(i))
                   for i, e in enumerate(problem.experiments) if e.simulation is not None)
    groups: dict[tuple, list[int]] = {}
    for k, s in enumerate(traces):
        groups.setdefault(_group_key(s), []).append(k)
    members = list(groups.values())
    evaluations = [_group_evaluation(problem, [traces[k] for k in ks]) for ks in members]
    steady = [(i, e) for i, e in enumerate(problem.experiments) if e.simulation is None]

    def steady_rows(up, inputs):
        params = problem.params_of(up)
        return [e.predict_from(params, inp)["flow_lpm"] for (_, e), inp in zip(steady, inputs)]

    def evaluate(up, X0s, group_inputs, steady_inputs):
        outs = [ev(up, jnp.concatenate([X0s[k] for k in ks]), inp)
                for ev, ks, inp in zip(evaluations, members, group_inputs)]
        flows = steady_rows(up, steady_inputs)
        J_flows = jax.jacfwd(steady_rows)(up, steady_inputs) if steady else []
        return outs, flows, J_flows

    steady_inputs = tuple(e.inputs for _, e in steady)
    cat = lambda *a: jnp.concatenate(a)  # noqa: E731
    group_inputs = tuple(jax.tree_util.tree_map(cat, *[traces[k].inputs for k in ks]) for ks in members)
    # Compiled ahead of the first call, so that its time is told apart from the fit's
    # (the same argument types as `residuals_and_jacobian` passes: float64 arrays).
    t0 = time.perf_counter()
    example = (jnp.zeros(problem.n_free), tuple(jnp.zeros((s.n_segments, 7)) for s in traces))
    compiled = jax.jit(evaluate).lower(*example, group_inputs, steady_inputs).compile()
    compile_s = time.perf_counter() - t0

    def run(up, X0s):
        outs, flows, J_flows = compiled(up, X0s, group_inputs, steady_inputs)
        per_trace = [None] * len(traces)
        for ks, out in zip(members, outs):
            first = 0
            for k in ks:
                n = traces[k].n_segments
                per_trace[k] = tuple(np.asarray(a)[first:first + n] for a in out)
                first += n
        return per_trace, flows, J_flows
    return ShootingProblem(problem, traces, run, compile_s)


# --- residuals, Jacobian and the penalty rounds -------------------------------------

def _column_maps(sp: ShootingProblem, s: SegmentedTrace, seg_col: int) -> tuple[np.ndarray, np.ndarray]:
    """(columns (n_segments, 7), scales (n_segments, 7)): the column of u that each segment's
    x7 entry is (its coordinate times the scale), -1 where it is none (a rest start)."""
    K = s.n_segments
    cols, scales = np.full((K, 7), -1), np.zeros((K, 7))
    theta_col = -1
    if s.block is not None:
        k = sp.problem.n_free + sum(b.size for b in sp.problem.initial[:s.block])
        b = sp.problem.initial[s.block]
        for j, f in enumerate(b.fields):
            if f == "speed":  # a speed offset: held at its value by the segments (single shooting fits it)
                continue
            i = 6 if f == "theta" else STATE_FIELDS.index(f)
            cols[0, i], scales[0, i] = k + j, COORD_SCALES[f]
        theta_col = cols[0, 6]
    for kk in range(1, K):
        for j, f in enumerate(s.fields):
            i = STATE_FIELDS.index(f)
            cols[kk, i], scales[kk, i] = seg_col + (kk - 1) * len(s.fields) + j, SEGMENT_SCALES[f]
        cols[kk, 6], scales[kk, 6] = theta_col, 1.0 if theta_col >= 0 else 0.0
    return cols, scales


def _x0(u: np.ndarray, cols: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Each segment's x7 from u (0 where no coordinate: MODEL.md's rest, theta0 = 0)."""
    return np.where(cols >= 0, u[np.maximum(cols, 0)] * scales, 0.0)


def residuals_and_jacobian(sp: ShootingProblem, u, sigma_si: dict, penalty: float):
    """(r, J, defects): the single-shooting problem's rows (`FitProblem.residuals`' order)
    predicted segment by segment, then the continuity defects times ``penalty``; and the
    largest defect as a fraction of its state's range."""
    problem = sp.problem
    u = np.asarray(u, dtype=float)
    maps = [_column_maps(sp, s, c) for s, c in zip(sp.traces, sp.segment_columns())]
    X0s = tuple(jnp.asarray(_x0(u, c, sc)) for c, sc in maps)
    per_trace, flows, J_flows = sp.evaluate(jnp.asarray(u[:problem.n_free]), X0s)
    n_rows = sum(sl.stop - sl.start for _, _, sl in problem.blocks())
    n_def = sum((s.n_segments - 1) * len(s.fields) for s in sp.traces)
    r, J = np.zeros(n_rows + n_def), np.zeros((n_rows + n_def, u.size))
    n_free = problem.n_free
    of_trace = {s.experiment: k for k, s in enumerate(sp.traces)}
    steady_at = {i: k for k, i in enumerate(i for i, e in enumerate(problem.experiments) if e.simulation is None)}
    for e, c, sl in problem.blocks():
        sig = float(sigma_si[c])
        meas = np.asarray(problem.experiments[e].measured[c], dtype=float)
        j = present_index(meas)  # the samples present: a missing one has no row (issue 38)
        if e in steady_at:
            r[sl] = (np.asarray(flows[steady_at[e]])[j] - meas[j]) / sig
            J[sl, :n_free] = np.asarray(J_flows[steady_at[e]])[j] / sig
            continue
        s = sp.traces[of_trace[e]]
        cols, scales = maps[of_trace[e]]
        pred, _, Jp_pred, Jx_pred, _, _ = (np.asarray(a) for a in per_trace[of_trace[e]])
        ci = s.channels.index(c)
        kk, loc = (a[j] for a in s.row_index())
        rows = np.arange(sl.start, sl.stop)
        r[sl] = (pred[kk, loc, ci] - meas[j]) / sig
        J[sl, :n_free] = Jp_pred[kk, loc, ci, :] / sig
        for i in range(7):
            m = cols[kk, i] >= 0
            np.add.at(J, (rows[m], cols[kk[m], i]), Jx_pred[kk[m], loc[m], ci, i] * scales[kk[m], i] / sig)
    worst, row = 0.0, n_rows
    for s, (cols, scales), out in zip(sp.traces, maps, per_trace):
        _, end, _, _, Jp_end, Jx_end = (np.asarray(a) for a in out)
        X0 = _x0(u, cols, scales)
        for k in range(s.n_segments - 1):
            for f in s.fields:
                i = STATE_FIELDS.index(f)
                w = penalty / s.ranges[i]
                d = (end[k, i] - X0[k + 1, i]) / s.ranges[i]
                worst = max(worst, abs(d))
                r[row] = penalty * d
                J[row, :n_free] = Jp_end[k, i, :] * w
                for j in range(7):
                    if cols[k, j] >= 0:
                        J[row, cols[k, j]] += Jx_end[k, i, j] * scales[k, j] * w
                J[row, cols[k + 1, i]] -= scales[k + 1, i] * w
                row += 1
    return r, J, worst


def _measurement_rows(out: OptimResult, n_rows: int, model) -> np.ndarray:
    """The measurement rows in noise levels at a round's result (offsets eliminated by
    ``model``), before the robust loss's transform: from the rows the optimiser saw."""
    r = np.asarray(out.r)[:n_rows]
    return model.residuals_of(r) if model is not None and model.active else r


def stuck_segments(sp: ShootingProblem, r: np.ndarray) -> list[tuple[int, int]]:
    """(trace, segment) of each segment after the first whose residual scale on some
    channel exceeds `STUCK_SCALE` (``r``: `_measurement_rows`)."""
    of_trace = {s.experiment: k for k, s in enumerate(sp.traces)}
    out = set()
    for e, c, sl in sp.problem.blocks():
        if e not in of_trace:
            continue
        s = sp.traces[of_trace[e]]
        kk = s.row_index()[0][present_index(sp.problem.experiments[e].measured[c])]
        for k in range(1, s.n_segments):
            part = r[sl][kk == k]
            if part.size >= MIN_SEGMENT_SAMPLES // 2 and mad_sigma(part) > STUCK_SCALE:
                out.add((of_trace[e], k))
    return sorted(out)


def reset_stuck_segments(sp: ShootingProblem, u: np.ndarray, stuck: list[tuple[int, int]]) -> np.ndarray:
    """u with each stuck segment's state set to its predecessor's end state (the defect
    between them closed by shooting forward: Bock's initialisation), earliest first, so a
    run of stuck segments is shot through from the last good one."""
    u = np.asarray(u, dtype=float).copy()
    maps = [_column_maps(sp, s, c) for s, c in zip(sp.traces, sp.segment_columns())]
    todo = sorted(stuck)
    while todo:  # each pass resets at least each trace's earliest stuck segment
        X0s = tuple(jnp.asarray(_x0(u, c, sc)) for c, sc in maps)
        per_trace = sp.evaluate(jnp.asarray(u[:sp.problem.n_free]), X0s)[0]
        later = []
        for t, k in todo:
            if (t, k - 1) in todo:  # its predecessor's end moves with the predecessor's reset
                later.append((t, k))
                continue
            end = np.asarray(per_trace[t][1])[k - 1]
            cols, scales = maps[t]
            for i in range(6):
                if cols[k, i] >= 0:
                    u[cols[k, i]] = end[i] / scales[k, i]
        todo = later
    return u


def ran_off(problem, u: np.ndarray) -> dict[str, float]:
    """{name: value} of the loss parameters more than `RUNAWAY_FACTOR` beyond their
    plausible ranges (`objective.SEARCH_BOUNDS`) at u.

    In log coordinates a parameter whose effect vanishes as it shrinks (b_e -> 0) has a
    flat direction to -inf: from starts far off (data/realistic with C_d at 0.3) a
    penalty round walks b_e down to 1e-4 .. 1e-7 at its iteration cap, and single
    shooting from there stops on the flat, "converged" with an infinite standard error."""
    out = {}
    for i, n in enumerate(problem.free):
        if n in SEARCH_BOUNDS:
            lo, hi = SEARCH_BOUNDS[n]
            v = float(problem.transforms[n].to_value(u[i]))
            if not lo / RUNAWAY_FACTOR <= v <= hi * RUNAWAY_FACTOR:
                out[n] = v
    return out


def into_search_bounds(problem, u: np.ndarray, say: Callable[[str], None],
                       stage: str = "multiple shooting") -> np.ndarray:
    """u with each parameter that ran off (`ran_off`) put back at its plausible range's nearer end
    (said as ``stage``'s), from where the next round returns to the data's value (not held)."""
    u = np.asarray(u, dtype=float).copy()
    for n, v in ran_off(problem, u).items():
        lo, hi = SEARCH_BOUNDS[n]
        w = min(max(v, lo), hi)
        say(f"{stage}: {n} ran off to {v:.3g}, beyond its plausible range [{lo:g}, {hi:g}]; back at {w:g}")
        u[problem.free.index(n)] = float(problem.transforms[n].to_coord(w))
    return u


def shooting_fit(sp: ShootingProblem, u_single: np.ndarray, sigma_si: dict, *, model=None,
                 say: Callable[[str], None] = lambda s: None,
                 on_iteration: Callable | None = None,
                 deadline: float | None = None) -> tuple[np.ndarray, OptimResult, float]:
    """The multiple-shooting fit from a single-shooting start: least squares (``model``: a
    `residual_model.ResidualModel` of offsets, applied to the measurement rows) at each
    penalty of `PENALTIES` in turn, until the largest defect is below `DEFECT_TOL`. After
    each round's least squares, segments off the data (`stuck_segments`) are restarted from
    their predecessors' ends and the round run again, kept where it lowers the cost (at most
    `MAX_RESETS` times), and parameters that ran off (`ran_off`) are put back in range.

    ``deadline`` (a `time.perf_counter` time): no round starts after it, and a run stops at it.
    Returns (u of the single-shooting problem, the last round's result, the largest defect)."""
    u = sp.start(u_single)
    n_rows = sum(sl.stop - sl.start for _, _, sl in sp.problem.blocks())
    sigma_vec = jnp.asarray([sigma_si[c] for c in sp.problem.channels])
    out, worst = None, math.inf
    for penalty in PENALTIES:
        t0 = time.perf_counter()

        def res_jac(v, _s, penalty=penalty):
            r, J, _ = residuals_and_jacobian(sp, v, sigma_si, penalty)
            if model is not None and model.active:
                r[:n_rows], J[:n_rows] = model.apply(r[:n_rows], J[:n_rows])
            return r, J

        out = levenberg_marquardt(None, res_jac, u, sigma_vec, tol=ROUND_TOL, callback=on_iteration,
                                  deadline=deadline)
        if not math.isfinite(out.cost):
            break
        for _ in range(MAX_RESETS if out.status != "budget" else 0):
            stuck = stuck_segments(sp, _measurement_rows(out, n_rows, model))
            if not stuck:
                break
            again = levenberg_marquardt(None, res_jac, reset_stuck_segments(sp, out.u, stuck), sigma_vec,
                                        tol=ROUND_TOL, callback=on_iteration, deadline=deadline)
            say(f"multiple shooting, penalty {penalty:g}: {len(stuck)} segment(s) off the data (residual scale "
                f"> {STUCK_SCALE:g} noise levels) restarted from their predecessors' ends: cost {out.cost:.6g} -> "
                f"{again.cost:.6g}" + ("" if again.cost < out.cost else ", not kept"))
            if not again.cost < out.cost:
                break
            out = again
        u = into_search_bounds(sp.problem, out.u, say)
        worst = residuals_and_jacobian(sp, u, sigma_si, penalty)[2]
        say(f"multiple shooting, penalty {penalty:g}: cost {out.cost:.6g}, {out.iterations} iterations, "
            f"largest defect {worst:.2e} of its range ({time.perf_counter() - t0:.1f} s)")
        if worst < DEFECT_TOL:
            break
        if deadline is not None and time.perf_counter() > deadline:
            say("multiple shooting: cut short at its time budget; single shooting starts from there")
            break
    else:
        say(f"multiple shooting: the last penalty left a defect of {worst:.2e} of its range (> {DEFECT_TOL:g}); "
            "single shooting starts from there")
    return u[:sp.n_single], out, worst


def best_phases(sp: ShootingProblem, u_single: np.ndarray, sigma_si: dict, deadline=None) -> np.ndarray:
    """u_single with each fitted trace's shaft phase the best of `initial_state.scan_angles` by
    the multiple-shooting cost of its own rows (periodic in the phase: a step from the wrong
    half-turn climbs the wrong side); u_single as it is where the scan passes ``deadline``."""
    problem = sp.problem
    u = np.asarray(u_single, dtype=float).copy()
    theta_at = {b.experiment: col for b, col in zip(problem.initial, theta_columns(problem))}
    rows_of = {}
    if not theta_at:
        return u
    for e, _, sl in problem.blocks():
        rows_of.setdefault(e, []).append(np.arange(sl.start, sl.stop))
    angles = scan_angles()
    costs = {e: [] for e in theta_at}
    for a in angles:
        if deadline is not None and time.perf_counter() > deadline:
            return np.asarray(u_single, dtype=float)
        v = u.copy()
        v[list(theta_at.values())] = a
        r = residuals_and_jacobian(sp, sp.start(v), sigma_si, 0.0)[0]
        for e in theta_at:
            rr = r[np.concatenate(rows_of[e])]
            costs[e].append(float(rr @ rr) if np.all(np.isfinite(rr)) else math.inf)
    for e, col in theta_at.items():
        u[col] = angles[int(np.argmin(costs[e]))]
    return u

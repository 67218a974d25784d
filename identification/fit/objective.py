"""Weighted least-squares objective over any number of experiments (issue 3, item 2).

The free parameters are mapped to unconstrained coordinates u (`transforms`): the
positive unknowns in log space, C_d (a discharge coefficient, in (0, 1)) through a
logit. The residual vector stacks, for every experiment and measured channel,
(prediction - measurement) / sigma_channel, with one noise level per channel
(flow_lpm, y_mm, p_bar, e_mm) shared by all files.

A missing sample of a channel (NaN in ``measured``: a channel logged at a lower rate, a
dropped sample; issue 38, `identification.data.gaps`) has no residual row: the rows are
the samples present (`FitProblem.blocks`), so the noise levels, the likelihood's N_c and
every count see only those. The compiled program keeps the file's whole grid (its shapes
those of a file without gaps, so both share one program): there a missing sample's row is
0, with a zero Jacobian row, and `buckets.padding_of` drops it after every call.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import PARAM_NAMES, UNKNOWN_PARAMS, VARIANT_PARAMS, Params, canonical_mechanisms, param_info

from .buckets import padding_of
from ..data.csv_files import CHANNEL_UNIT_LABELS
from ..data.experiments import CHANNEL_SI, Experiment, experiment_inputs, predict_all
from ..data.gaps import count_present, has_gaps, present, present_index, sample_grid, second_differences
from .sensor_lag import lag_traces, lagged_predictions, start_lag
from .transforms import Transform

CHANNELS = ("flow_lpm", "y_mm", "p_bar", "e_mm")

SEARCH_BOUNDS = {
    "C_d": (0.3, 0.95),
    "K_leak": (1e-15, 1e-12),
    "omega_c": (1.0, 300.0),
    "F_C": (0.1, 100.0),
    "b_v": (10.0, 1e4),
    "b_e": (0.01, 50.0),
    "F_S": (0.1, 300.0),
    "v_s": (1e-3, 5e-2),
    "K_t": (0.0, 1e-9),
    "n_fill": (1.0, 5.0),
}
"""Plausible ranges of the unknowns (and of the variants' parameters, MODEL.md section 6's
typical magnitudes widened) for a prototype of this size: random starts of
``--starts`` are drawn log-uniformly inside them (a freed known parameter gets
[default / 2, default * 2])."""

NOISE_FLOOR_RELATIVE = 1e-6
"""Smallest noise level of a channel, as a fraction of its data scale (`noise_floor`).

A simulation in float64 reproduces its own output to ~1e-13 of scale, while the fit's
own step leaves errors near 1e-5 of range (`experiments.FIT_DT`) and a bench sensor
resolves no finer than ~1.5e-5 of its full range (16 bits): 1e-6 lies between, so it
never binds on measured data (on data/ the estimates are 1e-3 to 1e-2 of scale) and binds
exactly when the residuals are round-off, i.e. the file is the model's own output.
`noise_guess` uses the same fraction."""


SCALED = {"K_t": 1e-10}
"""Parameters fitted as p = scale * u (`transforms`): K_t of MODEL.md section 6 (typical
size 1e-10 m^3/(s Pa^0.5)), whose nested value 0 must be reachable."""


def default_transform(name: str) -> Transform:
    """C_d through a logit on (0, 1); K_t scaled (`SCALED`); positive parameters in log
    space; others as is."""
    if name == "C_d":
        return Transform("logit", 0.0, 1.0)
    if name in SCALED:
        return Transform("scaled", scale=SCALED[name])
    if param_info(name)["default"] > 0:
        return Transform("log")
    return Transform("identity")


def search_bounds(name: str) -> tuple[float, float]:
    if name in SEARCH_BOUNDS:
        return SEARCH_BOUNDS[name]
    d = float(param_info(name)["default"])
    lo, hi = sorted((d / 2.0, d * 2.0))
    return (lo, hi) if d != 0 else (-1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class FitProblem:
    """Experiments, the free parameters, their transforms and the fixed values."""

    experiments: tuple[Experiment, ...]
    free: tuple[str, ...]
    base: Params
    transforms: dict[str, Transform]
    initial: tuple = ()
    """`initial_state.InitialStateCoords` of the traces whose first state is fitted: their
    coordinates follow the free parameters' in u."""
    lags: tuple = ()
    """`sensor_lag.SensorLag` of the lagged channels: a fitted one's log(tau) follows the
    initial states' coordinates in u; a held one is a constant of the program."""
    full_grid: bool = False
    """Whether the residual vector holds a row for every sample of every file, a missing
    sample's row 0 (the compiled program's twin, `buckets.padding_of`), rather than the
    samples present only (module docstring)."""

    @classmethod
    def build(cls, experiments: Sequence[Experiment], free: Sequence[str], base: Params | None = None,
              transforms: dict[str, Transform] | None = None) -> "FitProblem":
        base = Params() if base is None else base
        unknown = [n for n in free if n not in PARAM_NAMES]
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; the parameters are {', '.join(PARAM_NAMES)}")
        if len(set(free)) != len(free):
            raise ValueError(f"a parameter is listed twice in the free set {list(free)}")
        tr = {n: (transforms or {}).get(n, default_transform(n)) for n in free}
        # Arrays, not Python floats: a degenerate fixed value (rho = 0) must give inf/NaN
        # in the simulation (reported as a failed fit), not a ZeroDivisionError at trace time.
        base = jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype=float), base)
        return cls(tuple(experiments), tuple(free), base, tr)

    # --- coordinates ---------------------------------------------------------
    def params_of(self, u) -> Params:
        """`Params` for fitted coordinates u (traceable)."""
        return self.base.replace(**{n: self.transforms[n].to_value(u[i]) for i, n in enumerate(self.free)})

    @property
    def fitted_states(self) -> tuple:
        """The blocks of ``initial`` that fit a whole first state (``--initial-state
        fit``), not a shaft phase alone."""
        return tuple(b for b in self.initial if not b.phase_only)

    def with_initial(self, initial) -> "FitProblem":
        """The problem with these traces' initial states as nuisance coordinates."""
        return dataclasses.replace(self, initial=tuple(initial))

    def with_lags(self, lags) -> "FitProblem":
        """The problem with these channels' sensors lagged (MODEL.md section 5), each fitted
        lag starting at `sensor_lag.start_lag`."""
        lag_traces(self.experiments, lags)  # every lagged channel must be a trace's
        lags = tuple(dataclasses.replace(g, start_s=start_lag(self.experiments, g.channel)) if g.fitted else g
                     for g in lags)
        return dataclasses.replace(self, lags=lags)

    def lag_index(self, channel: str) -> int:
        """The position of a fitted lag's log(tau) in u."""
        k = self.n_free + sum(b.size for b in self.initial)
        fitted = [g.channel for g in self.lags if g.fitted]
        return k + fitted.index(channel)

    def lag_of(self, u) -> dict:
        """{channel: tau [s]} of every lag at u (traceable)."""
        return {g.channel: (jnp.exp(u[self.lag_index(g.channel)]) if g.fitted else g.value_s) for g in self.lags}

    @property
    def n_free(self) -> int:
        """Number of free physical coordinates (the first of u)."""
        return len(self.free)

    def start_coords(self, values: dict[str, float] | None = None) -> np.ndarray:
        """The whole u to start from: `coords_of` then the initial states' guesses."""
        lags = [np.log([g.start_s]) for g in self.lags if g.fitted]
        return np.concatenate([self.coords_of(values or {})] + [b.start for b in self.initial] + lags)

    def initial_of(self, u, params: Params) -> dict:
        """{experiment index: (State, theta0)} of the fitted initial states (traceable)."""
        out, k = {}, self.n_free
        for b in self.initial:
            out[b.experiment] = b.state(u[k:k + b.size], params)
            k += b.size
        return out

    def coords_of(self, values: dict[str, float]) -> np.ndarray:
        """Fitted coordinates of parameter values (missing names: the base values)."""
        return np.array([
            float(self.transforms[n].to_coord(values.get(n, getattr(self.base, n)))) for n in self.free])

    def value_derivative(self, u) -> np.ndarray:
        """dp/du of each free parameter at u (the Jacobian of the transform, diagonal)."""
        return np.array([float(self.transforms[n].derivative(u[i])) for i, n in enumerate(self.free)])

    # --- residuals -----------------------------------------------------------
    @property
    def channels(self) -> tuple[str, ...]:
        """The channels present in the data, in CHANNELS order."""
        present = {c for e in self.experiments for c in e.measured}
        return tuple(c for c in CHANNELS if c in present)

    def blocks(self) -> list[tuple[int, str, slice]]:
        """(experiment index, channel, slice of the residual vector) for every block."""
        out, start = [], 0
        for i, e in enumerate(self.experiments):
            for c in CHANNELS:
                if c in e.measured:
                    n = len(e.measured[c]) if self.full_grid else count_present(e.measured[c])
                    out.append((i, c, slice(start, start + n)))
                    start += n
        return out

    def predictions(self, u) -> list[dict]:
        """What the files' columns should read at u: the model's values through the sensors'
        lags (MODEL.md section 5)."""
        p = self.params_of(u)
        predicted = predict_all(self.experiments, p, initial=self.initial_of(u, p))
        return lagged_predictions(predicted, experiment_inputs(self.experiments), self.lags, self.lag_of(u),
                                  [e.measured for e in self.experiments])

    def measured_data(self) -> dict:
        """What `residuals` takes as data, a pytree: {"measured": per experiment {channel:
        SI array}, "inputs": per experiment its input signals (`experiments.experiment_inputs`)}.

        Both are arguments of the compiled residual function, not constants (issue 15):
        one program serves new noise realisations and other input signals of the same
        shapes (`program_fingerprint` keys it by shapes and static choices only)."""
        return {"measured": tuple({c: jnp.asarray(v) for c, v in e.measured.items()} for e in self.experiments),
                "inputs": experiment_inputs(self.experiments)}

    def residuals(self, u, sigma_si, data=None) -> jax.Array:
        """Stacked (prediction - measurement) / sigma.

        ``sigma_si`` is a vector over `channels` in SI units; ``data`` the measurements
        and input signals (`measured_data`; an argument, so that one compiled function
        serves other files of the same kinds and lengths).
        """
        data = self.measured_data() if data is None else data
        p = self.params_of(u)
        sig = {c: sigma_si[k] for k, c in enumerate(self.channels)}
        parts = []
        # All traces are simulated together (one compiled loop, `predict_all`).
        predicted = predict_all(self.experiments, p, initial=self.initial_of(u, p), inputs=data["inputs"])
        predicted = lagged_predictions(predicted, data["inputs"], self.lags, self.lag_of(u), data["measured"])
        for e, pred, meas in zip(self.experiments, predicted, data["measured"]):
            for c in CHANNELS:
                if c in meas:
                    # A missing sample (NaN) has a zero row: no NaN in the residuals or the
                    # Jacobian, and the same program for a file with gaps and without.
                    r = jnp.where(jnp.isnan(meas[c]), 0.0, (pred[c] - meas[c]) / sig[c])
                    if not self.full_grid and has_gaps(e.measured[c]):
                        r = r[present_index(e.measured[c])]
                    parts.append(r)
        return jnp.concatenate(parts)

    def channel_counts(self) -> dict[str, int]:
        counts = {c: 0 for c in self.channels}
        for _, c, s in self.blocks():
            counts[c] += s.stop - s.start
        return counts

    def residual_scale(self, sigma_si: dict[str, float]) -> np.ndarray:
        """The divisor of every residual of `residuals` (its channel's noise level, SI).

        Changing the weighting of residuals and Jacobian already computed is a division
        by ratios of these (`stages`'s noise rounds); per-sample weights (robust
        reweighting) would enter here as further factors.
        """
        scale = np.empty(sum(s.stop - s.start for _, _, s in self.blocks()))
        for _, c, sl in self.blocks():
            scale[sl] = sigma_si[c]
        return scale


def noise_guess(values: np.ndarray) -> float:
    """A model-free noise level of a sampled signal [its units].

    Robust (median-based) scale of the second differences: for white noise of level
    sigma they have variance 6 sigma^2, while a smooth signal sampled finely adds
    little; transients are outliers that the median ignores. A signal with missing
    samples (NaN) is taken on the samples present, at their distances on the channel's
    own grid (`gaps.second_differences`: a channel logged on every 5th row has the
    differences of those rows).
    """
    v = np.asarray(values, dtype=float)
    index = None
    if has_gaps(v):  # the samples present, on the channel's own grid (`gaps.sample_grid`)
        keep = present(v)
        index, v = sample_grid(np.flatnonzero(keep))[1], v[keep]
    if v.size < 4:
        return float(max(np.ptp(v), 1e-30) * 1e-2) if v.size else 1e-30
    d2 = second_differences(v, index)
    mad = 1.4826 * np.median(np.abs(d2 - np.median(d2)))
    s = mad / np.sqrt(6.0)
    floor = NOISE_FLOOR_RELATIVE * max(np.ptp(v), np.max(np.abs(v)), 1e-30)
    return float(max(s, floor))


def channel_scale(problem: FitProblem, channel: str) -> float:
    """The data scale of a channel [SI]: the largest range or magnitude of its measurements
    over all files."""
    def scale(values):
        v = np.asarray(values)[present(values)]  # missing samples (NaN) left out
        return max(float(np.ptp(v)), float(np.max(np.abs(v)))) if v.size else 0.0

    return max(scale(e.measured[channel]) for e in problem.experiments if channel in e.measured)


def noise_floor(problem: FitProblem, channel: str) -> float:
    """The smallest noise level [SI] the fit uses for a channel: `NOISE_FLOOR_RELATIVE`
    of its data scale, and at least of one file unit. A channel whose residuals vanish
    (data the model reproduces to round-off) would otherwise get a zero noise level: an
    infinite weight.

    The file units are chosen so that the signals are of order one (mm of stroke, bar,
    L/min), so 1e-6 of a unit (1 nm, 0.1 Pa, 1e-6 L/min) is below any bench's resolution;
    it takes over where the data have no scale of their own: a channel at rest, which the
    simulation reproduces as zero or as round-off like 1e-239 mm.
    """
    return NOISE_FLOOR_RELATIVE * max(channel_scale(problem, channel), CHANNEL_SI[channel])


def initial_sigma(problem: FitProblem) -> dict[str, float]:
    """Per-channel starting noise levels (SI), from the measurements alone, at least
    `noise_floor`."""
    out = {}
    for c in problem.channels:
        guesses = [noise_guess(e.measured[c]) for e in problem.experiments if c in e.measured]
        out[c] = max(float(np.median(guesses)), noise_floor(problem, c))
    return out


def sigma_from_residuals(problem: FitProblem, raw_residuals: dict[str, np.ndarray], n_free: int) -> dict[str, float]:
    """Maximum-likelihood noise per channel, sigma_c^2 = RSS_c / (N_c - p N_c / N), at
    least the channel's `noise_floor` (`noise_floor_warnings` says where it binds).

    The degrees of freedom lost to the fit are shared among channels in proportion
    to their number of samples (with N >> p this is the plain RSS_c / N_c).
    """
    n_total = sum(len(r) for r in raw_residuals.values())
    out = {}
    for c, r in raw_residuals.items():
        n = len(r)
        dof = max(n - n_free * n / max(n_total, 1), 1.0)
        out[c] = max(float(np.sqrt(np.sum(np.square(r)) / dof)), noise_floor(problem, c))
    return out


def noise_floor_warnings(problem: FitProblem, sigma_si: dict[str, float], channels: Sequence[str]) -> list[str]:
    """A warning for each of ``channels`` (the estimated ones) whose noise level is at
    its `noise_floor`: its weight, and the error bars that rest on it, are not measured."""
    out = []
    for c in channels:
        floor = noise_floor(problem, c)
        if sigma_si[c] <= floor:
            out.append(
                f"{c}: the residuals vanish (the model reproduces these data to round-off: noise-free or "
                f"simulated data?); its noise level is set to the floor {floor / CHANNEL_SI[c]:.3g} "
                f"{CHANNEL_UNIT_LABELS[c]} ({NOISE_FLOOR_RELATIVE:g} of the channel's scale), so its weight "
                f"and the error bars are not measured; give --sigma {c}=... for the bench's noise level")
    return out


def default_free(experiments: Sequence[Experiment], mechanisms: Sequence[str] = ()) -> tuple[tuple[str, ...], list[str]]:
    """MODEL.md's six unknowns and the parameters of the active variants (``mechanisms``,
    MODEL.md section 6), less those no experiment's model depends on.

    Returns (free, notes): the notes say which were dropped and why.
    """
    informed = {n for e in experiments for n in e.informs}
    wanted = (*UNKNOWN_PARAMS, *(n for m in canonical_mechanisms(mechanisms) for n in VARIANT_PARAMS[m]))
    free = tuple(n for n in wanted if n in informed)
    dropped = [n for n in wanted if n not in informed]
    notes = []
    if dropped:
        kinds = sorted({e.kind for e in experiments})
        notes.append(
            f"not fitted: {', '.join(dropped)}: the given files ({', '.join(kinds)}) do not depend on "
            "them (steady flow curves inform only K_leak and omega_c); they keep their values "
            "(defaults or --fix)")
    return free, notes


def sigma_to_file_units(sigma_si: dict[str, float]) -> dict[str, float]:
    return {c: v / CHANNEL_SI[c] for c, v in sigma_si.items()}


def sigma_from_file_units(sigma_file: dict[str, float]) -> dict[str, float]:
    return {c: v * CHANNEL_SI[c] for c, v in sigma_file.items()}


def program_fingerprint(problem: FitProblem, method: str, dt: float) -> str:
    """What a compiled residual function depends on besides its arguments: the static
    choices and the shapes of the data. The measurements and the input signals are
    arguments (`FitProblem.measured_data`), so other files of the same kinds and lengths
    share the program; each trace's loop kind and sub-steps per sample (from its sample
    times), the grouping of traces into simulation loops, the fixed parameter values and
    the free ones' coordinates (transforms) are compiled in.

    The shapes are those of the program that `setup.compile_residuals` compiles: the
    problem's padded twin (`buckets.padding_of`, each file on its bucket's number of
    samples), so files whose lengths fall in one bucket share a fingerprint; the twin
    has its problem's fingerprint."""
    problem = padding_of(problem).problem
    h = hashlib.sha256()
    h.update(repr((method, dt, problem.free, problem.channels, problem.base.mechanisms)).encode())
    # The coordinates are compiled in: the same names fitted through other transforms (the
    # score tests' F_S in identity coordinates, a fit's in its own) are another program.
    # Without them a fit with --mechanisms stored a program that the score tests of a plain
    # fit of the same files then loaded: F_S's coordinate read as its log (issue 36).
    h.update(repr(tuple((n, problem.transforms[n]) for n in problem.free)).encode())
    h.update(repr(tuple((b.experiment, tuple(b.fields)) for b in problem.initial)).encode())
    if problem.lags:  # a held lag's tau is a constant of the program; a fitted one's an argument
        h.update(repr(tuple((g.channel, g.value_s) for g in problem.lags)).encode())
    h.update(np.asarray([float(v) for v in problem.base.as_dict().values()]).tobytes())
    for e in problem.experiments:
        sim = e.simulation
        h.update(repr((e.kind, sorted((c, len(v)) for c, v in e.measured.items()),
                       None if sim is None else (sim.group, bool(sim.inputs.closed_loop), sim.n_substeps),
                       [np.shape(a) for a in jax.tree_util.tree_leaves(e.inputs)])).encode())
    return h.hexdigest()

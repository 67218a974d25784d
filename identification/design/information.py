"""The Fisher information of a bench test and the design criteria (issue 16, item 2).

For a test with inputs (X(t), F_c(t)) and the measured channels c (y_mm, p_bar, e_mm,
sampled at 10 kHz), white Gaussian noise of level sigma_c per channel, the information
about the fit's coordinates u (log / logit of the parameters,
`identification.fit.objective.default_transform`) at the prior parameters is

    I(u) = sum_c J_c^T J_c / sigma_c^2 + I_with,      J_c = d(simulated channel c) / du,

J_c the exact Jacobian of the simulation (`jax.jacfwd` through `ieha_jax.simulate`, which
differentiates its implicit stages by the implicit function theorem), and I_with the
information of the experiments already measured (``--with`` files: the Gauss-Newton
J^T J of their weighted residuals, `identification.fit.objective.FitProblem`). This is the
Hessian that `identification.fit.covariance` inverts after a fit, so cov(u) = I^-1 is the
covariance the fit will report (Cramer-Rao).

The criteria are functions of the targeted parameters' *relative* covariance
C = D (I^-1)_TT D, D = diag(|dp/du| / p) (1 for a log coordinate), so that parameters of
any unit weigh alike. All are to be minimised and all are logarithms (scale-free, and
better conditioned for gradient descent than the raw values):

* ``"D"``: log det C / n_T (D_s-optimal: the geometric mean of the targeted variances
  left after the untargeted parameters' share);
* ``"A"``: log trace C (the sum of the relative variances);
* ``"E"``: log lambda_max(C) (the worst direction; bounds every relative variance).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ieha_jax import UNKNOWN_PARAMS, Params, PiecewiseLinearInputs, simulate, substeps_for
from ..data.experiments import CHANNEL_SI, FIT_DT, make_experiment
from ..fit.nuisance import marginal_jacobian
from ..fit.objective import FitProblem, default_transform, initial_sigma
from ..fit.setup import phase_blocks
from ..fit.transforms import Transform

CRITERIA = ("D", "A", "E")
TRACE_CHANNELS = ("y_mm", "p_bar", "e_mm")
_STATE_OF_CHANNEL = {"y_mm": "Y", "p_bar": "P_v", "e_mm": "E"}
INNER_DT = FIT_DT
"""Simulation step of the design's inner loop [s]: the criterion and its gradient. The
fit's step, because the information is not converged in dt: measured on 50 ms tests
(random designs and a chirp, prior fitted on data/), the predicted standard errors at
dt = 1e-5 differ from those at 2.5e-6 by up to 10 % (5e-6: up to 10 % too, but that is
what the fit itself computes), and a descent at 1e-5 learnt to exploit that error (its
criterion was 0.19 lower than the same signals' at 5e-6, against 0.04 for random ones)."""


@dataclasses.dataclass(frozen=True)
class DesignProblem:
    """What the information of a test depends on besides its input signals.

    ``free``: the parameters the fit will estimate (their information matrix); ``target``:
    those the criterion scores (a subset); ``sigma``: noise level per measured channel [SI];
    ``prior_information``: I_with over ``free`` (zeros when no ``--with`` files).
    """

    prior: Params
    free: tuple[str, ...]
    target: tuple[str, ...]
    channels: tuple[str, ...]
    sigma: dict[str, float]
    times: np.ndarray
    omega: float
    prior_information: np.ndarray
    criterion: str = "D"
    fit_phase: bool = True
    """Whether the fit will fit the test's shaft angle at its first sample (``ieha fit``'s
    default without an encoder, MODEL.md section 5): then the test's information is
    marginalised over it (`trace_information`), as the fit's covariance is."""
    e_max: float | None = None
    """The limit on the barrel's eccentricity |E| along the test [m] (``ieha design
    --e-max-mm``), kept by a smooth penalty added to the criterion (`stop_penalty`); None:
    no limit (the end stops at E_max then bound E, stiffly)."""

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ValueError(f"unknown criterion {self.criterion!r}; choose one of {', '.join(CRITERIA)}")
        bad = [n for n in self.target if n not in self.free]
        if bad:
            raise ValueError(f"targeted parameter(s) {bad} are not among the free parameters {list(self.free)}")
        bad_ch = [c for c in self.channels if c not in TRACE_CHANNELS]
        if bad_ch or not self.channels:
            raise ValueError(f"channels must be a non-empty subset of {', '.join(TRACE_CHANNELS)}, got "
                             f"{list(self.channels)}")
        missing = [c for c in self.channels if c not in self.sigma]
        if missing:
            raise ValueError(f"no noise level for channel(s) {missing}")

    @property
    def transforms(self) -> dict[str, Transform]:
        return {n: default_transform(n) for n in self.free}

    def prior_coords(self) -> np.ndarray:
        """The fit's coordinates u of the prior values of the free parameters."""
        tr = self.transforms
        return np.array([float(tr[n].to_coord(getattr(self.prior, n))) for n in self.free])

    def params_of(self, u, base: Params | None = None) -> Params:
        base = self.prior if base is None else base
        tr = self.transforms
        return base.replace(**{n: tr[n].to_value(u[i]) for i, n in enumerate(self.free)})

    def sigma_vector(self) -> np.ndarray:
        return np.array([self.sigma[c] for c in self.channels])

    @property
    def target_index(self) -> np.ndarray:
        return np.array([self.free.index(n) for n in self.target])


STOP_SHARPNESS = 0.01
"""Width of the smooth corner of `stop_penalty`, as a fraction of the limit on |E|."""
STOP_WEIGHT = 1.0e5
"""Weight of `stop_penalty`: a test whose |E| is 1 % over the limit on 1 % of its samples
pays about 0.17 in the criterion, one 5 % over on 5 % about 12 (the criteria are
logarithms; the descent's steps change them by ~0.01-0.1). Measured at 260 ms (prior
fitted on data/, criterion E, the defaults of ``ieha design``): with 1e4 the descent
kept driving the barrel into the end stops (|E| up to 0.57 mm against a limit of 0.45 mm);
with 1e6 (limit 0.48 mm) it kept |E| within 0.478 mm at the prior but ended worse than the
references (criterion -6.15, b_e 4.6 % against the chirp's 4.3 %); 1e5 ended at -7.81
(b_e 2.0 %), with brief excursions to 0.51-0.53 mm at some shaft angles (docs/design.md)."""


def stop_penalty(E, e_max: float):
    """The smooth penalty on an eccentricity trajectory E [m] beyond the limit e_max [m]:
    ``STOP_WEIGHT`` times the mean squared excess of |E| / e_max over 1, the excess a
    softplus of width ``STOP_SHARPNESS`` (zero to 1e-7 at 90 % of the limit; NaN-free:
    |E| is sqrt(E^2 + eps^2)) (traceable)."""
    a = jnp.sqrt(E * E + (1e-3 * e_max) ** 2) / e_max
    excess = STOP_SHARPNESS * jax.nn.softplus((a - 1.0) / STOP_SHARPNESS)
    return STOP_WEIGHT * jnp.mean(excess * excess)


def simulated_channels(problem: DesignProblem, u, x, fc, sigma, *, dt: float = INNER_DT,
                       checkpoint: bool = False, theta0=0.0):
    """(the measured channels divided by their noise levels, stacked; the eccentricity E
    [m] at the samples) of the simulated test (traceable); arguments as `weighted_channels`."""
    t = jnp.asarray(problem.times)
    inputs = PiecewiseLinearInputs.open_loop(t, x, fc, problem.omega + 0.0 * t).with_initial_angle(theta0)
    traj = simulate(inputs, problem.params_of(u), dt=dt, checkpoint=checkpoint,
                    n_substeps=substeps_for(problem.times, dt))
    weighted = jnp.concatenate([getattr(traj.state, _STATE_OF_CHANNEL[c]) / sigma[k]
                                for k, c in enumerate(problem.channels)])
    return weighted, traj.state.E


def weighted_channels(problem: DesignProblem, u, x, fc, sigma, *, dt: float = INNER_DT,
                      checkpoint: bool = False, theta0=0.0):
    """The simulated channels of a test divided by their noise levels, stacked (traceable).

    u: coordinates of the free parameters; x [m], fc [N]: the input samples on
    ``problem.times``; sigma: noise levels in ``problem.channels`` order [SI]; theta0: the
    shaft angle at the first sample [rad]."""
    return simulated_channels(problem, u, x, fc, sigma, dt=dt, checkpoint=checkpoint, theta0=theta0)[0]


def trace_information(problem: DesignProblem, u, x, fc, sigma, *, dt: float = INNER_DT,
                     checkpoint: bool = False, theta0=0.0):
    """J^T J of the weighted channels over u: the trace's own information (traceable).

    With ``problem.fit_phase``, the information left for u once the shaft angle at the
    first sample is fitted too (at 0): the Schur complement J^T J - J^T j j^T J / j^T j,
    j the angle's column, which is the inverse of u's block of the joint covariance (the
    fit's marginal covariance, `identification.fit.nuisance`). theta0: the shaft angle at
    the first sample [rad] the test is run at (unknown on a bench without an encoder
    index, so the descent and the robustness draws vary it)."""
    return information_and_eccentricity(problem, u, x, fc, sigma, dt=dt, checkpoint=checkpoint, theta0=theta0)[0]


def information_and_eccentricity(problem: DesignProblem, u, x, fc, sigma, *, dt: float = INNER_DT,
                                 checkpoint: bool = False, theta0=0.0):
    """(`trace_information`, the simulated E [m] at the samples), from one forward-mode
    pass, the test run at the shaft angle theta0 [rad] (traceable)."""
    if not problem.fit_phase:
        J, E = jax.jacfwd(lambda v: simulated_channels(problem, v, x, fc, sigma, dt=dt, checkpoint=checkpoint,
                                                       theta0=theta0), has_aux=True)(u)
        return J.T @ J, E
    n = u.shape[0]
    J, E = jax.jacfwd(lambda v: simulated_channels(problem, v[:n], x, fc, sigma, dt=dt, checkpoint=checkpoint,
                                                   theta0=theta0 + v[n]), has_aux=True)(
        jnp.concatenate([u, jnp.zeros(1, u.dtype)]))
    Jp, j = J[:, :n], J[:, n]
    g = Jp.T @ j
    return Jp.T @ Jp - jnp.outer(g, g) / (j @ j), E


def relative_scale(problem: DesignProblem, u):
    """|dp/du| / p for each free parameter at u (1 for log coordinates; traceable)."""
    tr = problem.transforms
    out = []
    for i, n in enumerate(problem.free):
        p, dp = jax.jvp(tr[n].to_value, (u[i],), (jnp.ones_like(u[i]),))
        out.append(jnp.abs(dp / p))
    return jnp.stack(out)


def targeted_relative_covariance(problem: DesignProblem, information, u):
    """C = D (I^-1)_TT D (module docstring; traceable)."""
    cov = jnp.linalg.inv(information)
    idx = problem.target_index
    d = relative_scale(problem, u)[idx]
    return cov[jnp.ix_(idx, idx)] * jnp.outer(d, d)


def criterion_value(criterion: str, rel_cov):
    """The criterion (module docstring) of a targeted relative covariance (traceable)."""
    if criterion == "D":
        return jnp.linalg.slogdet(rel_cov)[1] / rel_cov.shape[0]
    if criterion == "A":
        return jnp.log(jnp.trace(rel_cov))
    if criterion == "E":
        return jnp.log(jnp.linalg.eigvalsh(rel_cov)[-1])
    raise ValueError(f"unknown criterion {criterion!r}; choose one of {', '.join(CRITERIA)}")


def design_criterion(problem: DesignProblem, u, x, fc, sigma, prior_information, *,
                     dt: float = INNER_DT, checkpoint: bool = False, theta0=0.0):
    """The criterion of a test with inputs (x, fc), its --with information added, plus the
    `stop_penalty` of its eccentricity when ``problem.e_max`` is set (traceable)."""
    info, E = information_and_eccentricity(problem, u, x, fc, sigma, dt=dt, checkpoint=checkpoint, theta0=theta0)
    value = criterion_value(problem.criterion, targeted_relative_covariance(problem, info + prior_information, u))
    if problem.e_max is not None:
        value = value + stop_penalty(E, problem.e_max)
    return value


@dataclasses.dataclass(frozen=True)
class Prediction:
    """Predicted uncertainty of a test (with the --with files) at the prior parameters."""

    information: np.ndarray
    criterion: float
    stderr: dict[str, float]
    """Predicted standard error of every free parameter [SI], delta method as in
    `identification.fit.covariance`."""
    rel_stderr: dict[str, float]
    e_peak: float = float("nan")
    """The largest |E| along the test at these parameters [m] (nan: not simulated)."""
    penalty: float = 0.0
    """`stop_penalty` of the test's E (0 without a limit on |E|): what ranks the tests is
    ``score``, the criterion plus it."""

    @property
    def score(self) -> float:
        """The criterion plus the eccentricity penalty: what the descent minimises."""
        return self.criterion + self.penalty

    @property
    def worst_rel_stderr(self) -> tuple[str, float]:
        """The largest relative standard error among the free parameters (name, value)."""
        name = max(self.rel_stderr, key=self.rel_stderr.get)
        return name, self.rel_stderr[name]


def prediction_of(problem: DesignProblem, information, u=None, E=None) -> Prediction:
    """Standard errors and criterion from an information matrix (numpy); E: the test's
    simulated eccentricity [m], for its peak and penalty."""
    u = problem.prior_coords() if u is None else np.asarray(u, float)
    info = np.asarray(information, float)
    cov = np.linalg.inv(info)
    scale = np.asarray(relative_scale(problem, jnp.asarray(u)))
    values = np.array([float(problem.transforms[n].to_value(u[i])) for i, n in enumerate(problem.free)])
    se_u = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    rel = scale * se_u
    crit = float(criterion_value(problem.criterion, targeted_relative_covariance(problem, jnp.asarray(info),
                                                                                  jnp.asarray(u))))
    e_peak, penalty = float("nan"), 0.0
    if E is not None:
        e_peak = float(np.max(np.abs(np.asarray(E))))
        if problem.e_max is not None:
            penalty = float(stop_penalty(jnp.asarray(E), problem.e_max))
    return Prediction(info, crit, {n: float(rel[i] * abs(values[i])) for i, n in enumerate(problem.free)},
                      {n: float(rel[i]) for i, n in enumerate(problem.free)}, e_peak, penalty)


def make_information_function(problem: DesignProblem, *, dt: float = FIT_DT):
    """A compiled ``(u, x, fc, sigma, theta0) -> (I_test, E)`` (forward-mode only: cheap to
    compile; `information_and_eccentricity`), for the reported predictions, the
    references, the screening and the robustness draws."""
    fn = jax.jit(lambda u, x, fc, sigma, theta0: information_and_eccentricity(problem, u, x, fc, sigma, dt=dt,
                                                                             theta0=theta0))
    return fn


def predict(problem: DesignProblem, x, fc, *, info_fn=None, u=None, theta0: float = 0.0) -> Prediction:
    """The predicted uncertainty of a test (x [m], fc [N] on ``problem.times``) with the
    --with information, at u (default: the prior), run at the shaft angle theta0 [rad]."""
    info_fn = make_information_function(problem) if info_fn is None else info_fn
    u = problem.prior_coords() if u is None else np.asarray(u, float)
    info, E = info_fn(jnp.asarray(u), jnp.asarray(x), jnp.asarray(fc), jnp.asarray(problem.sigma_vector()),
                      jnp.asarray(float(theta0)))
    return prediction_of(problem, np.asarray(info) + problem.prior_information, u, np.asarray(E))


def with_information(datasets: Sequence, prior: Params, free: Sequence[str],
                     sigma: dict[str, float] | None = None, *, dt: float = FIT_DT) -> tuple[np.ndarray, dict]:
    """The information J^T J of experiments already measured (the ``--with`` files) over the
    coordinates of ``free`` at the prior, and the noise levels used [SI].

    Each channel's noise level is ``sigma[c]`` when given (the prior's estimate or
    ``--sigma``), otherwise the model-free estimate from the files
    (`identification.fit.objective.initial_sigma`). Only the model's sensitivity enters, not
    the measured values: the information of a least-squares fit does not depend on them."""
    free = tuple(free)
    if not datasets:
        return np.zeros((len(free), len(free))), {}
    experiments = [make_experiment(d, dt=dt) for d in datasets]
    # The traces' shaft phases (and speed offsets) as the fit has them: the information
    # left for the parameters, marginalised over those nuisance coordinates.
    problem = FitProblem.build(experiments, free, prior).with_initial(phase_blocks(experiments))
    sig = {**initial_sigma(problem), **{c: v for c, v in (sigma or {}).items() if c in problem.channels}}
    s_vec = jnp.asarray([sig[c] for c in problem.channels])
    u = jnp.asarray(problem.start_coords())
    J = marginal_jacobian(np.asarray(jax.jacfwd(problem.residuals)(u, s_vec)), problem.n_free)
    return J.T @ J, sig


def default_free() -> tuple[str, ...]:
    """MODEL.md's six unknowns: a transient trace informs them all."""
    return tuple(UNKNOWN_PARAMS)


def channel_sigma_si(sigma_file: dict[str, float]) -> dict[str, float]:
    """Noise levels from file units (mm, bar, L/min) to SI."""
    return {c: float(v) * CHANNEL_SI[c] for c, v in sigma_file.items()}

"""What a validation takes from a fit: its parameters, their covariance, its noise levels
and its settings (issue 37).

`FittedModel` is read from a ``params.json`` of ``ieha fit`` (`from_document`) or taken
from a fit in memory (`from_result`, ``ieha fit --validate``). The held-out files are
predicted at its parameters, held fixed, with each file's own nuisance quantities fitted
under its settings (`Settings`: the shaft angle, the offsets, the initial state, the loss;
a shared sensor lag held at the fit's value).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ieha_jax import Params

from ..fit.objective import sigma_from_file_units
from ..fit.sensor_lag import SensorLag
from ..fit.transforms import Transform

FIT_FORMAT = "ieha-fit/1"
"""The ``format`` of a params.json written by ``ieha fit``."""


@dataclasses.dataclass(frozen=True)
class Settings:
    """How the fit treated its files, which the held-out files get too."""

    offsets: tuple[str, ...] = ()
    """Channels whose every file had its own constant offset (``--offsets``)."""
    loss: str = "l2"
    loss_scale: float | None = None
    initial_state: str = "rest"
    """"rest" or "fit" (``--initial-state``)."""
    phase: str = "fit"
    """"fit" (a trace's shaft angle at its first sample fitted) or "zero" (``--phase``)."""
    dt: float = 5e-6
    """The fit's maximal simulation step [s]."""
    sensor_lags: tuple[SensorLag, ...] = ()
    """The fit's sensor lags, each held at its value (MODEL.md section 5)."""


@dataclasses.dataclass(frozen=True)
class FittedModel:
    """A fit's model and what its error bars rest on."""

    params: Params
    """The fitted values (and the active mechanism variants), the rest MODEL.md defaults."""
    names: tuple[str, ...]
    """The fitted parameters, in the covariance's order."""
    transforms: dict[str, Transform]
    """The fitted coordinate of each (`identification.fit.transforms`)."""
    cov: np.ndarray
    """cov(u) of the fitted coordinates; inf or NaN where undetermined."""
    sigma: dict[str, float]
    """The fit's noise level of each channel it had [SI]."""
    sigma_dof: dict[str, float]
    """The samples behind each noise level (inf for a level given, not estimated)."""
    settings: Settings = Settings()
    source: str = "the fit"
    """Where it came from, for messages (a params.json's path)."""

    @property
    def u_hat(self) -> np.ndarray:
        """The fitted coordinates of the fitted values."""
        return np.array([float(self.transforms[n].to_coord(float(getattr(self.params, n)))) for n in self.names])

    @property
    def undetermined(self) -> tuple[str, ...]:
        """The parameters whose variance is not finite (the covariance cannot give a band)."""
        d = np.diag(self.cov) if self.cov.size else np.zeros(0)
        bad = [n for n, v in zip(self.names, d) if not math.isfinite(float(v))]
        if not bad and not np.all(np.isfinite(self.cov)):
            bad = list(self.names)
        return tuple(bad)


class NotAFitError(ValueError):
    """A parameter file that is not a fit's params.json; the message says what is missing."""


def _matrix(cov: dict, k: int, where: str) -> np.ndarray:
    rows = cov.get("matrix")
    try:
        M = np.array([[np.nan if v is None else float(v) for v in row] for row in rows], dtype=float)
    except (TypeError, ValueError):
        raise NotAFitError(f"{where}: covariance.matrix must be a square array of numbers") from None
    if M.shape != (k, k):
        raise NotAFitError(f"{where}: covariance.matrix must be {k} x {k} (one row per name), got shape {M.shape}")
    return M


def from_document(doc: dict, params: Params, settings: Settings, *, source: str) -> FittedModel:
    """The `FittedModel` of a params.json document (``params``: its values read with
    `identification.data.params_io.read_params`); `NotAFitError` naming what is missing
    where the document is not a fit's (a plain {"name": value} file has no covariance)."""
    if not isinstance(doc, dict) or doc.get("format") != FIT_FORMAT:
        raise NotAFitError(f"{source}: not the params.json of an ieha fit (no \"format\": \"{FIT_FORMAT}\"); "
                           "ieha validate needs the fit's covariance and noise levels, which ieha fit writes")
    cov = doc.get("covariance")
    sigma = doc.get("sigma")
    if not isinstance(cov, dict) or not isinstance(cov.get("names"), list):
        raise NotAFitError(f"{source}: the fit's \"covariance\" block is missing or has no \"names\"")
    if not isinstance(sigma, dict) or not all(isinstance(v, (int, float)) and v > 0 for v in sigma.values()):
        raise NotAFitError(f"{source}: the fit's \"sigma\" block (a positive noise level per channel) is missing")
    names = tuple(str(n) for n in cov["names"])
    unknown = [n for n in names if n not in params.as_dict()]
    if unknown:
        raise NotAFitError(f"{source}: covariance.names: unknown parameter(s) {unknown}")
    tdoc = cov.get("transforms") or {}
    transforms = {n: Transform.from_json(tdoc.get(n, {"kind": "log"})) for n in names}
    counts = doc.get("samples_per_channel") or {}
    given = doc.get("sigma_source") or {}
    dof = {c: (math.inf if given.get(c) == "given" else float(counts.get(c, math.inf))) for c in sigma}
    return FittedModel(params=params, names=names, transforms=transforms, cov=_matrix(cov, len(names), source),
                       sigma=sigma_from_file_units({c: float(v) for c, v in sigma.items()}), sigma_dof=dof,
                       settings=settings, source=source)


def from_result(result, settings: Settings) -> FittedModel:
    """The `FittedModel` of a fit in memory (`identification.fit.FitResult`)."""
    unc = result.uncertainty
    names = tuple(unc.names)
    counts = result.problem.channel_counts()
    dof = {c: (math.inf if c in result.sigma_given else float(counts[c])) for c in result.sigma}
    return FittedModel(params=result.params, names=names,
                       transforms={n: result.problem.transforms[n] for n in names},
                       cov=np.asarray(unc.cov_u, dtype=float), sigma=dict(result.sigma), sigma_dof=dof,
                       settings=settings)


def settings_of_result(result, phase: str) -> Settings:
    """The `Settings` of a fit in memory (``phase``: the fit's ``--phase``)."""
    lags = tuple(SensorLag(g.channel, float(g.value_s)) for g in getattr(result, "sensor_lags", ()))
    return Settings(offsets=tuple(dict.fromkeys(o.channel for o in result.offsets)), loss=result.loss,
                    loss_scale=None if result.loss == "l2" else float(result.loss_scale),
                    initial_state=getattr(result, "initial_state", "rest"), phase=phase, dt=float(result.dt),
                    sensor_lags=lags)


def held_lags(doc: dict) -> tuple[SensorLag, ...]:
    """The sensor lags of a params.json's ``sensor`` block, each held at its value."""
    out = []
    for channel, entry in (doc.get("sensor") or {}).items():
        value = ((entry or {}).get("lag_s") or {}).get("value")
        if isinstance(value, (int, float)) and value > 0:
            out.append(SensorLag(channel, float(value)))
    return tuple(out)

"""Sensor dynamics: a first-order lag per channel, fitted or held (issue 26, item 2).

MODEL.md section 5: "A first-order lag of time constant tau on channel c means the
file's column is m_c with tau*dm_c/dt = c(t) - m_c, m_c = c at the first sample, c(t)
the model's value. tau is a property of the sensor (one per channel, shared by the
files), a nuisance quantity like an offset."

The sensor model is `ieha_jax.first_order_lag` (`ieha_jax.sensor`): the ODE solved
exactly for the model's value taken linear between samples, a `lax.scan` over the
samples inside the residual function, so the Jacobian (`jacfwd` through the scan) stays
exact, in tau too. A fitted tau is one coordinate of u, log(tau) (positive; a lag from
microseconds to seconds on one scale), after the free parameters and the fitted initial
states (`objective.FitProblem.lag_index`).

A lag acts on the traces only: a steady curve is an average over whole revolutions.

A channel whose first samples are missing (issue 38) starts its sensor at its first sample
present: "m_c = c at the first sample" is the channel's own first sample (`lagged_predictions`).
"""

from __future__ import annotations

import dataclasses
import re

import jax.numpy as jnp
import numpy as np

from ieha_jax import first_order_lag

from ..data.gaps import present

LAG_CHANNELS = ("y_mm", "p_bar", "e_mm")
"""The channels ``--sensor-lag`` accepts: a trace's measured channels."""

_UNITS_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


@dataclasses.dataclass(frozen=True)
class SensorLag:
    """The first-order lag of one channel's sensor (MODEL.md section 5: tau)."""

    channel: str
    """The file column it acts on (`LAG_CHANNELS`)."""
    value_s: float | None = None
    """tau [s]: the held value, or None where it is fitted."""
    start_s: float | None = None
    """Where a fitted tau starts [s] (`start_lag`; set by `objective.FitProblem.with_lags`)."""

    @property
    def fitted(self) -> bool:
        return self.value_s is None


def parse_sensor_lags(text: str | None) -> tuple[SensorLag, ...]:
    """``"p_bar"`` (fitted), ``"p_bar=0.3ms"`` (held; units s, ms, us), comma separated;
    a `ValueError` with a sentence for anything else."""
    if not text:
        return ()
    out: list[SensorLag] = []
    for item in (s.strip() for s in text.split(",")):
        name, _, value = item.partition("=")
        name = name.strip()
        if name not in LAG_CHANNELS:
            raise ValueError(f"--sensor-lag: unknown channel {name!r}; choose from {', '.join(LAG_CHANNELS)} "
                             "(e.g. --sensor-lag p_bar or --sensor-lag p_bar=0.3ms)")
        if any(lag.channel == name for lag in out):
            raise ValueError(f"--sensor-lag: channel {name} is given twice")
        if not value:
            out.append(SensorLag(name))
            continue
        m = re.fullmatch(r"\s*([0-9.eE+-]+)\s*(s|ms|us)?\s*", value)
        try:
            tau = float(m.group(1)) * _UNITS_S[m.group(2) or "s"] if m else float("nan")
        except ValueError:
            tau = float("nan")
        if not (np.isfinite(tau) and tau > 0):
            raise ValueError(f"--sensor-lag {item}: the time constant must be a positive number with a unit "
                             "s, ms or us (e.g. p_bar=0.3ms)")
        out.append(SensorLag(name, tau))
    return tuple(out)


def start_lag(experiments, channel: str) -> float:
    """Where a fitted lag starts [s]: the shortest median sample interval of the traces
    that measure the channel. A transducer with its anti-alias filter lags by about a
    sample (the filter's corner sits near the Nyquist frequency); in log space the fit
    moves a decade in a few steps from there. A channel with missing samples counts the
    interval of its samples present (one logged on every 5th row: 5 rows); with a single
    sample in every trace, 0.1 ms (10 kHz)."""
    times = [np.asarray(e.x)[present(e.measured[channel])] for e in experiments
             if e.simulation is not None and channel in e.measured]
    return min((float(np.median(np.diff(t))) for t in times if t.size > 1), default=1e-4)


def lag_traces(experiments, lags) -> dict[str, list[int]]:
    """{channel: indices of the traces that measure it} for each lag; a `ValueError` for a
    channel no trace measures."""
    out = {}
    for lag in lags:
        idx = [i for i, e in enumerate(experiments) if e.simulation is not None and lag.channel in e.measured]
        if not idx:
            raise ValueError(f"--sensor-lag {lag.channel}: no transient or closed-loop trace measures "
                             f"{lag.channel}")
        out[lag.channel] = idx
    return out


def lagged_predictions(predicted: list[dict], inputs, lags, taus: dict, measured=None) -> list[dict]:
    """The predictions with each lagged channel of every trace passed through its sensor
    (`first_order_lag` on the trace's sample times, ``inputs[i].t``); ``taus``:
    {channel: tau} (traced or not). ``measured``: per trace its measured channels (NaN at a
    missing sample, traced or not): a lagged channel's sensor starts at its first sample
    present (`from_first_present`); None: at the first sample."""
    if not lags:
        return predicted
    out = []
    for i, (pred, u) in enumerate(zip(predicted, inputs)):
        t = getattr(u, "t", None)
        if t is None or not isinstance(pred, dict):
            out.append(pred)
            continue
        meas = measured[i] if measured is not None else {}
        out.append({c: (first_order_lag(t, from_first_present(v, meas.get(c)), taus[c]) if c in taus else v)
                    for c, v in pred.items()})
    return out


def from_first_present(model_values, measured_values):
    """The model's values as the sensor's lag sees them when the channel's first samples are
    missing: held at the value of its first sample present until then (traceable).

    `first_order_lag` starts with m_c = c at its first sample; a constant input keeps it
    there, so the sensor state at the first sample present is the model's value there
    (MODEL.md section 5, on the channel's own first sample), and it is lagged from there on.
    The samples before it are missing: nothing reads them. Without a gap at the start the
    values are unchanged."""
    if measured_values is None:
        return model_values
    first = jnp.argmax(~jnp.isnan(measured_values))
    k = jnp.arange(model_values.shape[0])
    return jnp.where(k < first, model_values[first], model_values)


@dataclasses.dataclass(frozen=True)
class LagEstimate:
    """A channel's sensor lag after the fit: tau [s], its standard error and 95 % interval
    (from log tau's: exp(log tau +- 1.96 se)); a held lag has NaN for both."""

    channel: str
    value_s: float
    stderr_s: float
    ci95_s: tuple[float, float]
    fitted: bool


def lag_estimates(problem, u: np.ndarray, cov: np.ndarray) -> tuple[LagEstimate, ...]:
    """Each lag of the problem at u, with errors from ``cov`` (of every coordinate)."""
    out = []
    for lag in problem.lags:
        if not lag.fitted:
            out.append(LagEstimate(lag.channel, float(lag.value_s), float("nan"), (float("nan"),) * 2, False))
            continue
        k = problem.lag_index(lag.channel)
        log_tau = float(u[k])
        var = float(np.asarray(cov)[k, k]) if cov is not None and np.asarray(cov).shape[0] > k else float("nan")
        se_log = float(np.sqrt(var)) if np.isfinite(var) and var >= 0 else float("inf")
        tau = float(np.exp(log_tau))
        with np.errstate(over="ignore"):
            ci = (float(np.exp(log_tau - 1.96 * se_log)), float(np.exp(log_tau + 1.96 * se_log)))
        out.append(LagEstimate(lag.channel, tau, tau * se_log, ci, True))
    return tuple(out)

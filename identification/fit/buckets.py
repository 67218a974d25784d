"""Sample grids padded to a few shared lengths, so that files of similar length share one
compiled residual program (issue 15).

The residual program depends on its data's shapes (`objective.program_fingerprint`): a
recording ten samples longer than the last one compiled would compile afresh. Here every
trace and steady curve of n samples is padded, for the compiled program only, to its
bucket (`bucket_length`: the next m * 2^k, m in 8..15, at most 12.5 % more samples):

* a trace's input signals continue past its last sample at its own last sample interval,
  held at their last values (theta goes on turning at the last speed: MODEL.md section 1's
  integral of omega), so the number of sub-steps per sample is unchanged;
* its measured channels are padded with zeros, a steady curve's rows repeat its last row.

MODEL.md's simulation is causal (the state at sample k depends on the inputs up to sample
k only), and a steady curve's rows are independent, so the padding only adds computation
after each file's end: the real samples' residuals and Jacobian rows are those of the
unpadded problem. `Padding.rows` indexes them in the padded residual vector; the caller
removes the others after every call of the program, so nothing downstream sees them.

A missing sample of a channel (issue 38) is one more row that the program computes and the
caller drops: the twin keeps every file's whole grid (`objective.FitProblem.full_grid`, a
missing sample's row 0), and `Padding.rows` indexes the samples present only. A file with
gaps thus has the program of the same file without them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from ieha_jax import PiecewiseLinearInputs

from ..data.experiments import Experiment
from ..data.gaps import present_index

BUCKET_MANTISSAS = range(8, 16)
"""Bucket lengths are m * 2^k for these m: consecutive ones differ by at most 9 / 8, so a
file is padded by at most 12.5 %, and lengths up to 16 are their own buckets."""


def bucket_length(n: int) -> int:
    """The smallest m * 2^k >= n (m in `BUCKET_MANTISSAS`, k >= 0); n itself below 8.

    Idempotent: a bucket length is its own bucket."""
    n = int(n)
    if n <= BUCKET_MANTISSAS[-1]:
        return n
    scale = 1 << max(0, (n - 1).bit_length() - 4)  # 2^k with 8 * 2^k <= n <= 16 * 2^k
    return min(m * scale for m in (*BUCKET_MANTISSAS, 16) if m * scale >= n)


def _held(values, n_pad: int) -> np.ndarray:
    """``values`` (leading axis: samples) extended to ``n_pad`` rows by repeating the last."""
    v = np.asarray(values)
    return np.concatenate([v, np.repeat(v[-1:], n_pad - v.shape[0], axis=0)])


def padded_signals(inputs: PiecewiseLinearInputs, n_pad: int) -> PiecewiseLinearInputs:
    """A trace's inputs on ``n_pad`` samples: the extra ones at its last sample interval,
    the signals held at their last values and the shaft angle integrating the last speed."""
    t = np.asarray(inputs.t)
    n = t.shape[0]
    if n_pad == n or n < 2:
        return inputs
    extra = t[-1] - t[-2]
    t_pad = np.concatenate([t, t[-1] + extra * np.arange(1, n_pad - n + 1)])
    omega = np.asarray(inputs.omega)
    theta = np.asarray(inputs.theta)
    theta = np.concatenate([theta, theta[-1] + omega[-1] * (t_pad[n:] - t[-1])])
    held = {f: jnp.asarray(_held(getattr(inputs, f), n_pad)) for f in ("X", "F_c", "omega", "Y_ref")}
    return dataclasses.replace(inputs, t=jnp.asarray(t_pad), theta=jnp.asarray(theta), **held)


def _samples(e: Experiment) -> int:
    return len(next(iter(e.measured.values())))


def padded_experiment(e: Experiment) -> Experiment:
    """The experiment on its bucket's number of samples (itself where no padding applies:
    already a bucket length, or inputs that are not sampled)."""
    n = _samples(e)
    n_pad = bucket_length(n)
    if n_pad == n:
        return e
    if e.simulation is not None:
        if not isinstance(e.inputs, PiecewiseLinearInputs):
            return e
        inputs: Any = padded_signals(e.inputs, n_pad)
        simulation = dataclasses.replace(e.simulation, inputs=inputs)
        if simulation.n_substeps != e.simulation.n_substeps:  # the last interval is the longest's round-off
            return e
        x = np.asarray(inputs.t)
    elif isinstance(e.inputs, dict):
        inputs, simulation = {k: jnp.asarray(_held(v, n_pad)) for k, v in e.inputs.items()}, None
        x = np.arange(n_pad)
    else:
        return e
    measured = {c: np.concatenate([np.asarray(v), np.zeros(n_pad - n, np.asarray(v).dtype)])
                for c, v in e.measured.items()}
    predict_from = e.predict_from
    predict = (lambda params: predict_from(params, inputs)) if predict_from is not None else e.predict
    return dataclasses.replace(e, measured=measured, inputs=inputs, simulation=simulation, x=x,
                               predict=predict)


@dataclasses.dataclass(frozen=True)
class Padding:
    """A problem's padded twin (what the compiled program is traced on and called with) and
    where the real residuals sit in its residual vector."""

    problem: Any
    """The `objective.FitProblem` with every experiment on its bucket's samples."""
    rows: np.ndarray | None
    """Index of the real rows in the padded residual vector (None: nothing is padded)."""

    @property
    def padded_fraction(self) -> float:
        """Rows the program computes and the caller drops (padding, missing samples) as a
        fraction of the real ones."""
        if self.rows is None:
            return 0.0
        n_padded = sum(s.stop - s.start for _, _, s in self.problem.blocks())
        return (n_padded - len(self.rows)) / len(self.rows)

    def real(self, residuals, jacobian=None):
        """The real rows of the padded program's residuals (and Jacobian), as numpy arrays."""
        if self.rows is None:
            return residuals if jacobian is None else (residuals, jacobian)
        r = np.asarray(residuals)[self.rows]
        return r if jacobian is None else (r, np.asarray(jacobian)[self.rows])


def padding_of(problem) -> Padding:
    """The `Padding` of an `objective.FitProblem` (its blocks, `FitProblem.blocks`, in the
    same order in both: each real block's samples are those present of the head of its
    padded one)."""
    twin = dataclasses.replace(problem, experiments=tuple(padded_experiment(e) for e in problem.experiments),
                               full_grid=True)
    real_blocks, padded_blocks = problem.blocks(), twin.blocks()
    if all(a[2] == b[2] for a, b in zip(real_blocks, padded_blocks)):
        return Padding(problem, None)
    rows = np.concatenate([b.start + present_index(problem.experiments[i].measured[c])
                           for (i, c, _), (_, _, b) in zip(real_blocks, padded_blocks)])
    return Padding(twin, rows)


def real_rows_only(residuals_and_jacobian, padding: Padding):
    """``(r, J)(u, s)`` of the padded program as the unpadded problem's."""
    if padding.rows is None:
        return residuals_and_jacobian
    return lambda u, s: padding.real(*residuals_and_jacobian(u, s))


def real_residuals_only(residuals, padding: Padding):
    """``r(u, s)`` of the padded program as the unpadded problem's."""
    if padding.rows is None:
        return residuals
    return lambda u, s: padding.real(residuals(u, s))

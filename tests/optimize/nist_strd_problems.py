"""The 27 NIST StRD nonlinear least-squares problems (issue 23), read from the NIST
files themselves: starting values, certified values and standard deviations, the
certified residual sum of squares and residual SD, and the data. The model formulae
are written out below as JAX functions keyed by the problem name (each as its file
states it; Nelson fits log(y)).

Shared by tests/optimize/test_nist_strd.py and experiments/benchmarks/bench_optimize.py.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import jax.numpy as jnp
import numpy as np

# tests/optimize/ -> the repository root -> ../shared/nist_strd (the shared folder sits
# beside the checkouts).
STRD_DIR = (Path(__file__).resolve().parents[2] / ".." / "shared" / "nist_strd").resolve()

PI = math.pi


def _rational(num, den):
    """(b[num...] polynomial) / (1 + b[den...] polynomial) in x."""
    def f(b, x):
        p = sum(b[i] * x ** k for k, i in enumerate(num))
        q = 1.0 + sum(b[i] * x ** (k + 1) for k, i in enumerate(den))
        return p / q
    return f


def _gauss(b, x):
    return (b[0] * jnp.exp(-b[1] * x) + b[2] * jnp.exp(-(x - b[3]) ** 2 / b[4] ** 2)
            + b[5] * jnp.exp(-(x - b[6]) ** 2 / b[7] ** 2))


def _lanczos(b, x):
    return b[0] * jnp.exp(-b[1] * x) + b[2] * jnp.exp(-b[3] * x) + b[4] * jnp.exp(-b[5] * x)


def _chwirut(b, x):
    return jnp.exp(-b[0] * x) / (b[1] + b[2] * x)


def _exp_rise(b, x):
    return b[0] * (1.0 - jnp.exp(-b[1] * x))


MODELS = {
    "Misra1a": _exp_rise,
    "Chwirut1": _chwirut,
    "Chwirut2": _chwirut,
    "Lanczos1": _lanczos,
    "Lanczos2": _lanczos,
    "Lanczos3": _lanczos,
    "Gauss1": _gauss,
    "Gauss2": _gauss,
    "Gauss3": _gauss,
    "DanWood": lambda b, x: b[0] * x ** b[1],
    "Misra1b": lambda b, x: b[0] * (1.0 - (1.0 + b[1] * x / 2.0) ** (-2.0)),
    "Kirby2": _rational((0, 1, 2), (3, 4)),
    "Hahn1": _rational((0, 1, 2, 3), (4, 5, 6)),
    "Thurber": _rational((0, 1, 2, 3), (4, 5, 6)),
    "Nelson": lambda b, x: b[0] - b[1] * x[:, 0] * jnp.exp(-b[2] * x[:, 1]),
    "MGH17": lambda b, x: b[0] + b[1] * jnp.exp(-x * b[3]) + b[2] * jnp.exp(-x * b[4]),
    "Misra1c": lambda b, x: b[0] * (1.0 - (1.0 + 2.0 * b[1] * x) ** (-0.5)),
    "Misra1d": lambda b, x: b[0] * b[1] * x * (1.0 + b[1] * x) ** (-1.0),
    "Roszman1": lambda b, x: b[0] - b[1] * x - jnp.arctan(b[2] / (x - b[3])) / PI,
    "ENSO": lambda b, x: (b[0] + b[1] * jnp.cos(2 * PI * x / 12) + b[2] * jnp.sin(2 * PI * x / 12)
                          + b[4] * jnp.cos(2 * PI * x / b[3]) + b[5] * jnp.sin(2 * PI * x / b[3])
                          + b[7] * jnp.cos(2 * PI * x / b[6]) + b[8] * jnp.sin(2 * PI * x / b[6])),
    "MGH09": lambda b, x: b[0] * (x ** 2 + x * b[1]) / (x ** 2 + x * b[2] + b[3]),
    "BoxBOD": _exp_rise,
    "Rat42": lambda b, x: b[0] / (1.0 + jnp.exp(b[1] - b[2] * x)),
    "MGH10": lambda b, x: b[0] * jnp.exp(b[1] / (x + b[2])),
    "Eckerle4": lambda b, x: (b[0] / b[1]) * jnp.exp(-0.5 * ((x - b[2]) / b[1]) ** 2),
    "Rat43": lambda b, x: b[0] / (1.0 + jnp.exp(b[1] - b[2] * x)) ** (1.0 / b[3]),
    "Bennett5": lambda b, x: b[0] * (b[1] + x) ** (-1.0 / b[2]),
}

LOG_RESPONSE = {"Nelson"}
"""Problems whose model is of log(y), not y."""


@dataclasses.dataclass(frozen=True)
class Problem:
    name: str
    starts: tuple[np.ndarray, np.ndarray]
    certified: np.ndarray
    certified_sd: np.ndarray
    rss: float
    residual_sd: float
    x: np.ndarray
    y: np.ndarray
    """The response the model predicts (log of the file's y for Nelson)."""

    def model(self, b, x):
        return MODELS[self.name](b, x)

    def residuals(self, b):
        """Model minus response, unweighted."""
        return self.model(b, jnp.asarray(self.x)) - jnp.asarray(self.y)


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse(path: Path) -> Problem:
    """One StRD file: parameters from the ``bN = start1 start2 certified sd`` lines, the
    certified summary statistics, and the numeric rows after the ``Data: y x`` header."""
    text = Path(path).read_text()
    lines = text.splitlines()
    rows = [re.match(rf"\s*b(\d+)\s*=\s*({_NUM})\s+({_NUM})\s+({_NUM})\s+({_NUM})\s*$", ln) for ln in lines]
    pars = np.array([[float(m.group(k)) for k in (2, 3, 4, 5)] for m in rows if m])
    rss = float(re.search(rf"Residual Sum of Squares:\s*({_NUM})", text).group(1))
    rsd = float(re.search(rf"Residual Standard Deviation:\s*({_NUM})", text).group(1))
    header = next(i for i, ln in enumerate(lines) if re.match(r"\s*Data:\s+y\b", ln))
    data = np.array([[float(v) for v in ln.split()] for ln in lines[header + 1:] if ln.strip()])
    name = Path(path).stem
    y = data[:, 0]
    x = data[:, 1] if data.shape[1] == 2 else data[:, 1:]
    if name in LOG_RESPONSE:
        y = np.log(y)
    return Problem(name, (pars[:, 0], pars[:, 1]), pars[:, 2], pars[:, 3], rss, rsd, x, y)


def load_all(directory: Path = STRD_DIR) -> list[Problem]:
    """Every problem of the folder, in name order."""
    return [parse(p) for p in sorted(Path(directory).glob("*.dat"))]


def digits(estimate, certified) -> np.ndarray:
    """The StRD's log relative error per parameter: the number of correct significant
    digits, -log10(|estimate - certified| / |certified|) (15 where they agree exactly)."""
    est, cert = np.asarray(estimate, float), np.asarray(certified, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        lre = -np.log10(np.abs(est - cert) / np.abs(cert))
    return np.where(np.isfinite(lre), np.minimum(lre, 15.0), np.where(est == cert, 15.0, 0.0))

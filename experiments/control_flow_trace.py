"""Issue 35, item 4: trace one fit through the modules of `identification`, as the issue
measured it ("it passes through 13 modules, and 41 times it returns to a module it had
already left").

    PYTHONPATH=. python experiments/control_flow_trace.py [FILES...] [-- fit options as keywords]

Runs `identification.fit.fit` on the files (default data/*.csv) under `sys.setprofile`
and records, for every Python call into a function defined under identification/, that
function's module. Consecutive calls in the same module are one visit. Printed:

* the modules visited, and the visits that return to a module the fit had already left;
* the same with every optimiser run taken as one visit (everything under a call of
  `optimize.levenberg_marquardt`, whose iterations step through lm_step and curvature by
  design): the stages' own back-and-forth;
* the module pairs crossed most often in that second count.

The compile is done first, outside the trace (a fit of the same files with a compile
cache), so that the trace sees the fit's own control flow and not jax's tracing.
"""

from __future__ import annotations

import argparse
import collections
import glob
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from identification.data import load_dataset  # noqa: E402
from identification.fit import fit  # noqa: E402

PACKAGE = str(ROOT / "identification")
OPTIMISER = ("identification.fit.optimize", "levenberg_marquardt")


def trace(run) -> tuple[list[str], list[str]]:
    """(visits, visits with each optimiser run as one) of the `identification` modules
    while ``run()`` runs."""
    calls: list[tuple[str, bool]] = []  # (module, inside an optimiser run)
    depth = {"optimiser": 0}

    def profile(frame, event, arg):
        code = frame.f_code
        if not code.co_filename.startswith(PACKAGE):
            return
        module = frame.f_globals.get("__name__", "?")
        is_optimiser = (module, code.co_name) == OPTIMISER
        if event == "call":
            calls.append((module, depth["optimiser"] > 0))
            depth["optimiser"] += is_optimiser
        elif event == "return" and is_optimiser:
            depth["optimiser"] -= 1

    sys.setprofile(profile)
    try:
        run()
    finally:
        sys.setprofile(None)
    visits = _collapse(m for m, _ in calls)
    coarse = _collapse(m for m, inside in calls if not inside)
    return visits, coarse


def _collapse(modules) -> list[str]:
    out: list[str] = []
    for m in modules:
        if not out or out[-1] != m:
            out.append(m)
    return out


def returns(visits: list[str]) -> int:
    """Visits to a module that had been visited and left before."""
    seen, n = set(), 0
    for m in visits:
        n += m in seen
        seen.add(m)
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", default=sorted(glob.glob(str(ROOT / "data" / "*.csv"))))
    args = ap.parse_args()
    datasets = [load_dataset(f) for f in args.files]
    cache: dict = {}
    fit(datasets, compile_cache=cache)  # compiled outside the trace
    visits, coarse = trace(lambda: fit(datasets, compile_cache=cache))
    short = lambda m: m.removeprefix("identification.")  # noqa: E731
    print(f"files: {', '.join(Path(f).name for f in args.files)}")
    print(f"every call: {len(set(visits))} modules, {len(visits)} visits, {returns(visits)} returns to a module left before")
    print(f"each optimiser run as one visit: {len(set(coarse))} modules, {len(coarse)} visits, "
          f"{returns(coarse)} returns")
    print("modules: " + ", ".join(sorted(short(m) for m in set(coarse))))
    pairs = collections.Counter(tuple(sorted((short(a), short(b)))) for a, b in zip(coarse, coarse[1:]))
    print("most crossed: " + "; ".join(f"{a} <-> {b} {n}x" for (a, b), n in pairs.most_common(8)))


if __name__ == "__main__":
    main()

"""Issue 35, item 4: trace one fit through the modules of `identification`, as the issue
measured it ("it passes through 13 modules, and 41 times it returns to a module it had
already left").

    PYTHONPATH=. python experiments/control_flow_trace.py [FILES...] [-- fit options as keywords]

Runs `identification.fit.fit` on the files (default data/*.csv) under `sys.setprofile`
and records, for every Python call into a function defined under identification/, that
function's module. Consecutive calls in the same module are one visit. Printed:

* for the calls down to depth 1 (the stages that `fit` calls), 2, 3 and every depth: the
  modules visited, and the visits that return to a module the fit had already left, with
  every optimiser run taken as one visit (everything under a call of
  `optimize.levenberg_marquardt`, whose iterations step through lm_step and curvature by
  design);
* the module pairs crossed most often at each depth.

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


def trace(run) -> list[tuple[str, int, bool]]:
    """(module, depth, inside an optimiser run) of every call into `identification` while
    ``run()`` runs; depth 0 is `fit` itself, 1 the functions it calls, and so on."""
    calls: list[tuple[str, int, bool]] = []
    state = {"depth": -1, "optimiser": 0}

    def profile(frame, event, arg):
        code = frame.f_code
        if not code.co_filename.startswith(PACKAGE):
            return
        module = frame.f_globals.get("__name__", "?")
        is_optimiser = (module, code.co_name) == OPTIMISER
        if event == "call":
            state["depth"] += 1
            calls.append((module, state["depth"], state["optimiser"] > 0))
            state["optimiser"] += is_optimiser
        elif event == "return":
            state["depth"] -= 1
            state["optimiser"] -= is_optimiser

    sys.setprofile(profile)
    try:
        run()
    finally:
        sys.setprofile(None)
    return calls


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
    calls = trace(lambda: fit(datasets, compile_cache=cache))
    short = lambda m: m.removeprefix("identification.")  # noqa: E731
    print(f"files: {', '.join(Path(f).name for f in args.files)}")
    for depth in (1, 2, 3, None):
        chosen = [m for m, d, inside in calls if not inside and (depth is None or d <= depth)]
        visits = _collapse(chosen)
        label = "every depth" if depth is None else f"calls to depth {depth}"
        print(f"{label} (each optimiser run one visit): {len(set(visits))} modules, {len(visits)} visits, "
              f"{returns(visits)} returns to a module left before")
        pairs = collections.Counter(tuple(sorted((short(a), short(b)))) for a, b in zip(visits, visits[1:]))
        print("    most crossed: " + "; ".join(f"{a} <-> {b} {n}x" for (a, b), n in pairs.most_common(5)))

if __name__ == "__main__":
    main()

"""The layout of issue 12, read from the source with `ast` (nothing is imported).

Imports run one way, ``cli -> report -> (fitting, tuning) -> ieha_jax``:

* nothing outside ``identification/cli/`` imports ``identification.cli``;
* ``identification/report/`` imports no CLI;
* the fitting modules (``identification/*.py``), ``identification/tuning/`` and
  ``identification/design/`` import none
  of matplotlib, ``identification.report``, ``identification.cli``;
* ``ieha_jax/`` imports nothing from ``identification``;

and no module of ``identification/`` is over 600 lines, no function over 100 lines (def
line to last line, nested functions and methods included).

Every import counts, also one inside a function (the CLI imports lazily); a relative
import is resolved against the module's package, and ``from package import name`` counts
as importing ``package.name`` as well (``name`` may be a submodule).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported(path: Path) -> set[str]:
    """Every module name an import statement of ``path`` names, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return found


def _imports_of(modules: list[Path], forbidden: tuple[str, ...]) -> list[str]:
    """``module: imported`` for each import of ``modules`` that is, or lies inside, a
    ``forbidden`` module."""
    bad = []
    for path in modules:
        for imported in sorted(_imported(path)):
            if any(imported == f or imported.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)}: {imported}")
    return bad


def _under(path: Path, folder: str) -> bool:
    return (ROOT / folder) in path.parents


def test_resolves_relative_imports():
    # The checks below are only as good as the resolution of `from ..x import y`.
    here = ROOT / "identification" / "report" / "fit.py"
    assert {"identification.optimize", "identification.report.common", "ieha_jax"} <= _imported(here)
    init = ROOT / "identification" / "cli" / "__init__.py"
    assert "identification.cli.main" in _imported(init)
    # and a forbidden import is found, also inside a function (cli/fit.py imports the
    # report at module level and `from .. import report` in a step)
    cli_fit = ROOT / "identification" / "cli" / "fit.py"
    assert "identification.report" in _imported(cli_fit)
    assert _imports_of([cli_fit], ("identification.report",))


def test_nothing_outside_the_cli_imports_it():
    outside = [p for p in _modules("identification") + _modules("ieha_jax")
               if not _under(p, "identification/cli")]
    assert not _imports_of(outside, ("identification.cli",))


def test_report_imports_no_cli():
    report = [p for p in _modules("identification") if _under(p, "identification/report")]
    assert report, "identification/report/ has no module"
    assert not _imports_of(report, ("identification.cli",))


def test_fitting_and_tuning_import_no_report_cli_or_matplotlib():
    fitting = sorted((ROOT / "identification").glob("*.py"))
    tuning = [p for p in _modules("identification") if _under(p, "identification/tuning")]
    design = [p for p in _modules("identification") if _under(p, "identification/design")]
    assert fitting and tuning and design
    assert not _imports_of(fitting + tuning + design,
                           ("matplotlib", "identification.report", "identification.cli"))


def test_model_package_imports_nothing_from_identification():
    assert not _imports_of(_modules("ieha_jax"), ("identification",))


@pytest.mark.parametrize("path", _modules("identification"), ids=lambda p: str(p.relative_to(ROOT)))
def test_module_and_function_sizes(path):
    text = path.read_text()
    n_lines = len(text.splitlines())
    too_long = [f"{node.name} (line {node.lineno}): {node.end_lineno - node.lineno + 1} lines"
                for node in ast.walk(ast.parse(text, filename=str(path)))
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert n_lines <= MAX_MODULE_LINES and not too_long, (
        f"{path.relative_to(ROOT)}: {n_lines} lines (at most {MAX_MODULE_LINES}); functions over "
        f"{MAX_FUNCTION_LINES} lines: {too_long or 'none'}")

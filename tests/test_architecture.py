"""The layout of identification/, read from the source with `ast` (nothing is imported).

identification/ is a house of capabilities, one subpackage each, and imports run one way
(`LAYERS`, lowest first):

    ieha_jax -> engine -> data -> fit -> uncertainty -> (design, tuning, validation) -> report -> cli

* a module imports only from its own layer or below, and from its own layer only inside
  its own subpackage (design, tuning and validation do not import each other);
* the capabilities (everything below report) import no matplotlib;
* no import cycle between modules, counting imports inside functions (the CLI imports
  lazily) and a package's ``__init__`` as the module the package name stands for;
* one module per idea: no two names of capability modules or packages that are forms
  of one word (profile and profiling, compare and comparison);
* at most `MAX_TOP_LEVEL_MODULES` modules at the top of identification/ beside the
  subpackages;
* no module over 600 lines, no function over 100 lines (def line to last line, nested
  functions and methods included).

A relative import is resolved against the module's package, and ``from package import
name`` counts as importing ``package.name`` where that is a module, else ``package``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100
MAX_TOP_LEVEL_MODULES = 6
LAYERS = (
    ("ieha_jax",),
    ("identification.engine",),
    ("identification.data",),
    ("identification.fit",),
    ("identification.uncertainty",),
    ("identification.design", "identification.tuning", "identification.validation"),
    ("identification",),  # the package's public face: re-exports data, fit, uncertainty
    ("identification.report",),
    ("identification.cli",),
)
CAPABILITIES = ("identification.engine", "identification.data", "identification.fit",
                "identification.uncertainty", "identification.design", "identification.tuning",
                "identification.validation")
WORD_FORMS = ("ing", "s", "er", "ion", "ation", "ison", "ics")


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


ALL = {_module_name(p): p for p in _modules("identification") + _modules("ieha_jax")}


def _imported(path: Path) -> set[str]:
    """Every module an import statement of ``path`` names, relative imports resolved:
    ``from p import n`` is ``p.n`` where that is a module of ours, else ``p``."""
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
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in ALL else base)
    return found


def _ours(imported: set[str]) -> set[str]:
    return {m for m in imported if m in ALL}


def _layer(module: str) -> tuple[int, str]:
    """(rank, owning package) of a module: the longest layer prefix it lies in."""
    best = None
    for rank, names in enumerate(LAYERS):
        for owner in names:
            if module == owner or module.startswith(owner + "."):
                if best is None or len(owner) > len(best[1]):
                    best = (rank, owner)
    assert best is not None, f"{module} lies in no layer of LAYERS"
    return best


def _under(path: Path, folder: str) -> bool:
    return (ROOT / folder) in path.parents


def test_resolves_relative_imports():
    # The checks below are only as good as the resolution of `from ..x import y`.
    here = ROOT / "identification" / "report" / "fit.py"
    assert {"identification.fit.optimize", "identification.report.common"} <= _imported(here)
    init = ROOT / "identification" / "cli" / "__init__.py"
    assert "identification.cli.main" in _imported(init)
    # a lazy import inside a function counts (cli/fit.py imports the fit in a step)
    cli_fit = ROOT / "identification" / "cli" / "fit.py"
    assert "identification.fit" in _imported(cli_fit)
    # and an upward import is found
    assert _layer("identification.cli.fit")[0] > _layer("identification.fit.stages")[0]


@pytest.mark.parametrize("name", sorted(ALL), ids=str)
def test_every_import_of_ours_names_a_module_that_exists(name):
    # A stale import (a module that moved) is otherwise invisible here until it runs.
    missing = sorted(m for m in _imported(ALL[name])
                     if m.split(".")[0] in ("identification", "ieha_jax") and m not in ALL)
    assert not missing, f"{name} imports modules that do not exist: {missing}"


def test_every_module_lies_in_a_layer():
    for name in ALL:
        _layer(name)


@pytest.mark.parametrize("name", sorted(ALL), ids=str)
def test_imports_run_one_way(name):
    rank, owner = _layer(name)
    bad = []
    for imported in sorted(_ours(_imported(ALL[name]))):
        r, o = _layer(imported)
        if r > rank or (r == rank and o != owner):
            bad.append(f"{imported} (layer {r}, {o})")
    assert not bad, f"{name} (layer {rank}, {owner}) imports upward or sideways: {bad}"


def test_capabilities_import_no_matplotlib_report_or_cli():
    paths = [ALL[n] for n in ALL if any(n == c or n.startswith(c + ".") for c in CAPABILITIES)]
    paths += _modules("ieha_jax")
    assert len(paths) > 30
    bad = [f"{p.relative_to(ROOT)}: {m}" for p in paths for m in _imported(p)
           if m.split(".")[0] == "matplotlib" or m.startswith(("identification.report", "identification.cli"))]
    assert not bad


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (or a self-import): Tarjan."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    graph = {n: _ours(_imported(p)) - {n} for n, p in ALL.items()}
    assert not _cycles(graph)


def _forms_of_one_word(a: str, b: str) -> bool:
    sa, sb = a.rstrip("e"), b.rstrip("e")
    return a != b and any(sa + f == sb or sb + f == sa for f in WORD_FORMS + ("",))


def test_word_forms_are_caught():
    assert _forms_of_one_word("profile", "profiling")
    assert _forms_of_one_word("compare", "comparison")
    assert not _forms_of_one_word("profile", "program_store")


def test_one_module_per_idea():
    # The capabilities' modules and packages; report/ and cli/ name theirs after the
    # commands they serve (cli/tune.py is `ieha tune`, on tuning/).
    stems = sorted({n.rpartition(".")[2] for n in ALL
                    if any(n == c or n.startswith(c + ".") for c in CAPABILITIES)})
    clashes = [(a, b) for i, a in enumerate(stems) for b in stems[i + 1:] if _forms_of_one_word(a, b)]
    assert not clashes, f"two names for one idea: {clashes}"


def test_top_level_is_small():
    top = [p.name for p in (ROOT / "identification").glob("*.py") if p.name != "__init__.py"]
    assert len(top) <= MAX_TOP_LEVEL_MODULES, f"identification/ has {len(top)} top-level modules: {top}"
    packages = {p.name for p in (ROOT / "identification").iterdir() if (p / "__init__.py").exists()}
    assert {"data", "fit", "uncertainty", "design", "tuning", "report", "cli"} <= packages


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

"""The package's import graph, read from the source with ``ast`` (nothing is imported): no cycles between modules,
the command line (``edm_sfm/cli/``) on top of the library and the only user of argparse.

Every import counts, also those inside functions and under ``if TYPE_CHECKING``: a cycle through a deferred import
still ties the modules together. ``from package import name`` is an edge to the submodule ``package.name`` where
that module exists, else to ``package`` itself; the implicit import of a module's parent packages is not an edge.
"""

from __future__ import annotations

import ast
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "edm_sfm"
CLI = f"{PACKAGE}.cli"

# Known cycles outside the command line, each a strongly connected set of modules, to be broken one by one; an
# entry here that no longer is a cycle fails the test too, so that the list only shrinks (none left).
KNOWN_CYCLES: list[frozenset[str]] = []


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@lru_cache(maxsize=1)
def modules() -> dict[str, Path]:
    """Module name -> file, for every .py file of the package."""
    return {_module_name(path): path for path in sorted((ROOT / PACKAGE).rglob("*.py"))}


def _internal(name: str) -> str | None:
    """The package module ``name`` refers to: itself, or the closest enclosing one (``a.b.attr`` -> ``a.b``)."""
    known = modules()
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> tuple[set[str], set[str]]:
    """(package modules, top-level names of other packages) that ``module`` imports."""
    path = modules()[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    internal, external = set(), set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package, one level up per extra dot
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules() else base for alias in node.names]
        else:
            continue
        for target in targets:
            if target == PACKAGE or target.startswith(PACKAGE + "."):
                internal.add(_internal(target))
            else:
                external.add(target.partition(".")[0])
    internal.discard(module)
    return internal, external


@lru_cache(maxsize=1)
def graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports."""
    return {module: _imports(module)[0] for module in modules()}


def strongly_connected(edges: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[frozenset[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in sorted(edges.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return found


def a_cycle(component: frozenset[str], edges: dict[str, set[str]]) -> list[str]:
    """One import cycle through a component's first module, as a path a -> ... -> a (breadth first: shortest)."""
    start = min(component)
    paths = {start: [start]}
    queue = [start]
    while queue:
        node = queue.pop(0)
        for other in sorted(edges[node] & component):
            if other == start:
                return paths[node] + [start]
            if other not in paths:
                paths[other] = paths[node] + [other]
                queue.append(other)
    raise AssertionError(f"{sorted(component)} is not strongly connected")


def _outside_cli() -> list[str]:
    return [m for m in modules() if m != CLI and not m.startswith(CLI + ".")]


def test_the_graph_is_read():
    """A guard against a parser that finds nothing: known edges of absolute, relative and in-function imports."""
    edges = graph()
    assert len(edges) > 50
    assert f"{CLI}.common" in edges[f"{CLI}.bench"]  # from .common import ... (relative)
    assert f"{PACKAGE}.bench.two_view" in edges[f"{CLI}.bench"]  # from ..bench import two_view (inside a function)
    assert f"{PACKAGE}.errors" in edges[f"{PACKAGE}.bench.tour"]  # from edm_sfm.errors import InputError
    assert "argparse" in _imports(f"{CLI}.common")[1]
    cycle = strongly_connected({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}})
    assert cycle == [frozenset("abc")] and a_cycle(cycle[0], {"a": {"b"}, "b": {"c"}, "c": {"a"}}) == list("abca")


def test_no_import_cycles():
    edges = graph()
    components = strongly_connected(edges)
    new = [c for c in components if c not in KNOWN_CYCLES]
    assert not new, "import cycles:\n" + "\n".join(" -> ".join(a_cycle(c, edges)) for c in new)
    gone = [sorted(c) for c in KNOWN_CYCLES if c not in components]
    assert not gone, f"no longer cycles, remove them from KNOWN_CYCLES: {gone}"


def test_only_the_command_line_imports_the_command_line():
    offenders = {m: sorted(t for t in graph()[m] if t == CLI or t.startswith(CLI + ".")) for m in _outside_cli()}
    assert not {m: t for m, t in offenders.items() if t}, "library modules importing edm_sfm.cli"


def test_argparse_only_in_the_command_line():
    offenders = [m for m in _outside_cli() if "argparse" in _imports(m)[1]]
    assert not offenders, f"argparse outside edm_sfm/cli/: {offenders}"

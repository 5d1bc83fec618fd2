"""No import cycles among the installed packages' modules.

The module graph is read from the source with :mod:`ast`, never by importing: an edge ``a -> b`` for every
``import b`` / ``from b import ...`` in ``a`` (a ``from pkg import name`` whose ``name`` is a submodule is an edge
to that submodule), at module level and inside functions alike. A late import inside a function is how a cycle is
hidden, not dissolved: the two modules still need each other, and which one may be imported first depends on
the order of calls. So every import counts, wherever it stands, except those under ``if TYPE_CHECKING:``, which
never run. A late import that defers an optional or heavy dependency is fine as long as it closes no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: installed package name -> source folder (pyproject's package-dir)
PACKAGES = {
    "mobjaverse": "mobjaverse",
    "mobjaverse_pipelines": "pipelines",
    "mobjaverse_schemas": "schemas",
    "topocap_model": "topocap_model",
}


def modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the installed packages."""
    out = {}
    for pkg, folder in PACKAGES.items():
        base = ROOT / folder
        for f in sorted(base.rglob("*.py")):
            rel = f.relative_to(base).with_suffix("")
            folders = [base.joinpath(*rel.parts[:i]) for i in range(len(rel.parts))]
            if not all((d / "__init__.py").is_file() for d in folders):
                continue  # not inside a package (node_modules, scripts)
            parts = [pkg, *rel.parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """The ids of the nodes under ``if TYPE_CHECKING:`` blocks."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name`` (file ``path``) imports, anywhere in its body."""
    tree = ast.parse(path.read_text(), str(path))
    skip = _type_checking_nodes(tree)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # ``import a.b.c`` of a name inside c: the deepest module named
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {m: imports_of(m, p, known) for m, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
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
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_late_and_relative_imports():
    g = graph()
    assert "mobjaverse_pipelines.plans" in g["mobjaverse_pipelines.base"]  # relative, module level
    assert "topocap_model.checkpoint" in g["topocap_model.train"]  # ``from . import checkpoint``
    assert len(g) > 150


def test_cycle_finder_finds_a_cycle_through_a_late_import(tmp_path):
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .a import g\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from . import a\n")
    known = {"p", "p.a", "p.b", "p.c"}
    g = {m: imports_of(m, pkg / f"{m.partition('.')[2] or '__init__'}.py", known) for m in known}
    assert g["p.c"] == set()
    assert cycles(g) == [["p.a", "p.b"]]


def test_no_import_cycles():
    found = cycles(graph())
    assert not found, "import cycles (each a set of modules that import each other):\n" + "\n".join(
        " <-> ".join(c) for c in found
    )

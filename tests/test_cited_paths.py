"""Every file of the repository that a docstring, a comment or a documentation page cites exists.

A citation is a path ending in ``.py``, a ``docs/*.md`` page or a document named in capitals (``README.md``), in
a docstring or a comment of the repository's Python files, or anywhere in ``README.md`` and ``docs/*.md``
(where relative Markdown links count too). A path with a folder resolves against the repository root, the
citing file's folder or one of its parents, or a package folder (``flow/model.py`` inside ``topocap_model/``);
a bare file name (``heading.py``) must name some file of the repository. Paths outside it (``../shared/...``),
URLs and patterns (``*``, ``NN_``) are not citations of a repository file.
"""

from __future__ import annotations

import ast
import io
import os
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("mobjaverse", "pipelines", "topocap_model", "schemas", "tests", "benchmarks", "experiments", "tools")
SKIP_PARTS = {"node_modules", ".venv", ".venv-blender", "__pycache__", ".git"}
#: a path-like token ending in .py, a docs page, or a top-level document named in capitals (README.md)
CITED = re.compile(
    r"(?<![\w./-])((?:\.\./)*[\w.-]+(?:/[\w.-]+)*\.py|docs/[\w.-]+\.md|(?:\.\./)*(?:[\w.-]+/)*[A-Z][A-Z_]+\.md)(?![\w/])"
)
#: capitalised names that are files the code writes or placeholders of a usage line, not citations
WRITTEN = {"LICENSE.md", "TABLE.md"}
MD_LINK = re.compile(r"\]\(([\w./-]+\.(?:md|py))(?:#[\w-]*)?\)")


def python_files() -> list[Path]:
    out = []
    for top in SOURCES:
        for f in (ROOT / top).rglob("*.py"):
            if not SKIP_PARTS & set(f.relative_to(ROOT).parts):
                out.append(f)
    return sorted(out)


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_of(path: Path) -> str:
    """The docstrings and comments of a Python file."""
    text = path.read_text(encoding="utf-8")
    parts = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            parts.append(tok.string)
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                parts.append(doc)
    return "\n".join(parts)


def _names() -> set[str]:
    """The name of every file and folder of the repository."""
    out: set[str] = set()
    for _, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in SKIP_PARTS]
        out.update(dirs, files)
    return out


def resolves(cited: str, where: Path, names: set[str]) -> bool:
    if cited.startswith("../") and (
        cited.lstrip("./").startswith("shared/") or not (where.parent / cited).resolve().is_relative_to(ROOT)
    ):
        return True  # outside the repository (../shared/... beside the checkout): not ours to check
    if "/" not in cited:
        return cited in names
    bases = [ROOT, *[d for d in where.parents if d.is_relative_to(ROOT)]]
    bases += [ROOT / top for top in SOURCES]
    return any((b / cited).exists() for b in bases)


def citations(path: Path) -> list[str]:
    text = prose_of(path) if path.suffix == ".py" else path.read_text(encoding="utf-8")
    found = [m.group(1) for m in CITED.finditer(text)]
    if path.suffix == ".md":
        found += [m.group(1) for m in MD_LINK.finditer(text) if "://" not in m.group(1)]
    # patterns, and the example names of a how-to page (``mobjaverse/readers/myformat.py``), cite no file
    return [c for c in found if c not in WRITTEN and not re.search(r"[*{}<>]|NN_|XXX|(^|/)(test_)?my\w*\.py$", c)]


def missing() -> list[str]:
    names = _names()
    out = []
    for path in [*python_files(), *doc_files()]:
        for cited in dict.fromkeys(citations(path)):
            if not resolves(cited, path, names):
                out.append(f"{path.relative_to(ROOT)}: {cited}")
    return out


def test_the_scan_finds_citations_in_comments_docstrings_and_pages(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('"""See docs/nosuch.md."""\n\nx = "docs/not-a-citation.md"  # and flow/gone.py\n')
    assert set(citations(f)) == {"flow/gone.py", "docs/nosuch.md"}  # not the string constant
    g = tmp_path / "n.py"
    g.write_text("# conventions: REPRESENTATION.md\n")
    assert citations(g) == ["REPRESENTATION.md"]
    names = _names()
    assert not resolves("flow/gone.py", ROOT / "topocap_model" / "x.py", names)
    assert not resolves("docs/nosuch.md", ROOT / "mobjaverse" / "x.py", names)
    assert not resolves("gone.py", ROOT / "mobjaverse" / "x.py", names)
    assert not resolves("REPRESENTATION.md", ROOT / "mobjaverse" / "x.py", names)
    assert resolves("flow/model.py", ROOT / "topocap_model" / "x.py", names)  # inside a package folder
    assert resolves("docs/conventions.md", ROOT / "mobjaverse" / "x.py", names)
    assert resolves("../shared/docs/anything.md", ROOT / "docs" / "x.md", names)  # outside the repository


def test_every_cited_repository_file_exists():
    gone = missing()
    assert not gone, "cited files that are not in the repository:\n" + "\n".join(gone)

"""Run a project command as if some optional modules were not installed (a base install, simulated).

    python -m tests.cli.without_modules torch,matplotlib -- mobjaverse.cli ingest ...
    python -m tests.cli.without_modules BASE -- mobjaverse.cli ingest ...

Imports of the named top-level modules (and their submodules) raise ModuleNotFoundError, as in an environment
where they are absent; then the module after ``--`` runs as ``python -m`` would run it. ``BASE`` blocks every
module that ``pip install .`` (no extras) would not provide: anything outside the standard library, the
project's own packages and the distributions its ``[project].dependencies`` pull in (read from pyproject.toml,
followed through their own requirements), so a new optional dependency is blocked without being listed here.
"""

import importlib.metadata as md
import re
import runpy
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PROJECT = {"mobjaverse", "mobjaverse_pipelines", "mobjaverse_schemas", "topocap_model", "tests"}
#: what the interpreter and the virtual environment load by themselves (path hooks, editable-install finders,
#: the build configuration)
STARTUP = ("_distutils_hack", "__editable__", "_virtualenv", "sitecustomize", "usercustomize", "_sysconfigdata")


def _dist(requirement: str) -> str:
    return re.split(r"[\s\[<>=!~;(]", requirement.strip(), maxsplit=1)[0].lower().replace("_", "-")


def base_modules() -> set[str]:
    """Top-level module names a base install provides besides the standard library."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    todo, dists = [_dist(d) for d in deps], set()
    while todo:
        d = todo.pop()
        if d in dists:
            continue
        dists.add(d)
        try:
            reqs = md.requires(d) or []
        except md.PackageNotFoundError:
            continue
        todo += [_dist(r) for r in reqs if "extra ==" not in r.replace('"', "").replace("'", "")]
    names = {m for m, ds in md.packages_distributions().items() if any(_dist(x) in dists for x in ds)}
    return names | PROJECT | set(sys.stdlib_module_names)


class _Blocker:
    def __init__(self, names=(), allowed=None):
        self.names = set(names)
        self.allowed = allowed

    def blocked(self, top: str) -> bool:
        if self.allowed is not None:
            return top not in self.allowed and not top.startswith(STARTUP)
        return top in self.names

    def find_spec(self, fullname, path=None, target=None):
        if self.blocked(fullname.split(".")[0]):
            raise ModuleNotFoundError(f"No module named {fullname!r} (simulated absent)", name=fullname)
        return None


if __name__ == "__main__":
    i = sys.argv.index("--")
    if sys.argv[1] == "BASE":
        blocker = _Blocker(allowed=base_modules())
    else:
        blocker = _Blocker([n for n in sys.argv[1].split(",") if n])
    for n in list(sys.modules):
        if blocker.blocked(n.split(".")[0]):
            del sys.modules[n]
    sys.meta_path.insert(0, blocker)
    module = sys.argv[i + 1]
    sys.argv = [module, *sys.argv[i + 2 :]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)

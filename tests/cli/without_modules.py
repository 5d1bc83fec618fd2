"""Run a project command as if some optional modules were not installed (a base install, simulated).

    python -m tests.cli.without_modules torch,matplotlib -- mobjaverse.cli ingest ...

Imports of the named top-level modules (and their submodules) raise ModuleNotFoundError, as in an environment
where they are absent; then the module after ``--`` runs as ``python -m`` would run it.
"""

import runpy
import sys


class _Blocker:
    def __init__(self, names):
        self.names = set(names)

    def find_spec(self, fullname, path=None, target=None):
        if fullname.split(".")[0] in self.names:
            raise ModuleNotFoundError(f"No module named {fullname!r} (simulated absent)", name=fullname)
        return None


if __name__ == "__main__":
    i = sys.argv.index("--")
    blocked = [n for n in sys.argv[1].split(",") if n]
    for n in list(sys.modules):
        if n.split(".")[0] in blocked:
            del sys.modules[n]
    sys.meta_path.insert(0, _Blocker(blocked))
    module = sys.argv[i + 1]
    sys.argv = [module, *sys.argv[i + 2 :]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)

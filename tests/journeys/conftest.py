"""The journeys' set-up: an environment under test, a working folder laid out as a fresh clone, the README run.

Two environments: ``plain``, a venv made by ``python -m venv`` and ``pip install .`` of a copy of the repository
with no extras (built once per test session under a temporary folder), and ``full``, the repository's ``.venv``
with every extra. For each, a working folder holds ``.venv`` (a link to the environment), ``.venv-blender`` (the
Blender workers' environment, which no pip extra provides), the repository folders
the README's commands name (``pipelines/configs/...``) and ``../shared/assets``: a copy of the real shared assets
where present plus the generated corpus (:mod:`tests.journeys.corpus`). The README's quick-start commands then
run there, literally and in order, each in its own shell; every later step of a journey runs in the same folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from tests.conftest import ASSETS, REPO
from tests.journeys import readme
from tests.journeys.corpus import write_corpus

ENVIRONMENTS = ("plain", "full")
#: Seconds one command of a journey may take.
COMMAND_TIMEOUT = 600


@dataclass
class Step:
    """One command of a journey and what it did."""

    cmd: str
    rc: int
    out: str
    err: str
    seconds: float

    def names_extra(self, extra: str | None = None) -> bool:
        """Exit 2 with one line on stderr that names an extra (``extra``, or any) to install."""
        lines = [line for line in self.err.strip().splitlines() if line.strip()]
        want = f"mobjaverse[{extra}]" if extra else "mobjaverse["
        return self.rc == 2 and len(lines) == 1 and want in lines[0] and "Traceback" not in self.err

    def describe(self) -> str:
        return f"`{self.cmd}` exited {self.rc} after {self.seconds:.1f} s; stderr tail:\n{self.err[-2500:]}"


@dataclass
class Journey:
    """A working folder, the environment it runs commands with, and the steps run so far (by key)."""

    name: str
    work: Path
    venv: Path
    env: dict[str, str]
    readme: list[Step] = field(default_factory=list)
    steps: dict[str, Step] = field(default_factory=dict)
    cache: dict[str, object] = field(default_factory=dict)

    @property
    def plain(self) -> bool:
        return self.name == "plain"

    def run(self, cmd: str, timeout: float = COMMAND_TIMEOUT) -> Step:
        """Run one shell command line in the working folder."""
        t0 = time.monotonic()
        try:
            r = subprocess.run(
                ["bash", "-c", cmd], cwd=self.work, env=self.env, capture_output=True, text=True, timeout=timeout
            )
            rc, out, err = r.returncode, r.stdout, r.stderr
        except subprocess.TimeoutExpired as e:
            rc, out, err = 124, _text(e.stdout), _text(e.stderr) + f"\n(timed out after {timeout} s)"
        return Step(cmd, rc, out, err, time.monotonic() - t0)

    def step(self, key: str, cmd: str, timeout: float = COMMAND_TIMEOUT) -> Step:
        """Run ``cmd`` once per journey (tests that share a step reuse its result)."""
        if key not in self.steps:
            self.steps[key] = self.run(cmd, timeout)
        return self.steps[key]

    def readme_step(self, prefix: str) -> Step:
        """The README command that starts with ``prefix`` (after ``.venv/bin/``)."""
        for s in self.readme:
            if s.cmd.removeprefix(".venv/bin/").startswith(prefix):
                return s
        raise AssertionError(f"the README's quick start has no `{prefix}` command: {[s.cmd for s in self.readme]}")


def _text(b: bytes | str | None) -> str:
    if b is None:
        return ""
    return b if isinstance(b, str) else b.decode(errors="replace")


def _clean_env() -> dict[str, str]:
    """The caller's environment without what would let the project leak in from elsewhere."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP") and not k.startswith("MOBJAVERSE_")
    }
    # one thread per process: the journey runs beside other work, and smoke-sized models are faster on one
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
    return env


def _copy_repository(dst: Path) -> None:
    """The files of a clone (tracked and untracked, not ignored) plus the built 3D player bundle (``make viewer``)."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout.split(b"\0")
    bundle = REPO / "mobjaverse" / "viewer" / "static" / "player.js"
    names = [f.decode() for f in files if f] + (["mobjaverse/viewer/static/player.js"] if bundle.is_file() else [])
    for name in names:
        src = REPO / name
        if src.is_file() and not src.is_symlink():
            (dst / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / name)


@pytest.fixture(scope="session")
def plain_venv(tmp_path_factory) -> Path:
    """``python -m venv`` plus ``pip install .`` of a copy of the repository: the base dependencies only."""
    root = tmp_path_factory.mktemp("plain-install")
    src, venv = root / "src", root / "venv"
    _copy_repository(src)
    base = getattr(sys, "_base_executable", sys.executable)
    r = subprocess.run([base, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(src)],
        capture_output=True,
        text=True,
        timeout=900,
        env=_clean_env(),
    )
    assert r.returncode == 0, f"pip install . failed:\n{r.stderr[-4000:]}"
    return venv


def _layout(root: Path, venv: Path, commands: list[str]) -> Path:
    """``root/proj`` (the working folder) and ``root/shared/assets`` (real assets where present, generated corpus)."""
    assets = root / "shared" / "assets"
    if ASSETS.is_dir():
        shutil.copytree(ASSETS, assets, symlinks=True)
    write_corpus(assets / "generated")
    work = root / "proj"
    work.mkdir()
    (work / ".venv").symlink_to(venv, target_is_directory=True)
    # Blender is no pip extra: its environment sits beside the project's (make install-blender), for either install
    if (REPO / ".venv-blender").is_dir():
        (work / ".venv-blender").symlink_to((REPO / ".venv-blender").resolve(), target_is_directory=True)
    # the tracked repository folders the commands name by a relative path (a config file), as in a clone
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    folders = {line.split("/")[0] for line in tracked.splitlines() if "/" in line}
    named = {tok.split("/")[0] for c in commands for tok in c.split() if "/" in tok}
    for top in sorted(named & folders):
        (work / top).symlink_to(REPO / top, target_is_directory=True)
    return work


@pytest.fixture(scope="session", params=ENVIRONMENTS)
def journey(request, tmp_path_factory) -> Journey:
    """The README's quick start run in a fresh working folder with the environment ``plain`` or ``full``."""
    commands = readme.quick_start((REPO / "README.md").read_text())
    if request.param == "plain":
        venv = request.getfixturevalue("plain_venv")
    else:
        venv = REPO / ".venv"
        if not (venv / "bin" / "python").is_file():
            pytest.skip("no .venv with every extra (make install)")
    root = tmp_path_factory.mktemp(f"journey-{request.param}")
    work = _layout(root, venv, commands)
    j = Journey(request.param, work, venv, _clean_env())
    for cmd in commands:
        j.readme.append(j.run(cmd))
    yield j
    timings = {s.cmd: round(s.seconds, 2) for s in [*j.readme, *j.steps.values()]}
    out = REPO / "test-output" / "journeys"
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{j.name}-timings.json").write_text(json.dumps(timings, indent=1))

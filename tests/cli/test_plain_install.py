"""``pip install .`` with no extras, for real: a fresh virtual environment that pip fills from the package index
with the base dependencies only, then the commands a new user runs first.

The fast stand-in of the same journey, in every run, is ``tests/cli/test_optional.py`` (the modules a base
install lacks made unimportable); this one proves the packaging itself (entry points, package data, the
dependency list). It skips only when the package index cannot be reached.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mobjaverse import synthetic
from mobjaverse.writers.bvh import write_bvh
from mobjaverse.writers.gltf import write_gltf

REPO = Path(__file__).resolve().parents[2]
#: what the wheel is built from (pyproject.toml's packages and package data)
SOURCES = ("mobjaverse", "pipelines", "schemas", "topocap_model")
#: pip's words when the package index is out of reach (then the test cannot say anything about the project)
OFFLINE = ("Failed to establish a new connection", "Temporary failure in name resolution", "Network is unreachable")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]  # about 90 s, mostly pip downloading


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def plain_venv(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("plain")
    src = root / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("node_modules", "__pycache__", "*.pyc", ".cache")
    for name in SOURCES:
        shutil.copytree(REPO / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    venv = root / "v"
    r = _run([sys.executable, "-m", "venv", str(venv)], root)
    assert r.returncode == 0, r.stderr
    r = _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-input", str(src)], root, timeout=900)
    if r.returncode != 0 and any(w in r.stdout + r.stderr for w in OFFLINE):
        pytest.skip(f"the package index is unreachable: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    return venv


def _one_error_line(r: subprocess.CompletedProcess, *words: str) -> None:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, (r.returncode, r.stderr[-3000:])
    assert lines[0].startswith("mobjaverse: error: ") and all(w in lines[0] for w in words), lines[0]


def test_a_plain_install_runs_the_first_commands(plain_venv, tmp_path):
    bin_ = plain_venv / "bin"
    mj, py = str(bin_ / "mobjaverse"), str(bin_ / "python")
    r = _run([py, "-c", "import pygltflib"], tmp_path)
    assert r.returncode != 0 and "pygltflib" in r.stderr  # an extra's dependency, not the base install's
    r = _run([mj, "--help"], tmp_path)
    assert r.returncode == 0 and "curate" in r.stdout and "review" in r.stdout, r.stderr[-3000:]
    src = tmp_path / "src"
    src.mkdir()
    for i in range(4):
        clip = synthetic.make_clip(i, num_joints=6 + i, num_frames=24, seed=i)
        write_gltf(clip, src / f"rig{i}.glb", asset=synthetic.make_asset(clip))
        write_bvh(clip, src / f"rig{i}.bvh")
    r = _run([mj, "ingest", str(src), "--out", str(tmp_path / "data"), "-q"], tmp_path)
    assert r.returncode == 0 and "clips" in r.stdout, r.stderr[-3000:]
    r = _run([mj, "info", str(tmp_path / "data")], tmp_path)
    assert r.returncode == 0 and "clips" in r.stdout, r.stderr[-3000:]
    r = _run([mj, "review", str(tmp_path / "data")], tmp_path)
    _one_error_line(r, "pip install 'mobjaverse[review]'")
    r = _run([mj, "curate", "--input", str(tmp_path / "data"), "--output", str(tmp_path / "cur"), "-q"], tmp_path)
    assert r.returncode == 0 and "report:" in r.stdout, r.stderr[-3000:]
    assert "stage render left out" in r.stderr and "pip install 'mobjaverse[render]'" in r.stderr
    assert "Stage render was left out" in (tmp_path / "cur" / "report" / "report.md").read_text()
    r = _run(
        [py, "-m", "mobjaverse_pipelines", "run", "--input", str(tmp_path / "data"), "--output", str(tmp_path / "c2")],
        tmp_path,
    )
    assert r.returncode == 0 and "split:" in r.stdout, r.stderr[-3000:]
    r = _run([mj, "publish", str(tmp_path / "cur"), "--out", str(tmp_path / "pub"), "-q"], tmp_path)
    assert r.returncode == 0 and (tmp_path / "pub" / "README.md").is_file(), r.stderr[-3000:]

"""The hostile corpus: every case gives its reason code, under a memory and a time ceiling, and no byte of
the canary planted outside its folder ever reaches a result or a table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from .corpus import CANARY_VALUES, Case, cases, write_canary

REPO = Path(__file__).resolve().parents[2]
MEMORY_MB = 3072  # address space of the reading process: a reader that tries to allocate gigabytes fails
SECONDS = 60.0  # per case, generous for a loaded 2-core machine; the slowest native case takes a few seconds


def run_case(c: Case, root: Path) -> tuple[Case, dict, float]:
    folder = root / c.name
    folder.mkdir(parents=True)
    path = c.make(folder)
    cmd = [sys.executable, "-m", "tests.hostile.run_case", str(path)]
    if not c.blender:
        cmd += ["--memory-mb", str(MEMORY_MB)]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=SECONDS, env={**os.environ, "PYTHONPATH": str(REPO)}
        )
    except subprocess.TimeoutExpired:
        return c, {"reason": "TIMEOUT"}, SECONDS
    wall = time.perf_counter() - t0
    lines = p.stdout.strip().splitlines()
    if p.returncode != 0 or not lines:
        return c, {"reason": f"CRASH rc={p.returncode}", "stderr": p.stderr[-2000:]}, wall
    return c, json.loads(lines[-1]), wall


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory, request):
    root = tmp_path_factory.mktemp("hostile")
    write_canary(root)
    blender = (REPO / ".venv-blender" / "bin" / "python").exists() or os.environ.get("MOBJAVERSE_BLENDER_PYTHON")
    with ThreadPoolExecutor(2) as pool:
        done = list(pool.map(lambda c: run_case(c, root), cases(include_blender=bool(blender))))
    return {c.name: (c, out, wall) for c, out, wall in done}


def test_corpus_is_large_and_covers_every_format():
    all_cases = cases()
    assert len(all_cases) >= 60
    assert {c.fmt for c in all_cases} >= {"gltf", "glb", "bvh", "dae", "usda", "usdc", "npz", "fbx", "blend"}
    assert len({c.name for c in all_cases}) == len(all_cases)


@pytest.mark.parametrize("name", [c.name for c in cases()])
def test_case(outcomes, name):
    if name not in outcomes:
        pytest.skip("the Blender environment is absent")
    c, out, wall = outcomes[name]
    assert out["reason"] in c.reasons, f"{name}: got {out} (expected one of {sorted(c.reasons)}) in {wall:.1f} s"
    if out["reason"] != "ok":
        assert out.get("names_file", True), f"{name}: the error does not name the file: {out}"
    else:
        assert not out["leak"], f"{name}: bytes from outside the case's folder reached the result"
    assert wall < SECONDS


def test_canary_is_what_the_cases_point_at(tmp_path):
    p = write_canary(tmp_path)
    assert p.read_bytes() == CANARY_VALUES.tobytes()

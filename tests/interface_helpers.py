"""Helpers of the interface tests (publish, writers, cli): a small curated folder fixture, the glTF validator, a
subprocess runner. Each of those test folders imports the fixture in its conftest."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

VALIDATOR = REPO / "tools" / "gltf-validator"


@pytest.fixture(scope="session")
def curated_small(tmp_path_factory) -> Path:
    """A curated folder made by the default pipeline from generated clips (three splits, skinned assets)."""
    from mobjaverse.synthetic.defects import make_dataset
    from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline

    root = tmp_path_factory.mktemp("ifaces")
    make_dataset(root / "ingest", num_clips=42, num_joints=12, num_frames=40, seed=1, clips_per_shard=24)
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    p.run(root / "ingest", root / "curated", LocalExecutor(1), progress=False)
    return root / "curated"


def validate_gltf(*paths: Path) -> list[dict]:
    """The Khronos validator's report of each file (skips when node or the npm package is missing)."""
    node = shutil.which("node")
    if node is None or not (VALIDATOR / "node_modules" / "gltf-validator").is_dir():
        pytest.skip("glTF validator not installed (make install-gltf-validator)")
    res = subprocess.run(
        [node, str(VALIDATOR / "validate.mjs"), *map(str, paths)], capture_output=True, text=True, timeout=120
    )
    assert res.stdout, res.stderr
    return json.loads(res.stdout)


def assert_valid_gltf(*paths: Path) -> None:
    for r in validate_gltf(*paths):
        bad = [m for m in r["messages"] if m["severity"] <= 1]  # 0 error, 1 warning
        assert r["errors"] == 0 and r["warnings"] == 0, (r["path"], bad)


def run_python(
    code_or_args: list[str], cwd: Path | None = None, env: dict | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    """Run the project's python with the worktree first on the path."""
    e = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", **(env or {})}
    return subprocess.run(
        [sys.executable, *code_or_args], cwd=cwd or REPO, env=e, capture_output=True, text=True, timeout=timeout
    )

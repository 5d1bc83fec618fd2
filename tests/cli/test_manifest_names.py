"""``mobjaverse fetch`` stores files under their digest; ``mobjaverse ingest --manifest`` names clips after the
source's file (or release folder), as a direct ingest of the same files does, never after the digest."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from mobjaverse import synthetic
from mobjaverse.shards import ShardReader
from mobjaverse.sources.manifest import write_manifest
from mobjaverse.writers.bvh import write_bvh
from tests.conftest import REPO
from tests.readers.npz_fixtures import npz_arrays


def _mobjaverse(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", *args], capture_output=True, text=True, timeout=600, env=env
    )


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_manifest_clips_keep_the_source_names(tmp_path):
    src = tmp_path / "source"
    src.mkdir()
    walk, run = src / "walk_cycle.bvh", src / "run fast.bvh"
    write_bvh(synthetic.make_clip(0, num_joints=6, num_frames=12), walk)
    write_bvh(synthetic.make_clip(1, num_joints=7, num_frames=12), run)
    release = src / "mobjaverse" / "104037" / "raw_data.npz"
    release.parent.mkdir(parents=True)
    np.savez(release, **npz_arrays(1))
    rows = [
        {"path": str(walk), "sha256": _sha(walk), "licence": "CC0", "source": "local", "file_type": "bvh"},
        # a URL: its path is percent-encoded
        {"path": run.as_uri(), "sha256": _sha(run), "licence": "CC0", "source": "local", "file_type": "bvh"},
        {"path": str(release), "sha256": _sha(release), "licence": "CC0", "source": "local", "file_type": "npz"},
    ]
    write_manifest(tmp_path / "candidates.parquet", rows)
    raw = tmp_path / "raw"
    res = _mobjaverse("fetch", str(tmp_path / "candidates.parquet"), "--out", str(raw), "--via", "fsspec", "-q")
    assert res.returncode == 0, res.stderr
    assert sorted(p.stem for p in (raw / "files").glob("*.*")) == sorted(r["sha256"] for r in rows)  # by digest
    out = tmp_path / "data"
    res = _mobjaverse("ingest", "--manifest", str(raw / "manifest.parquet"), "--out", str(out), "-q")
    assert res.returncode == 0, res.stderr
    clips = list(ShardReader(out, columns=["clip_name", "source_path"]))
    names = {r["clip_name"] for r in clips}
    direct = tmp_path / "direct"
    res = _mobjaverse("ingest", str(src), "--out", str(direct), "-q")
    assert res.returncode == 0, res.stderr
    assert names == {r["clip_name"] for r in ShardReader(direct, columns=["clip_name"])}, names
    assert {"walk_cycle", "run fast"} <= names, names
    assert not any(r["sha256"] in n for r in rows for n in names), names
    # the rows still say where the fetched file is: the name is the source's, the path the fetched one
    assert all(r["source_path"].startswith("files/") for r in clips), clips

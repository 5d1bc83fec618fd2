"""Review decisions and the splits, through ``python -m mobjaverse_pipelines run``: in the default order the split
is planned over the reviewed clips, so rejecting the only ``val_seen`` clip leaves a ``val_seen`` split; in a
config that splits first, emptying a split is said in the log, the report and the decision rows."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from mobjaverse import quat, synthetic
from mobjaverse.data import Motion
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse.writers.gltf import write_gltf
from mobjaverse_pipelines.review.db import ReviewDB
from mobjaverse_pipelines.review.queue import build_queue, resolve_source

ROOT = Path(__file__).resolve().parents[3]
# the default pipeline, less the stages that render (slow here, and not what this is about)
FAST = {"skip": ["vlm_filter", "bind_textures", "render"], "options": {"stats": {"plots": False}}}


@pytest.fixture
def dataset(tmp_path) -> Path:
    """``mobjaverse ingest`` of 12 GLBs: five rigs with 3, 3, 3, 2 and 1 clips (each clip its own motion), so the
    default split has one clip of each validation kind."""
    src = tmp_path / "glb"
    src.mkdir()
    for rig, clips in enumerate((3, 3, 3, 2, 1)):
        base = synthetic.make_clip(rig, num_joints=8 + rig, num_frames=30, seed=4)
        for k in range(clips):
            rot = np.array(base.motion.rotations)
            bend = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.linspace(0.0, 0.6 * k, len(rot)))
            rot[:, 1:] = quat.mul(bend[:, None].astype(rot.dtype), rot[:, 1:])  # another motion on the same rig
            clip = base.replace(motion=Motion(base.motion.fps, rot, base.motion.offsets))
            write_gltf(clip, src / f"rig{rig}_take{k}.glb", synthetic.make_asset(clip))
    out = tmp_path / "ingest"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", "ingest", str(src), "--out", str(out), "-q"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    return out


def _run(dataset: Path, curated: Path, config: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "mobjaverse_pipelines", "run", "--input", str(dataset), "--output", str(curated)]
    res = subprocess.run(
        [*cmd, "--config", str(config), "--workers", "1", "-q"], capture_output=True, text=True, env=env, timeout=600
    )
    assert res.returncode == 0, res.stderr
    return res


def _splits(curated: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for r in ShardReader(curated, "clips", columns=["clip_id", "split"]):
        out.setdefault(r["split"], []).append(r["clip_id"])
    return out


def _reject(curated: Path, clip_id: str) -> None:
    source = resolve_source(curated)
    db = ReviewDB(source.review_dir / "review.sqlite")
    db.sync_clips(build_queue(source))
    db.decide("alice", db.clip_num(clip_id), "reject", "tearing", "left knee")


def _report(curated: Path) -> dict:
    return json.loads((curated / "report" / "report.json").read_text())


def test_rejecting_the_only_val_seen_clip_keeps_the_split(dataset, tmp_path):
    config = tmp_path / "fast.yaml"
    config.write_text(yaml.safe_dump(FAST))
    curated = tmp_path / "curated"
    _run(dataset, curated, config)
    before = _splits(curated)
    assert len(before["val_seen"]) == 1, before  # 12 clips: one clip of each validation kind
    (only,) = before["val_seen"]
    _reject(curated, only)
    res = _run(dataset, curated, config)  # `make curate` again: the decisions apply
    after = _splits(curated)
    assert only not in {c for ids in after.values() for c in ids}
    assert len(after.get("val_seen", [])) == 1 and len(after.get("val_unseen", [])) >= 1, after
    report = _report(curated)
    assert set(report["splits"]) == {"train", "val_seen", "val_unseen"}, report["splits"]
    assert report["warnings"] == [] and "is now empty" not in res.stderr


def test_a_review_after_the_split_that_empties_it_says_so(dataset, tmp_path):
    config = tmp_path / "split_first.yaml"
    stages = ["validate_tree", "split", "manual_review", {"stage": "stats", "plots": False}]
    config.write_text(yaml.safe_dump({"stages": stages}))
    curated = tmp_path / "curated"
    _run(dataset, curated, config)
    (only,) = _splits(curated)["val_seen"]
    _reject(curated, only)
    res = _run(dataset, curated, config)
    assert "val_seen" not in _splits(curated)
    assert "split val_seen, which is now empty" in res.stderr, res.stderr
    warnings = _report(curated)["warnings"]
    assert [w["stage"] for w in warnings] == ["manual_review"] and "val_seen" in warnings[0]["message"], warnings
    md = (curated / "report" / "report.md").read_text()
    assert "## Warnings" in md and "split val_seen, which is now empty" in md
    rows = [r for f in shard_files(curated, "decisions") for r in pq.read_table(f).to_pylist()]
    (row,) = [r for r in rows if r["stage"] == "manual_review" and r["item_id"] == only]
    assert row["message"].endswith("split val_seen is left without clips"), row

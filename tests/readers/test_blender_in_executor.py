"""Blender workers live inside the executor's workers: one Blender process per executor worker, started once
and reused by every later task of that worker, never one per file."""

from __future__ import annotations

import shutil

from mobjaverse.ingest import IngestOptions, ingest
from mobjaverse.shards import ShardReader
from tests.conftest import asset

from .blender_helpers import needs_blender

pytestmark = needs_blender


def test_one_blender_per_executor_worker(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    names = [
        "fbx/blender_279_sausage_7400_binary.fbx",
        "fbx/blender_293_half_skinned_7400_binary.fbx",
        "fbx/maya_game_sausage_7500_binary_wiggle.fbx",
    ]  # three different files (copies would be deduped)
    for i, name in enumerate(names):
        shutil.copy(asset(name), src / f"f{i}.fbx")
    opts = IngestOptions(engine="blender")  # FBX is read natively by default
    s = ingest(
        [src], tmp_path / "out", options=opts, workers=1, task_size=1, progress=False
    )  # 3 tasks, one executor worker
    assert s.clips >= 3 and not s.failures, s.table()
    starts = sorted((tmp_path / "out" / "logs" / "blender").glob("worker*.log"))
    assert len(starts) == 1, [p.name for p in starts]  # started once, for all three tasks
    assert {r["source_path"] for r in ShardReader(tmp_path / "out", "assets")} == {"f0.fbx", "f1.fbx", "f2.fbx"}

"""Ingest under a kill storm of its main process ends byte-identical to an uninterrupted run, with no orphans."""

from __future__ import annotations

from pathlib import Path

from mobjaverse import synthetic
from mobjaverse.ingest import ingest
from mobjaverse.writers.gltf import write_gltf
from mobjaverse_schemas import layout
from tests.kill_storm import data_files, finish, hidden_files, storm


def _glbs(root: Path, n: int) -> None:
    root.mkdir()
    for i in range(n):
        # long enough clips that a task takes a good part of a second: a fast reader on an idle machine would
        # finish the whole run before a kill could land mid-work
        clip = synthetic.make_clip(i, num_joints=32, num_frames=3000)
        write_gltf(clip, root / f"a{i:03d}.glb", synthetic.make_asset(clip))
    (root / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00 truncated")


def test_ingest_kill_storm(tmp_path):
    src = tmp_path / "in"
    _glbs(src, 30)
    ref = tmp_path / "ref"
    ingest([src], ref, workers=0, task_size=1, progress=False)
    out = tmp_path / "out"
    args = ["-m", "mobjaverse.cli", "ingest", str(src), "--out", str(out), "--workers", "2", "--task-size", "1", "-q"]
    total = len(list(layout.done_dir(layout.ingest_stage_dir(ref)).glob("*.json")))
    log = storm(
        args,
        kills=20,
        total=total,
        jitter=0.2,
        progress=lambda: len(list(layout.done_dir(layout.ingest_stage_dir(out)).glob("*.json"))),
    )
    assert log.kills >= 18 and log.mid_work >= 15, log
    assert not log.orphans, f"pool workers outlived their killed parent: {log.orphans}"
    finish(args)
    assert data_files(out) == data_files(ref)
    assert not hidden_files(out)

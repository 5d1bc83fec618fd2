"""Curation under a kill storm of its main process (issue: pool workers outlived it and corrupted shards):
the output ends byte-identical to an uninterrupted run, and no pool worker outlives its killed parent."""

from __future__ import annotations

import yaml

from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
from tests.kill_storm import data_files, finish, hidden_files, storm


def _markers(run) -> int:
    return sum(1 for p in run.glob("[0-9][0-9]_*/_done/task-*.json")) if run.is_dir() else 0


def test_curation_kill_storm(tmp_path):
    src = tmp_path / "ingest"
    # row groups of 4 clips: 12 tasks per segment (the per-clip stages run fused, one marker per task for all)
    make_dataset(src, num_clips=48, num_joints=10, num_frames=32, seed=3, clips_per_shard=24, row_group_rows=4)
    cfg = yaml.safe_load(DEFAULT_CONFIG.read_text())
    cfg["rows_per_task"] = 4
    cfg["options"]["stats"] = {"plots": False}
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    ref = tmp_path / "ref"
    Pipeline.from_yaml(cfg_path).run(src, ref, LocalExecutor(1), progress=False)
    out = tmp_path / "out"
    args = [
        "-m",
        "mobjaverse_pipelines",
        "run",
        "--config",
        str(cfg_path),
        "--input",
        str(src),
        "--output",
        str(out),
        "--workers",
        "2",
        "--no-progress",
    ]
    log = storm(args, kills=20, total=_markers(ref), progress=lambda: _markers(out))
    assert log.kills >= 18 and log.mid_work >= 15, log
    assert not log.orphans, f"pool workers outlived their killed parent: {log.orphans}"
    finish(args)
    assert data_files(out, timed=False) == data_files(ref, timed=False)
    assert not hidden_files(out)
    assert (out / "report" / "report.md").exists()

"""A real run killed with SIGKILL mid-stage resumes to exactly the output of an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
from mobjaverse_pipelines.tasks import STAGE_FILE, read_json

from .test_framework import _tables

REPO = Path(__file__).resolve().parents[2]


def _start(cfg: Path, src: Path, out: Path, workers: int) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "mobjaverse_pipelines",
        "run",
        "--config",
        str(cfg),
        "--input",
        str(src),
        "--output",
        str(out),
        "--workers",
        str(workers),
        "--no-progress",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        cmd, cwd=REPO, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )


def _kill_when(proc: subprocess.Popen, stage_dir: Path, markers: int, timeout: float = 120) -> None:
    """SIGKILL the run's process group once ``stage_dir`` has ``markers`` finished tasks."""
    t0 = time.monotonic()
    done = stage_dir / "_done"
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}")
        if done.is_dir() and sum(1 for p in done.iterdir() if p.suffix == ".json") >= markers:
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool workers
            proc.wait()
            return
        time.sleep(0.002)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    raise AssertionError("run did not reach the stage in time")


def test_sigkill_mid_stage_then_resume(tmp_path):
    src = tmp_path / "ingest"
    kinds = make_dataset(src, num_clips=112, num_joints=12, num_frames=40, seed=7, clips_per_shard=60)
    cfg = yaml.safe_load(DEFAULT_CONFIG.read_text())
    cfg["rows_per_task"] = 4
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    pipeline = Pipeline.from_yaml(cfg_path)
    names = [d.name for d in pipeline.stage_dirs(tmp_path).values()]

    ref = tmp_path / "reference"
    pipeline.run(src, ref, LocalExecutor(1), progress=False)

    out = tmp_path / "killed"
    dirs = pipeline.stage_dirs(out)
    fused = [pipeline.names[i] for i in pipeline.segments()[0]]  # the per-clip stages, run as one task each
    assert "merge_static_frames" in fused and "dedupe" not in fused
    seg = dirs[fused[-1]]  # their tasks' markers and clips are the segment's last stage's
    _kill_when(_start(cfg_path, src, out, workers=1), seg, markers=3)
    assert not (seg / STAGE_FILE).exists(), "killed after the stage finished: the test did not test a mid-stage kill"
    assert not any((dirs[k] / STAGE_FILE).exists() for k in fused)  # a fused stage completes with its segment
    before = {p.name: p.stat().st_mtime_ns for p in (seg / "_done").iterdir()}
    assert len(before) >= 3

    # manual_review and split, both plans made first (categories, check_scale and dedupe run alone before)
    second = next(
        [pipeline.names[i] for i in s] for s in pipeline.segments() if pipeline.names[s[0]] == "manual_review"
    )
    assert second == ["manual_review", "split"]
    tail = dirs[second[-1]]
    _kill_when(_start(cfg_path, src, out, workers=2), tail, markers=2)  # this time with a process pool
    assert not (tail / STAGE_FILE).exists() and all((dirs[k] / STAGE_FILE).exists() for k in fused)
    after = {p.name: p.stat().st_mtime_ns for p in (seg / "_done").iterdir()}
    assert {k: after[k] for k in before} == before  # completed tasks were skipped, not redone

    proc = _start(cfg_path, src, out, workers=1)
    assert proc.wait(timeout=300) == 0, proc.stderr.read().decode()[-3000:]
    assert _tables(out, names) == _tables(ref, names)  # identical bytes, stage by stage
    ids = ShardReader(out, "clips").read_column("clip_id").to_pylist()
    assert len(ids) == len(set(ids)) and set(ids) <= set(kinds)
    assert ids == ShardReader(ref, "clips").read_column("clip_id").to_pylist()
    assert not [p for p in out.rglob("*") if p.name.startswith(".") and p.is_file()]
    assert (out / "report" / "report.md").exists()


@pytest.mark.parametrize("stage", ["validate_tree", "dedupe"])
def test_stage_make_target_style_runs(tmp_path, ingest, stage):
    """``--only`` runs one stage of the CLI (what each make target does) once its predecessors are done."""
    out = tmp_path / "o"
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    if stage == "dedupe":
        for name in p.names[: p.names.index("dedupe")]:
            p.run(ingest[0], out, LocalExecutor(1), only=name, progress=False)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mobjaverse_pipelines",
            "run",
            "--input",
            str(ingest[0]),
            "--output",
            str(out),
            "--only",
            stage,
            "--workers",
            "1",
            "--no-progress",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"{stage}:" in r.stdout
    assert (p.stage_dirs(out)[stage] / STAGE_FILE).exists()


def test_first_table_unsynced_and_checked_after_a_machine_crash(
    tmp_path, ingest, small_pipeline, curated, monkeypatch
):
    """The first segment's clip table is made from the ingest folder (which is kept) and replaced by the next
    stage's, so it is written without fsync; its markers record the boot. A later run of the same boot trusts
    it as it is (a killed process leaves its writes in the page cache); after a reboot it is checked, and a
    task whose file the crash damaged is redone, alone, to the same output as an uninterrupted run."""
    from mobjaverse.tasks import atomic, markers

    synced: list[str] = []
    real = atomic.fsync_file
    monkeypatch.setattr(atomic, "fsync_file", lambda p: (synced.append(Path(p).name), real(p))[1])
    out = tmp_path / "o"
    first = [small_pipeline.names[i] for i in small_pipeline.segments()[0]]
    small_pipeline.run(ingest[0], out, LocalExecutor(1), only=first[0], progress=False)
    seg = small_pipeline.stage_dirs(out)[first[-1]]
    shards = sorted((seg / "clips").glob("*.parquet"))
    assert len(shards) >= 3 and not any(n.startswith(f".{f.name}") for f in shards for n in synced)
    assert any("-task-" in n for n in synced)  # the decisions are durable (their names start with the stage)
    marks = sorted((seg / "_done").glob("*.json"))
    here = atomic.boot_id()
    assert all(read_json(m)["unsynced"] == {"tables": ["clips"], "boot": here} for m in marks)

    victim = shards[1]  # damage one shard, as a crash before writeback would
    data = bytearray(victim.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
    victim.write_bytes(bytes(data))
    assert markers.unsynced_damage(seg / "_done", out) == []  # same boot: trusted without reading a byte
    monkeypatch.setattr(markers, "boot_id", lambda: "another boot")
    damaged = markers.unsynced_damage(seg / "_done", out)
    assert [m.name for m in damaged] == [f"{victim.name.rsplit('-', 1)[0]}.json"]
    before = {m.name: m.stat().st_mtime_ns for m in marks}

    small_pipeline.run(ingest[0], out, LocalExecutor(1), progress=False)  # after the "reboot"
    after = {n: (seg / "_done" / n).stat().st_mtime_ns for n in before if (seg / "_done" / n).exists()}
    assert [n for n in before if after.get(n) != before[n]] == [damaged[0].name]  # that task alone was redone
    names = [d.name for d in small_pipeline.stage_dirs(out).values()]
    assert _tables(out, names) == _tables(curated, names)
    assert not (seg / "clips").exists()  # replaced by the next (durable) stage's table, then removed

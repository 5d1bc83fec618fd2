"""Batch ingest: one bad file never stops a run, failures are recorded with reasons, reruns resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mobjaverse import readers
from mobjaverse.cli import main
from mobjaverse.ingest import IngestOptions, collect_files, ingest, summarise
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse_schemas import layout


@pytest.fixture
def fake_ext(monkeypatch):
    monkeypatch.setitem(readers.READERS, ".mjv", ("native", "tests.mobjaverse.fake_reader:read_fake"))
    return ".mjv"


def _corpus(root: Path, n_good: int = 5) -> list[Path]:
    root.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(n_good):
        p = root / f"good{i:02d}.mjv"
        p.write_text(json.dumps({"index": i, "joints": 4 + i}))
        files.append(p)
    (root / "sub").mkdir(exist_ok=True)
    (root / "sub" / "bad.mjv").write_text(json.dumps({"fail": "cyclic_hierarchy"}))
    (root / "sub" / "bug.mjv").write_text(json.dumps({"crash": True}))
    (root / "empty.mjv").write_text("")
    (root / ".hidden.mjv").write_text(json.dumps({"index": 99}))
    (root / "notes.txt").write_text("not an asset")
    return files


def _rows(out: Path, table: str, key: str) -> list:
    if not shard_files(out, table):
        return []
    return sorted(ShardReader(out, table).read_column(key).to_pylist())


def test_collect_skips_hidden_and_unknown(tmp_path, fake_ext):
    _corpus(tmp_path / "in")
    names = [p.name for p in collect_files([tmp_path / "in"])]
    assert "notes.txt" not in names and ".hidden.mjv" not in names
    assert {"bad.mjv", "bug.mjv", "empty.mjv"} <= set(names)
    with pytest.raises(FileNotFoundError):
        collect_files([tmp_path / "missing"])


@pytest.mark.parametrize("workers", [1, 2])
def test_bad_files_become_failure_rows(tmp_path, fake_ext, workers):
    _corpus(tmp_path / "in")
    s = ingest([tmp_path / "in"], tmp_path / "out", workers=workers, task_size=3, progress=False)
    assert s.clips == 5 and s.assets == 5
    assert s.failures == {"cyclic_hierarchy": 1, "reader_error": 1, "empty_file": 1}
    fails = {Path(r["source_path"]).name: r for r in ShardReader(tmp_path / "out", "failures")}
    assert "RuntimeError: reader bug" in fails["bug.mjv"]["message"]
    assert fails["empty.mjv"]["source_format"] == "mjv"
    clip = ShardReader(tmp_path / "out").clip(0)
    assert clip.meta["warnings"] == ["fixture warning"]
    assert not list((tmp_path / "out").rglob(".*.tmp"))


def test_rerun_resumes_without_duplicates(tmp_path, fake_ext):
    _corpus(tmp_path / "in", n_good=7)
    out = tmp_path / "out"
    first = ingest([tmp_path / "in"], out, task_size=2, progress=False)
    ids = _rows(out, "clips", "clip_id")
    # Simulate a run killed inside task 1: its marker never written, a partial temp shard left behind.
    layout.marker_path(layout.ingest_stage_dir(out), "task-00001").unlink()
    for f in shard_files(out, "clips"):
        if f.name.startswith("task-00001-"):
            f.unlink()
    (out / "clips" / ".task-00001-00000.parquet.tmp").write_bytes(b"partial")
    again = ingest([tmp_path / "in"], out, task_size=2, progress=False)
    assert again.tasks_skipped == len(list(layout.done_dir(layout.ingest_stage_dir(out)).glob("*.json"))) - 1
    assert _rows(out, "clips", "clip_id") == ids
    assert again.clips == first.clips and again.failures == first.failures
    assert not (out / "clips" / ".task-00001-00000.parquet.tmp").exists()


def test_other_inputs_into_same_folder_refused(tmp_path, fake_ext):
    _corpus(tmp_path / "in")
    ingest([tmp_path / "in"], tmp_path / "out", progress=False)
    with pytest.raises(ValueError, match="other inputs"):
        ingest([tmp_path / "in" / "sub"], tmp_path / "out", progress=False)


def test_reader_process_dying_costs_one_file(tmp_path, fake_ext):
    """A reader that kills its process (think segfault) is isolated: one worker_crashed row, the rest ingests."""
    d = tmp_path / "in"
    d.mkdir()
    for i in range(5):
        (d / f"g{i}.mjv").write_text(json.dumps({"index": i}))
    (d / "h.mjv").write_text(json.dumps({"exit": True}))
    s = ingest([d], tmp_path / "out", workers=2, task_size=2, progress=False)
    assert s.clips == 5
    assert s.failures == {"worker_crashed": 1}
    [row] = list(ShardReader(tmp_path / "out", "failures"))
    assert Path(row["source_path"]).name == "h.mjv"


def test_cli_prints_summary(tmp_path, fake_ext, capsys):
    _corpus(tmp_path / "in", n_good=3)
    assert main(["ingest", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "-q"]) == 0
    out = capsys.readouterr().out
    assert "clips" in out and "cyclic_hierarchy" in out
    assert summarise(tmp_path / "out").clips == 3
    assert main(["ingest", str(tmp_path / "nope"), "--out", str(tmp_path / "o2"), "-q"]) == 2


def test_options_are_passed(tmp_path, fake_ext):
    _corpus(tmp_path / "in", n_good=1)
    ingest([tmp_path / "in"], tmp_path / "out", options=IngestOptions(fps=24, licence="CC0-1.0"), progress=False)
    r = ShardReader(tmp_path / "out")
    assert r.row(0)["fps"] == 24 and r.row(0)["licence"] == "CC0-1.0"


@pytest.mark.parametrize("workers", [1, 2])
def test_reader_stuck_on_a_file_costs_that_file_only(tmp_path, fake_ext, workers):
    good = _corpus(tmp_path / "in", n_good=2)
    (tmp_path / "in" / "stuck.mjv").write_text(json.dumps({"hang": True}))
    out = tmp_path / "out"
    summary = ingest(
        [tmp_path / "in"], out, workers=workers, progress=False, options=IngestOptions(native_timeout_s=1.0)
    )
    assert summary.clips == len(good)
    timeouts = [r["source_path"] for r in ShardReader(out, "failures") if r["reason"] == "timeout"]
    assert timeouts == ["stuck.mjv"]


def test_reader_asking_for_too_much_memory_costs_that_file_only(tmp_path, fake_ext):
    good = _corpus(tmp_path / "in", n_good=2)
    (tmp_path / "in" / "hog.mjv").write_text(json.dumps({"hog": 64 << 10}))  # 64 GiB
    out = tmp_path / "out"
    summary = ingest([tmp_path / "in"], out, workers=1, progress=False, options=IngestOptions(native_memory_mb=1024))
    assert summary.clips == len(good)
    oom = [r["source_path"] for r in ShardReader(out, "failures") if r["reason"] == "out_of_memory"]
    assert oom == ["hog.mjv"]

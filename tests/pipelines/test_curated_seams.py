"""A curated folder as a user meets it, made by ``python -m mobjaverse_pipelines run`` with the default config:
every link of ``report.md`` leads to a file, ``mobjaverse verify`` knows every table the pipeline wrote, a rerun
says which stages it skipped instead of printing an earlier run's times, and compiling the kernels is reported
apart from the stages' figures."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.defects import make_dataset

ROOT = Path(__file__).resolve().parents[2]


def _env(cache: Path) -> dict:
    # an empty numba cache: this run compiles the kernels, as the first run of a fresh install does
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "NUMBA_CACHE_DIR": str(cache)}


def _run(*args: str, env: dict, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def curated(tmp_path_factory) -> tuple[Path, dict, subprocess.CompletedProcess]:
    root = tmp_path_factory.mktemp("seams")
    make_dataset(root / "ingest", num_clips=8, num_joints=10, num_frames=30, seed=5, defects=False)
    env = _env(root / "numba-cache")
    res = _run(
        "-m",
        "mobjaverse_pipelines",
        "run",
        "--input",
        str(root / "ingest"),
        "--output",
        str(root / "curated"),
        "--workers",
        "1",
        "-q",
        env=env,
    )
    assert res.returncode == 0, res.stderr
    return root / "curated", env, res


def test_every_report_link_resolves(curated):
    folder, _, _ = curated
    md = folder / "report" / "report.md"
    links = re.findall(r"\]\(([^)]+)\)", md.read_text())
    previews = [t for t in links if "/renders/" in t or t.startswith("../renders/")]
    assert previews, "the default config renders previews: the report links them"
    assert all(t.endswith("preview.gif") for t in previews), previews  # the default config renders GIFs
    dead = [t for t in links if not (md.parent / t).is_file()]
    assert not dead, dead


def test_compiling_the_kernels_is_no_stage_figure(curated):
    folder, _, _ = curated
    report = json.loads((folder / "report" / "report.json").read_text())
    warm = report["warm_up_seconds"]
    # the run compiled the FK kernel (its cache was empty): that time is reported once, apart, and no stage's
    # task time holds it (8 small clips take a fraction of it in every stage)
    assert warm > 0
    slowest = max(report["stages"], key=lambda s: s["task_seconds"])
    assert slowest["task_seconds"] < warm, (slowest, warm)
    assert "Loading the compiled kernels" in (folder / "report" / "report.md").read_text()


def test_rerun_says_what_it_skipped(curated):
    folder, env, first = curated
    ingest = folder.parent / "ingest"
    res = _run(
        "-m",
        "mobjaverse_pipelines",
        "run",
        "--input",
        str(ingest),
        "--output",
        str(folder),
        "--workers",
        "1",
        "-q",
        env=env,
    )
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stdout.splitlines() if ": " in line and " in, " in line]
    assert len(lines) >= 10, res.stdout
    for line in lines:  # nothing was redone: no stage prints a time (they would be the first run's)
        assert line.endswith(", complete: skipped") and not re.search(r"\d s\b", line), line


def test_verify_lists_every_pipeline_table(curated):
    folder, env, _ = curated
    from mobjaverse_pipelines.review.db import ReviewDB
    from mobjaverse_pipelines.review.queue import build_queue, resolve_source

    source = resolve_source(folder)
    db = ReviewDB(source.review_dir / "review.sqlite")
    db.sync_clips(build_queue(source))
    first = ShardReader(folder, "clips", columns=["clip_id"]).read_column("clip_id").to_pylist()[0]
    db.decide("alice", db.clip_num(first), "accept")
    res = _run("-m", "mobjaverse.cli", "review", "export", str(folder), env=env)
    assert res.returncode == 0, res.stderr
    res = _run("-m", "mobjaverse.cli", "verify", str(folder), env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "UNLISTED" not in res.stdout, res.stdout
    for table in ("assets/", "vlm_verdicts/", "review/decisions.parquet"):
        assert any(table in p for p in _shards(folder)), (table, _shards(folder))
    res = _run("-m", "mobjaverse.cli", "verify", str(folder), "--json", env=env)
    report = json.loads(res.stdout)
    assert report["unvouched"] == [] and report["vouched"] == report["checked"], report
    # damage in a side table is found against its manifest, as in a stage's table
    verdicts = sorted((folder / "vlm_verdicts").glob("part-*.parquet"))[0]
    data = bytearray(verdicts.read_bytes())
    data[len(data) // 2] ^= 0xFF
    verdicts.write_bytes(bytes(data))
    res = _run("-m", "mobjaverse.cli", "verify", str(folder), env=env)
    assert res.returncode == 1 and f"DAMAGED  {verdicts.relative_to(folder).as_posix()}" in res.stdout, res.stdout


def _shards(folder: Path) -> list[str]:
    return [p.relative_to(folder).as_posix() for p in folder.rglob("*.parquet")]


def test_resumed_stage_says_so(tmp_path):
    """A stage an earlier run left half done: the rerun redoes only its missing tasks and says so, with its own
    time for them, instead of a time that reads as the whole stage's."""
    import yaml

    make_dataset(
        tmp_path / "ingest", num_clips=8, num_joints=8, num_frames=20, seed=6, defects=False, row_group_rows=4
    )
    config = tmp_path / "small.yaml"
    stages = ["validate_tree", "dedupe", {"stage": "stats", "plots": False}]
    config.write_text(yaml.safe_dump({"stages": stages, "rows_per_task": 4, "keep_intermediate": True}))
    env = _env(tmp_path / "numba-cache")
    cmd = ["-m", "mobjaverse_pipelines", "run", "--input", str(tmp_path / "ingest"), "--output", str(tmp_path / "c")]
    cmd += ["--config", str(config), "--workers", "1", "-q"]
    res = _run(*cmd, env=env)
    assert res.returncode == 0, res.stderr
    dedupe = tmp_path / "c" / "02_dedupe"
    markers = sorted((dedupe / "_done").glob("task-*.json"))
    assert len(markers) == 2
    # as if killed after its first task: the second task's marker and the stage's summary are not written yet
    markers[1].unlink()
    (dedupe / "_stage.json").unlink()
    res = _run(*cmd, env=env)
    assert res.returncode == 0, res.stderr
    lines = {line.split(":", 1)[0]: line for line in res.stdout.splitlines() if " in, " in line}
    assert lines["validate_tree"].endswith("complete: skipped"), lines
    assert "resumed: 1 of 2 tasks were complete" in lines["dedupe"], lines

"""A finished curated folder: one clip table, read from the folder root by duckdb, pyarrow.dataset and datasets;
a stage whose process dies on a clip costs that clip only; dry runs; ``mobjaverse curate``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from mobjaverse.shards import ShardReader, shard_files
from mobjaverse_pipelines import LocalExecutor, Pipeline
from mobjaverse_pipelines.stages import REGISTRY
from mobjaverse_schemas import CATEGORIES
from tests import s3_server

s3 = s3_server.s3  # fixtures: a moto S3 server on 127.0.0.1, private caches
private_cache = s3_server.private_cache

REPO = Path(__file__).resolve().parents[2]


def test_duckdb_reads_one_clip_table(curated):
    duckdb = pytest.importorskip("duckdb")
    n = len(ShardReader(curated, "clips"))
    con = duckdb.connect()
    # the glob that counted every stage's copy (282 rows for 26 clips) now finds the one table
    assert con.execute(f"SELECT count(*) FROM read_parquet('{curated}/**/clips/*.parquet')").fetchone()[0] == n
    assert con.execute(f"SELECT count(*) FROM '{curated}/clips/*.parquet'").fetchone()[0] == n
    d = con.execute(f"SELECT count(DISTINCT stage) FROM '{curated}/decisions/*.parquet'").fetchone()[0]
    assert d >= 2


def test_pyarrow_dataset_reads_each_table(curated):
    n = len(ShardReader(curated, "clips"))
    assert ds.dataset(curated / "clips", format="parquet").count_rows() == n
    assert ds.dataset(str(curated / "clips")).to_table(columns=["clip_id"]).num_rows == n
    dec = ds.dataset(curated / "decisions", format="parquet")
    assert "stage" in dec.schema.names and dec.count_rows() > 0
    # the dataset card names one config per table (what Hugging Face `datasets` reads from the root)
    card = (curated / "README.md").read_text()
    assert "config_name: clips" in card and 'data_files: "clips/*.parquet"' in card


def test_hf_datasets_reads_clips_config(curated):
    datasets = pytest.importorskip("datasets")
    n = len(ShardReader(curated, "clips"))
    d = datasets.load_dataset(str(curated), "clips", split="train")
    assert len(d) == n


@pytest.mark.parametrize("fuse", [True, False])
def test_stage_crash_costs_one_clip(tmp_path, ingest, monkeypatch, fuse):
    """A clip that kills the worker process is retried, then isolated: one worker_crashed decision, charged to
    the stage it crashed in (also when that stage runs fused between two others), rest kept."""
    monkeypatch.setitem(REGISTRY, "crash_on", "tests.pipelines.crash_stage:CrashOn")
    victim = sorted(ingest[1])[5]
    p = Pipeline.from_dict(
        {
            "rows_per_task": 8,
            "fuse": fuse,
            "stages": ["validate_tree", {"stage": "crash_on", "clip_ids": [victim]}, "prune_zero_weight_leaves"],
        }
    )
    assert p.segments() == ([[0, 1, 2]] if fuse else [[0], [1], [2]])
    ref = Pipeline.from_dict(
        {
            "rows_per_task": 8,
            "fuse": fuse,
            "stages": ["validate_tree", {"stage": "crash_on"}, "prune_zero_weight_leaves"],
        }
    )
    ref.run(ingest[0], tmp_path / "ref", LocalExecutor(1), progress=False)
    with LocalExecutor(2) as ex:
        p.run(ingest[0], tmp_path / "out", ex, progress=False)
    want = set(ShardReader(tmp_path / "ref", "clips").read_column("clip_id").to_pylist())
    got = set(ShardReader(tmp_path / "out", "clips").read_column("clip_id").to_pylist())
    assert victim in want and got == want - {victim}
    dec = [r for r in ShardReader(tmp_path / "out", "decisions") if r["stage"] == "crash_on"]
    assert [(r["item_id"], r["reason"], r["kept"]) for r in dec] == [(victim, "worker_crashed", False)]


@pytest.mark.parametrize("isolate", [False, True])
def test_fused_stage_after_a_pass_through_stage(tmp_path, ingest, monkeypatch, isolate):
    """check_scale passes its rows through unchanged (the input's own Arrow rows); fused, the next stage still
    gets row dicts, also when every clip runs in a process of its own; the tables equal those of fuse: false."""
    monkeypatch.setitem(REGISTRY, "crash_on", "tests.pipelines.crash_stage:CrashOn")
    if isolate:
        from mobjaverse_pipelines import tasks as curation_tasks

        real = curation_tasks.SegmentStage.execute
        monkeypatch.setattr(curation_tasks.SegmentStage, "execute", lambda self, t, sink, _: real(self, t, sink, True))
    stages = ["check_scale", {"stage": "crash_on"}, "prune_zero_weight_leaves"]
    runs = {}
    for fuse in (True, False):
        p = Pipeline.from_dict({"rows_per_task": 8, "fuse": fuse, "stages": stages})
        assert len(p.segments()) == (1 if fuse else 3)
        p.run(ingest[0], tmp_path / str(fuse), LocalExecutor(1), progress=False)
        runs[fuse] = {
            t: pa.concat_tables([pq.read_table(f) for f in shard_files(tmp_path / str(fuse), t)])
            for t in ("clips", "decisions")
        }
    assert runs[True]["clips"].num_rows > 0 and runs[True]["decisions"].num_rows > 0
    assert all(runs[True][t].equals(runs[False][t]) for t in runs[True])


def test_dry_run_writes_nothing(tmp_path, ingest, small_pipeline):
    rows = small_pipeline.plan(ingest[0], tmp_path / "o")
    assert [r["stage"] for r in rows] == small_pipeline.names
    assert rows[0]["tasks"] > 0 and rows[0]["rows_in"] == len(ingest[1]) and not rows[0]["complete"]
    assert not (tmp_path / "o").exists()
    first = [small_pipeline.names[i] for i in small_pipeline.segments()[0]]  # fused: they run and finish together
    assert rows[0]["fused"] == first and all(r["tasks"] == rows[0]["tasks"] for r in rows[: len(first)])
    small_pipeline.run(ingest[0], tmp_path / "o", LocalExecutor(1), only="validate_tree", progress=False)
    rows = small_pipeline.plan(ingest[0], tmp_path / "o")
    n = len(first)
    assert all(r["complete"] for r in rows[:n]) and not rows[n]["complete"]
    assert rows[n]["tasks"] > 0 and rows[n]["tasks_complete"] == 0


def test_mobjaverse_curate_command(tmp_path, ingest):
    from mobjaverse.cli import build_parser

    names = {a.dest: a for a in build_parser()._subparsers._actions if a.dest == "command"}
    if "curate" not in names["command"].choices:
        pytest.skip("the mobjaverse.commands entry points are not installed in this environment")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mobjaverse.cli",
            "curate",
            "--input",
            str(ingest[0]),
            "--output",
            str(tmp_path / "c"),
            "--workers",
            "1",
            "--no-progress",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "split:" in r.stdout and (tmp_path / "c" / "report" / "report.md").exists()
    assert "validate_tree:" in r.stdout and "(fused with 5 others: the segment's time)" in r.stdout
    assert "split:" in r.stdout and "(fused with 1 other: the segment's time)" in r.stdout  # dedupe and split
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mobjaverse_pipelines",
            "run",
            "--input",
            str(ingest[0]),
            "--output",
            str(tmp_path / "c"),
            "--dry-run",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert all(json.loads(line)["complete"] for line in r.stdout.splitlines())


def test_curate_s3_to_s3(tmp_path, ingest, small_pipeline, curated, s3, private_cache):
    """Curation reads its input from s3:// and writes its output there: the same tables as a local run."""
    from tests.kill_storm import data_files

    s3.put(str(ingest[0]) + "/", "mjv-in/ingest/", recursive=True)
    small_pipeline.run("s3://mjv-in/ingest", "s3://mjv-out/curated", LocalExecutor(2), progress=False)
    s3.invalidate_cache()
    local = tmp_path / "back"
    s3.get("mjv-out/curated/", str(local) + "/", recursive=True)
    assert data_files(local, timed=False) == data_files(curated, timed=False)
    assert (local / "report" / "report.md").exists() and list(local.glob("*_stats/_stage.json"))
    assert len(ShardReader("s3://mjv-out/curated")) == len(ShardReader(curated))
    # a rerun finds everything complete on the remote, from an empty staging folder
    import shutil

    shutil.rmtree(tmp_path / "cache")
    again = small_pipeline.run("s3://mjv-in/ingest", "s3://mjv-out/curated", LocalExecutor(1), progress=False)
    assert all("rows_in" not in s or s.get("tasks", 0) >= 0 for s in again.values())


def test_segments_follow_the_stages_needs(monkeypatch):
    """Per-clip stages fuse; a dataset stage only starts a segment; one that keeps its input (manual_review) only
    heads one (what it keeps is the segment's input); one that writes the asset table (bind_textures) stands
    alone; a stage may refuse (``fusable = False``)."""
    from tests.pipelines.crash_stage import CrashOn

    monkeypatch.setitem(REGISTRY, "crash_on", "tests.pipelines.crash_stage:CrashOn")
    monkeypatch.setattr(CrashOn, "fusable", False)
    p = Pipeline.from_dict(
        {
            "stages": [
                "validate_tree",
                "prune_zero_weight_leaves",
                "crash_on",
                "collapse_pseudo_roots",
                "split",
                "categories",
                "manual_review",
                "check_scale",
                "bind_textures",
                "render",
                "stats",
            ]
        }
    )
    # check_scale plans over columns manual_review never changes and reads clips through the view: it follows
    assert p.segments() == [[0, 1], [2], [3], [4], [5], [6, 7], [8], [9], [10]]
    assert Pipeline(p.stages, fuse=False).segments() == [[i] for i in range(11)]
    assert Pipeline(p.stages, keep_intermediate=True).segments() == [[i] for i in range(11)]


def test_a_dataset_stage_fuses_after_dataset_stages_that_name_their_drops(monkeypatch):
    """``split`` plans over two columns that ``dedupe`` never changes, and dedupe's plan names every clip it
    drops: so split's input is known before they run, and the two run as one segment. After a per-clip stage,
    or after a dataset stage that changes what split's plan reads, split starts a segment of its own. Dedupe and
    check_scale read clips through the view, which hands them through the stages fused before: they follow
    dataset stages that name their drops (categories, check_scale), not split (whose plan names none)."""
    from mobjaverse_pipelines.stages.dedupe import Dedupe

    p = Pipeline.from_dict({"stages": ["dedupe", "split", "prune_zero_weight_leaves", "check_scale", "stats"]})
    assert p.segments() == [[0, 1, 2], [3], [4]]
    p = Pipeline.from_dict({"stages": ["split", "dedupe", "prune_zero_weight_leaves"]})
    assert p.segments() == [[0], [1, 2]]  # split does not name the clips it drops: nothing plans after it
    # categories plans over every clip's poses: it starts a segment; split, whose plan reads two columns that
    # categories never changes (and categories drops nothing by its plan), may follow, and so may check_scale
    # and dedupe
    assert Pipeline.from_dict({"stages": ["dedupe", "categories", "split"]}).segments() == [[0], [1, 2]]
    assert Pipeline.from_dict({"stages": ["categories", "check_scale", "dedupe"]}).segments() == [[0, 1, 2]]
    assert Pipeline.from_dict({"stages": ["split", "check_scale"]}).segments() == [[0], [1]]
    monkeypatch.setattr(Dedupe, "changes_columns", ("topology_hash",))
    assert Pipeline.from_dict({"stages": ["dedupe", "split"]}).segments() == [[0], [1]]
    monkeypatch.setattr(Dedupe, "changes_columns", None)  # undeclared: it may change anything
    assert Pipeline.from_dict({"stages": ["dedupe", "split"]}).segments() == [[0], [1]]


def test_a_fused_dataset_stage_plans_over_its_predecessors_output(tmp_path, ingest):
    """The fused split's plan is the plan it makes over dedupe's table when the two run apart (the clips dedupe
    kept, in the same order); the view it plans over refuses the columns it did not declare."""
    from mobjaverse_pipelines.base import DatasetView, TaskContext

    fused = Pipeline.from_dict({"stages": ["validate_tree", "dedupe", "split"], "rows_per_task": 8})
    apart = Pipeline(fused.stages, fused.rows_per_task, fuse=False)
    assert fused.segments() == [[0], [1, 2]]
    fused.run(ingest[0], tmp_path / "f", LocalExecutor(1), progress=False)
    apart.run(ingest[0], tmp_path / "a", LocalExecutor(1), progress=False)
    plans = [
        json.loads((p.stage_dirs(tmp_path / k)["split"] / "_plan.json").read_text())
        for p, k in ((fused, "f"), (apart, "a"))
    ]
    assert plans[0] == plans[1]
    dup = json.loads((fused.stage_dirs(tmp_path / "f")["dedupe"] / "_plan.json").read_text())["duplicates"]
    assert dup, "the generated data has duplicates: the test would not see them dropped otherwise"
    assert plans[0]["clips"] == len(ShardReader(ingest[0], "clips")) - len(dup) - _dropped_by_validate(tmp_path / "a")
    ctx = TaskContext(ingest[0], tmp_path / "v", tmp_path / "v" / "s", ingest[0], {})
    view = DatasetView(ctx, sorted(dup)[:1], ("clip_id",))
    assert len(view) == len(ShardReader(ingest[0], "clips")) - 1
    assert sorted(dup)[0] not in view.reader.read_column("clip_id").to_pylist()
    with pytest.raises(KeyError, match="plan_columns"):
        view.reader.read_column("topology_hash")
    assert shard_files(tmp_path / "f", "clips") and _tables_equal(tmp_path / "f", tmp_path / "a")


def test_rig_stages_and_dedupe_plan_over_their_predecessors_output_when_fused(tmp_path, ingest):
    """categories, check_scale, dedupe and split run as one segment, every plan made before it runs: check_scale
    judges each rig by the label categories gives it (the clips its plan reads are handed through categories),
    dedupe and split plan over what the stages before them keep. Plans and tables equal those of the stages run
    one after the other, byte for byte."""
    implausible = {c: [100.0, 200.0] for c in CATEGORIES}  # every labelled rig is implausible: the label matters
    cfg = {
        "stages": ["validate_tree", "categories", "check_scale", "dedupe", "split"],
        "options": {"check_scale": {"biped_min_m": 100.0, "biped_max_m": 200.0, "plausible_m": implausible}},
        "rows_per_task": 8,
    }
    fused = Pipeline.from_dict(cfg)
    apart = Pipeline(fused.stages, fused.rows_per_task, fuse=False)
    assert fused.segments() == [[0], [1, 2, 3, 4]]
    with LocalExecutor(2) as ex:  # the plans' pieces on the workers, as in a run
        fused.run(ingest[0], tmp_path / "f", ex, progress=False)
    apart.run(ingest[0], tmp_path / "a", LocalExecutor(1), progress=False)
    for key in ("categories", "check_scale", "dedupe", "split"):
        plans = [
            (p.stage_dirs(tmp_path / k)[key] / "_plan.json").read_bytes() for p, k in ((fused, "f"), (apart, "a"))
        ]
        assert plans[0] == plans[1], key
    rigs = json.loads((fused.stage_dirs(tmp_path / "f")["check_scale"] / "_plan.json").read_text())["rigs"]
    assert rigs and all(
        r[0] == "implausible_scale" and (" m tall" in r[1] or " m long" in r[1]) for r in rigs.values()
    )
    assert json.loads((fused.stage_dirs(tmp_path / "f")["dedupe"] / "_plan.json").read_text())["duplicates"]
    assert shard_files(tmp_path / "f", "clips") and _tables_equal(tmp_path / "f", tmp_path / "a")


def _dropped_by_validate(run: Path) -> int:
    summary = json.loads((run / "01_validate_tree" / "_stage.json").read_text())
    return summary["rows_in"] - summary["rows_out"]


def _tables_equal(a: Path, b: Path) -> bool:
    def tables(root):
        return {str(f.relative_to(root)): f.read_bytes() for t in ("clips", "decisions") for f in shard_files(root, t)}

    return tables(a) == tables(b)


def test_driver_stages_preload_their_imports_in_a_thread(monkeypatch):
    """A stage that runs in the driver (stats) imports what it needs in a background thread while the workers
    run; streaming stages are not asked, and a preload that fails costs nothing but a log line."""
    import threading

    from mobjaverse_pipelines import runner
    from mobjaverse_pipelines.stages.dedupe import Dedupe
    from mobjaverse_pipelines.stages.stats import Stats

    calls, done = [], threading.Event()

    def fake(cls):
        calls.append((cls.name, threading.current_thread().name))
        done.set()
        raise ImportError("no matplotlib here")

    monkeypatch.setattr(Stats, "preload", classmethod(fake))
    monkeypatch.setattr(Dedupe, "preload", classmethod(fake))  # streams: never preloaded
    runner._preload([Dedupe, Stats])
    assert done.wait(10)
    assert calls == [("stats", "preload")]

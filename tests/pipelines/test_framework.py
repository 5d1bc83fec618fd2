"""The stage framework, tasks, executors, layout and resume-by-skipping."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mobjaverse import records, synthetic
from mobjaverse.data import InvalidData
from mobjaverse.shards import ShardReader, ShardWriter, shard_files
from mobjaverse_pipelines import DaskExecutor, Drop, Filter, LocalExecutor, Pipeline, Transform
from mobjaverse_pipelines.runner import KEPT_INPUT
from mobjaverse_pipelines.tasks import STAGE_FILE, make_tasks
from mobjaverse_schemas import DECISIONS_SCHEMA


@dataclass
class ShortFilter(Filter):
    name = "short_filter"
    max_frames: int = 30

    def keep(self, clip):
        if clip.motion.num_frames > self.max_frames:
            return False, "too_long", f"{clip.motion.num_frames} frames", {"frames": clip.motion.num_frames}
        return True


@dataclass
class Renamer(Transform):
    name = "renamer"

    def transform(self, clip):
        if clip.clip_name.endswith("0"):
            return clip  # unchanged
        if clip.clip_name.endswith("1"):
            raise Drop("ends_in_one", "dropped by the test")
        if clip.clip_name.endswith("2"):
            raise InvalidData("bad_thing", "invalid by the test")
        if clip.clip_name.endswith("3"):
            raise RuntimeError("a bug")
        return clip.replace(clip_name=clip.clip_name + "!"), "renamed", "added !", {"n": 1.0}


def _rows(n, frames=lambda i: 20 + i):
    return [records.clip_to_row(synthetic.make_clip(i, num_joints=5, num_frames=frames(i))) for i in range(n)]


def test_filter_counts_and_decisions():
    st = ShortFilter(max_frames=24)
    out = list(st.process_batch(_rows(8)))
    assert [r["num_frames"] for r in out] == [20, 21, 22, 23, 24]
    assert st.counts == {"in": 8, "kept": 5, "dropped:too_long": 3}
    dec = st.take_decisions()
    assert [d["reason"] for d in dec] == ["too_long"] * 3
    assert dec[0]["metrics"] == [("frames", 25.0)] and dec[0]["kept"] is False and dec[0]["stage"] == "short_filter"
    pa.Table.from_pylist(dec, schema=DECISIONS_SCHEMA)  # the rows fit the explicit schema
    assert st.take_decisions() == []


def test_transform_outcomes():
    st = Renamer()
    rows = _rows(15)
    out = {r["clip_id"]: r for r in st.process_batch(rows)}
    dec = {d["item_id"]: d for d in st.take_decisions()}
    by_name = {r["clip_name"]: r["clip_id"] for r in rows}
    assert by_name["synthetic_10"] in out and by_name["synthetic_10"] not in dec  # unchanged: no row
    assert dec[by_name["synthetic_11"]]["reason"] == "ends_in_one"
    assert dec[by_name["synthetic_12"]]["reason"] == "bad_thing"
    assert (
        dec[by_name["synthetic_13"]]["reason"] == "stage_error" and "a bug" in dec[by_name["synthetic_13"]]["message"]
    )
    changed = dec[by_name["synthetic_4"]]
    assert changed["kept"] and changed["changed"] and changed["reason"] == "renamed"
    assert out[by_name["synthetic_4"]]["clip_name"] == "synthetic_4!"
    assert st.counts["changed:renamed"] == 7 and st.counts["kept"] == 9 and st.counts["in"] == 15


def test_config_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown stage"):
        Pipeline.from_dict({"stages": ["no_such_stage"]})
    with pytest.raises(ValueError, match="unknown option"):
        Pipeline.from_dict({"stages": [{"stage": "validate_tree", "max_jionts": 3}]})
    with pytest.raises(ValueError, match="no_skin must be"):
        Pipeline.from_dict({"stages": [{"stage": "prune_zero_weight_leaves", "no_skin": "maybe"}]})
    with pytest.raises(ValueError, match="non-empty list"):
        Pipeline.from_dict({"stages": []})
    with pytest.raises(ValueError, match="no clips/ folder"):
        Pipeline.from_dict({"stages": ["validate_tree"]}).run(tmp_path / "nothing", tmp_path / "out")


def test_tasks_partition_rows(ingest):
    root, kinds = ingest
    tasks = make_tasks(root, 8)
    assert tasks == make_tasks(root, 8)  # deterministic
    assert sum(t.rows for t in tasks) == len(kinds)
    assert len({t.file for t in tasks}) == 2  # never crosses a shard: two input shards
    assert all(t.rows >= 8 for t in tasks if t.groups[1] < pq.ParquetFile(t.file).metadata.num_row_groups)
    seen = [
        r["clip_id"]
        for t in tasks
        for g in range(*t.groups)
        for r in pq.ParquetFile(t.file).read_row_group(g, columns=["clip_id"]).to_pylist()
    ]
    assert sorted(seen) == sorted(kinds)


#: tables that record when they were made (verdicts, bound textures): equal in content, not in bytes
TIMED = ("vlm_verdicts/", "assets/")


def _tables(run: Path, stage_names: list[str] | None = None) -> dict[str, bytes]:
    """Every data file of a run (the clip table, decisions, any intermediate clips), by relative path."""
    return {
        str(f.relative_to(run)): f.read_bytes()
        for f in sorted(run.rglob("*.parquet"))
        if not any(part.startswith(".") for part in f.relative_to(run).parts)
        and not str(f.relative_to(run)).startswith(TIMED)
    }


def test_finished_run_layout(curated, small_pipeline, ingest):
    names = [d.name for d in small_pipeline.stage_dirs(curated).values()]
    assert names[0] == "01_validate_tree" and names[-1] == f"{len(names):02d}_stats"
    for d in names:
        assert (curated / d / STAGE_FILE).is_file(), d
        assert json.loads((curated / d / "_config.json").read_text())["stage"] == d[3:]
        left = [p for p in (curated / d).rglob("*.parquet") if KEPT_INPUT not in p.parts]  # manual review's input
        assert not left, f"{d} kept an intermediate table"
    folder = dict(zip(small_pipeline.names, names, strict=True))
    segments = [[folder[small_pipeline.names[i]] for i in seg] for seg in small_pipeline.segments()]
    assert segments[0][:5] == names[:5]  # the per-clip stages of stages 1 and 2 run fused
    for seg in segments:
        d = seg[-1]
        summary = json.loads((curated / d / STAGE_FILE).read_text())
        if "tasks" not in summary:  # a stage that runs once in the driver (streams = False) has no tasks
            continue
        for inner in seg[:-1]:  # fused: the segment's last stage holds the markers of its tasks
            assert not (curated / inner / "_done").exists()
            assert json.loads((curated / inner / STAGE_FILE).read_text())["fused"] == [n[3:] for n in seg]
        if len(seg) > 1:  # each stage's own time in the fused tasks; reading and writing are the segment's
            own = [json.loads((curated / x / STAGE_FILE).read_text())["task_seconds"] for x in seg]
            assert all(t > 0 for t in own) and sum(own) <= summary["segment_task_seconds"]
        markers = sorted(p.name for p in (curated / d / "_done").iterdir())
        assert markers == [f"task-{k:05d}.json" for k in range(summary["tasks"])]
        listed = []
        for m in markers:  # each task wrote only files named after it, and its marker vouches for each
            info = json.loads((curated / d / "_done" / m).read_text())
            for f in info["files"]:
                assert f.startswith(m[:-5] + "-") or any(f.startswith(f"{s}-{m[:-5]}-") for s in seg)
            assert [o["path"].rsplit("/", 1)[1] for o in info["outputs"]] == info["files"]
            assert all(
                o["digest"].startswith("xxh3_128:") and len(o["digest"]) == 9 + 32 and o["size"] > 0
                for o in info["outputs"]
            )
            listed += [o["path"] for o in info["outputs"] if o["path"].startswith("decisions/")]
        on_disk = sorted(f"decisions/{p.name}" for s in seg for p in (curated / "decisions").glob(f"{s}-*.parquet"))
        assert on_disk == sorted(listed)  # nothing else, no temporary files
        assert not any(list((curated / s).rglob(".*.tmp*")) for s in seg)
    dirs = small_pipeline.stage_dirs(curated)
    for key in ("dedupe", "split"):
        assert (dirs[key] / "_plan.json").is_file()
    assert {p.name for p in (curated / "report").iterdir()} >= {
        "report.md",
        "report.json",
        "categories.png",
        "joints.png",
        "drops.png",
    }
    # one clip table in the whole folder: the last clip stage's output (before stats), moved into clips/
    last = [d for d in dirs.values() if json.loads((d / STAGE_FILE).read_text()).get("outputs")][-1]
    assert [p for p in curated.rglob("clips") if p.is_dir()] == [curated / "clips"]
    last_files = [
        f
        for m in sorted((last / "_done").iterdir())
        for f in json.loads(m.read_text())["files"]
        if f.startswith("task-")
    ]
    assert [p.name for p in shard_files(curated, "clips")] == last_files
    published = ShardReader(curated, "clips")
    assert len(published) == json.loads((last / STAGE_FILE).read_text())["rows_out"] > 0
    assert set(published.read_column("split").to_pylist()) <= {"train", "val_seen", "val_unseen"}
    assert len(ShardReader(curated, "assets")) == len(ShardReader(ingest[0], "assets"))


def test_counts_add_up(curated, ingest):
    """Every input clip is either in the output or has exactly one drop decision, in exactly one stage."""
    kinds = ingest[1]
    out_ids = set(ShardReader(curated, "clips").read_column("clip_id").to_pylist())
    t = pa.concat_tables([pq.read_table(f) for f in shard_files(curated, "decisions")])
    drops = [r["item_id"] for r in t.to_pylist() if not r["kept"]]
    assert len(drops) == len(set(drops))
    assert out_ids.isdisjoint(drops) and out_ids | set(drops) == set(kinds)
    assert set(t.column("stage").to_pylist()) >= {"validate_tree", "dedupe"}


def test_keep_intermediate(tmp_path, ingest, small_pipeline, curated):
    """``keep_intermediate: true`` keeps every stage's clip table; the final tables are the same."""
    p = Pipeline(small_pipeline.stages, small_pipeline.rows_per_task, keep_intermediate=True)
    p.run(ingest[0], tmp_path / "k", LocalExecutor(1), progress=False)
    kept = _tables(tmp_path / "k")
    ref = _tables(curated)
    stages = tuple(f"{d.name}/" for d in p.stage_dirs(tmp_path / "k").values())
    assert {k: v for k, v in kept.items() if not k.startswith(stages)} == {
        k: v for k, v in ref.items() if not k.startswith(stages)
    }
    for d in [d.name for d in p.stage_dirs(tmp_path / "k").values()][:-1]:
        assert shard_files(tmp_path / "k" / d, "clips"), d


def test_fused_and_separate_stages_write_the_same_tables(tmp_path, ingest, small_pipeline, curated):
    """The per-clip stages run fused by default (one task hands each clip from stage to stage in memory);
    ``fuse: false`` runs each stage over the previous one's table. Same clip table, same decisions, byte for
    byte; only the bookkeeping differs (the fused stages' markers are their segment's)."""
    assert len(small_pipeline.segments()[0]) > 1
    p = Pipeline(small_pipeline.stages, small_pipeline.rows_per_task, fuse=False)
    assert p.segments() == [[i] for i in range(len(p.stages))]
    p.run(ingest[0], tmp_path / "s", LocalExecutor(1), progress=False)
    separate, fused = _tables(tmp_path / "s"), _tables(curated)
    assert any(k.startswith("clips/") for k in fused) and any(k.startswith("decisions/") for k in fused)
    assert separate == fused
    for d in p.stage_dirs(tmp_path / "s").values():  # each stage has its own markers when run alone
        if json.loads((d / STAGE_FILE).read_text()).get("tasks"):
            assert (d / "_done").is_dir() and "fused" not in json.loads((d / STAGE_FILE).read_text())
    with pytest.raises(RuntimeError, match="other options"):  # a folder made one way is not resumed the other
        p.run(ingest[0], curated, LocalExecutor(1), progress=False)


def test_rerun_skips_completed(curated, small_pipeline, ingest):
    before = {p: p.stat().st_mtime_ns for p in curated.rglob("*") if p.is_file() and "report" not in p.parts}
    small_pipeline.run(ingest[0], curated, LocalExecutor(1), progress=False)
    after = {p: p.stat().st_mtime_ns for p in curated.rglob("*") if p.is_file() and "report" not in p.parts}
    changed = [str(p.relative_to(curated)) for p in before if before[p] != after.get(p)]
    assert changed == ["pipeline.json"]


def test_other_options_refuse_old_output(curated, ingest):
    p = Pipeline.from_yaml(Path(__file__).parents[2] / "pipelines" / "configs" / "default.yaml")
    p.stages[0].params["max_joints"] = 64
    with pytest.raises(RuntimeError, match="other options"):
        p.run(ingest[0], curated, LocalExecutor(1), progress=False)


def test_only_needs_previous_stage(tmp_path, ingest, small_pipeline):
    with pytest.raises(RuntimeError, match="complete first"):
        small_pipeline.run(ingest[0], tmp_path / "o", LocalExecutor(1), only="dedupe", progress=False)
    unfused = Pipeline(small_pipeline.stages, small_pipeline.rows_per_task, fuse=False)
    with pytest.raises(RuntimeError, match="complete first"):
        unfused.run(ingest[0], tmp_path / "u", LocalExecutor(1), only="collapse_pseudo_roots", progress=False)
    unfused.run(ingest[0], tmp_path / "u", LocalExecutor(1), only="validate_tree", progress=False)
    assert (tmp_path / "u" / "01_validate_tree" / STAGE_FILE).exists()
    assert not (tmp_path / "u" / "02_prune_zero_weight_leaves").exists()
    # a stage fused with its neighbours runs with them: --only names one of them
    small_pipeline.run(ingest[0], tmp_path / "o", LocalExecutor(1), only="collapse_pseudo_roots", progress=False)
    fused = [small_pipeline.names[i] for i in small_pipeline.segments()[0]]
    dirs = small_pipeline.stage_dirs(tmp_path / "o")
    assert all((dirs[k] / STAGE_FILE).exists() for k in fused) and "dedupe" not in fused
    assert not dirs["dedupe"].exists()


def test_executors_agree(tmp_path, ingest, small_pipeline, curated):
    """Inline, a 2-process pool and a dask LocalCluster write byte-identical tables."""
    names = [d.name for d in small_pipeline.stage_dirs(curated).values()]
    reference = _tables(curated, names)
    with LocalExecutor(2) as ex:
        small_pipeline.run(ingest[0], tmp_path / "pool", ex, progress=False)
    assert _tables(tmp_path / "pool", names) == reference
    with DaskExecutor("local", workers=2) as ex:
        small_pipeline.run(ingest[0], tmp_path / "dask", ex, progress=False)
    assert _tables(tmp_path / "dask", names) == reference
    assert json.loads((tmp_path / "dask" / "05_standardise" / STAGE_FILE).read_text())["executor"] == "dask"


def test_partial_task_output_is_replaced(tmp_path, ingest, small_pipeline, curated):
    """Files a killed task left (a finished shard, a temporary file) are removed before it reruns."""
    out = tmp_path / "o"
    small_pipeline.run(ingest[0], out, LocalExecutor(1), only="validate_tree", progress=False)
    sd = small_pipeline.stage_dirs(out)[small_pipeline.names[small_pipeline.segments()[0][-1]]]  # fused: its tasks'
    assert sd.name != "01_validate_tree"
    ref = ShardReader(sd, "clips").read_column("clip_id").to_pylist()
    (sd / STAGE_FILE).unlink()
    (sd / "_done" / "task-00001.json").unlink()
    stray = ShardWriter(sd, "clips", prefix="task-00001")
    stray.write(records.clip_to_row(synthetic.make_clip(999, num_joints=4, num_frames=5)))
    stray.close()
    (sd / "clips" / ".task-00001-00007.parquet.tmp").write_bytes(b"half a file")
    # markers whose atomic write a kill cut short, for the task and for the stage
    (sd / "_done" / ".task-00001.json.tmp4242").write_text('{"cut": ')
    (sd / f".{STAGE_FILE}.tmp4242").write_text("{")
    small_pipeline.run(ingest[0], out, LocalExecutor(1), only="validate_tree", progress=False)
    ids = ShardReader(sd, "clips").read_column("clip_id").to_pylist()
    assert ids == ref and not list((sd / "clips").glob(".*"))
    assert not [p for p in sd.rglob(".*") if p.is_file()]
    np.testing.assert_equal(len(ids), len(set(ids)))

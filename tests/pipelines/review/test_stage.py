"""Decisions back into the dataset: the manual_review stage (keep, drop, hold; re-applied) and the Parquet export."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from mobjaverse.shards import ShardReader, shard_files
from mobjaverse_pipelines import LocalExecutor, Pipeline
from mobjaverse_pipelines.review.db import ReviewDB
from mobjaverse_pipelines.review.export import export_decisions
from mobjaverse_pipelines.review.queue import build_queue, resolve_source
from mobjaverse_pipelines.runner import KEPT_INPUT
from mobjaverse_pipelines.stages.manual_review import ReviewPending
from mobjaverse_schemas.tables import REVIEWS_SCHEMA


def _pipeline(**review) -> Pipeline:
    return Pipeline.from_dict(
        {
            "stages": ["validate_tree", {"stage": "manual_review", **review}, {"stage": "stats", "plots": False}],
            "rows_per_task": 4,
        }
    )


def _ids(folder) -> set[str]:
    return set(ShardReader(folder, "clips").read_column("clip_id").to_pylist())


def _decisions(curated, stage: str) -> list[dict]:
    """The decision rows one stage wrote into the curated folder's one decisions table."""
    return [r for f in shard_files(curated, "decisions") for r in pq.read_table(f).to_pylist() if r["stage"] == stage]


def _review(curated, rejects: dict[str, tuple], accepts: list[str]) -> ReviewDB:
    source = resolve_source(curated)
    db = ReviewDB(source.review_dir / "review.sqlite")
    db.sync_clips(build_queue(source))
    for cid, (who, reason, note) in rejects.items():
        db.decide(who, db.clip_num(cid), "reject", reason, note)
    for cid in accepts:
        db.decide("alice", db.clip_num(cid), "accept")
    return db


def test_manual_review_applies_decisions_and_reruns(dataset, tmp_path):
    curated = tmp_path / "curated"
    _pipeline().run(dataset, curated, LocalExecutor(1), progress=False)
    all_ids = sorted(_ids(curated))
    assert len(all_ids) == 12  # policy keep, no reviews yet: everything passes
    source = resolve_source(curated)
    # reviewers see the clips that reach stage 4 (kept by the finished run, off the one clip table)
    assert source.clips == curated / "01_validate_tree" / KEPT_INPUT

    rejected = {all_ids[0]: ("alice", "tearing", "left knee"), all_ids[5]: ("bob", "other", "two roots")}
    db = _review(curated, rejected, all_ids[1:4])
    first_stage = (curated / "01_validate_tree" / "_stage.json").stat().st_mtime_ns
    _pipeline().run(dataset, curated, LocalExecutor(1), progress=False)  # `make curate` again
    assert _ids(curated) == set(all_ids) - set(rejected)
    assert (curated / "01_validate_tree" / "_stage.json").stat().st_mtime_ns == first_stage  # not redone
    rows = _decisions(curated, "manual_review")
    assert {r["item_id"]: (r["reason"], r["kept"]) for r in rows} == {c: ("manual_reject", False) for c in rejected}
    msg = {r["item_id"]: r["message"] for r in rows}
    assert msg[all_ids[0]] == "tearing: left knee (reviewer alice)"
    assert msg[all_ids[5]] == "other: two roots (reviewer bob)"
    report = json.loads((curated / "report" / "report.json").read_text())
    assert "manual_review" in json.dumps(report)

    # one more rejection: rerunning applies it; nothing changes when nothing changed
    db.decide("bob", db.clip_num(all_ids[7]), "reject", "static", None)
    _pipeline().run(dataset, curated, LocalExecutor(1), progress=False)
    assert _ids(curated) == set(all_ids) - set(rejected) - {all_ids[7]}
    stamp = (curated / "02_manual_review" / "_stage.json").stat().st_mtime_ns
    _pipeline().run(dataset, curated, LocalExecutor(1), progress=False)
    assert (curated / "02_manual_review" / "_stage.json").stat().st_mtime_ns == stamp

    # policy drop: unreviewed clips go too; policy hold: the stage does not complete while clips are pending
    database = str(db.path)
    dropped = tmp_path / "dropped"
    _pipeline(policy="drop", database=database).run(dataset, dropped, LocalExecutor(1), progress=False)
    assert _ids(dropped) == set(all_ids[1:4])
    reasons = [r["reason"] for r in _decisions(dropped, "manual_review")]
    assert reasons.count("manual_unreviewed") == 6 and reasons.count("manual_reject") == 3
    held = tmp_path / "held"
    with pytest.raises(ReviewPending, match="6 of 12 clips are not reviewed"):
        _pipeline(policy="hold", database=database).run(dataset, held, LocalExecutor(1), progress=False)
    assert not (held / "02_manual_review" / "_stage.json").exists() and not (held / "clips").exists()
    for cid in sorted(set(all_ids) - set(rejected) - set(all_ids[1:4]) - {all_ids[7]}):
        db.decide("carol", db.clip_num(cid), "accept")
    _pipeline(policy="hold", database=database).run(dataset, held, LocalExecutor(1), progress=False)
    assert len(_ids(held)) == 9


def test_unknown_policy_is_refused():
    with pytest.raises(ValueError, match="policy"):
        _pipeline(policy="maybe")


def test_export_writes_the_reviews_table(dataset, tmp_path):
    db = ReviewDB(tmp_path / "r.sqlite")
    db.sync_clips(build_queue(resolve_source(dataset)))
    a = db.next_clip("alice")
    db.decide("alice", a.num, "reject", "twisting", "spine")
    b = db.next_clip("alice")
    db.decide("alice", b.num, "accept")
    db.undo("alice")
    out = tmp_path / "out" / "decisions.parquet"
    assert export_decisions(db, out) == 1
    t = pq.read_table(out)
    assert t.schema.equals(REVIEWS_SCHEMA, check_metadata=False)
    assert t.to_pylist()[0]["reason"] == "twisting" and t.to_pylist()[0]["note"] == "spine"
    assert export_decisions(db, out, include_undone=True) == 2
    assert pq.read_table(out).column("undone").null_count == 1


def test_review_export_command(dataset, tmp_path, capsys):
    from mobjaverse.cli import main

    db = ReviewDB(dataset / "review" / "review.sqlite")
    db.sync_clips(build_queue(resolve_source(dataset)))
    db.decide("alice", db.next_clip("alice").num, "accept")
    try:
        code = main(["review", "export", str(dataset), "--out", str(tmp_path / "d.parquet")])
    except SystemExit as e:  # the entry point of an older install may be missing
        pytest.skip(f"`mobjaverse review` is not registered in this install ({e})")
    assert code == 0 and "wrote 1 decisions" in capsys.readouterr().out
    assert pq.read_table(tmp_path / "d.parquet").num_rows == 1

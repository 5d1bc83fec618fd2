"""The command line: refusal of a public bind without a token, hold's exit status, the `python -m` entry."""

from __future__ import annotations

import argparse

import pytest

from mobjaverse_pipelines.review.cli import register


def _run(*argv: str) -> int:
    from mobjaverse import cliutil

    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="command"))
    return cliutil.run("mobjaverse", ap, ["review", *argv])


def test_public_bind_without_token_is_refused(dataset, capsys, monkeypatch):
    monkeypatch.delenv("MOBJAVERSE_REVIEW_TOKEN", raising=False)
    assert _run(str(dataset), "--host", "0.0.0.0") == 2
    err = capsys.readouterr().err
    assert "token" in err and err.startswith("mobjaverse: error: ") and len(err.splitlines()) == 1
    assert not (dataset / "review").exists()  # refused before anything was written


def test_bad_arguments_are_reported(dataset, tmp_path):
    assert _run(str(tmp_path / "missing")) == 2
    assert _run("export", str(dataset)) == 2  # no database yet
    assert _run(str(dataset), "--reasons", "a,a") == 2
    short = tmp_path / "token"
    short.write_text("short")
    assert _run(str(dataset), "--host", "0.0.0.0", "--token-file", str(short)) == 2


def test_hold_stops_the_pipeline_command(dataset, tmp_path, caplog):
    import yaml

    from mobjaverse_pipelines.__main__ import main

    cfg = tmp_path / "p.yaml"
    cfg.write_text(yaml.safe_dump({"stages": ["validate_tree", {"stage": "manual_review", "policy": "hold"}]}))
    code = main(
        [
            "run",
            "--config",
            str(cfg),
            "--input",
            str(dataset),
            "--output",
            str(tmp_path / "c"),
            "--workers",
            "1",
            "--no-progress",
        ]
    )
    assert code == 3 and "12 of 12 clips are not reviewed" in caplog.text


@pytest.mark.parametrize("select", ["all", "sample", "flagged"])
def test_selection_and_priority(dataset, select):
    from mobjaverse_pipelines.review.queue import build_queue, resolve_source

    q = build_queue(resolve_source(dataset), select=select, priority="random", per_category=5, double_review=0.5)
    n = {"all": 12, "sample": 5, "flagged": 0}[select]  # synthetic clips: no category, no VLM verdict
    assert len(q) == n and len({e["clip_id"] for e in q}) == n
    if n:
        assert 0 < sum(e["required"] == 2 for e in q) < n


def test_flagged_clips_and_vlm_priority(dataset, tmp_path):
    from mobjaverse import records
    from mobjaverse.shards import ShardReader, ShardWriter
    from mobjaverse_pipelines.review.queue import build_queue, resolve_source

    judged = tmp_path / "judged"
    metas = [
        {"vlm": {"label": "dynamic_meaningful", "confidence": 0.9}},
        {"vlm": {"label": "static_or_broken", "confidence": 0.3}, "needs_review": True},
        {"vlm": {"label": "vlm_unparseable"}, "needs_review": True},
        {"vlm": {"label": "dynamic_meaningful", "confidence": 0.6}},
    ]
    reader = ShardReader(dataset, "clips")
    with ShardWriter(judged, "clips") as w:
        for i in range(4):
            w.write(records.clip_to_row(reader.clip(i).replace(meta_update=metas[i])))
    ids = [reader.clip(i).clip_id for i in range(4)]
    flagged = build_queue(resolve_source(judged), select="flagged")
    assert [e["clip_id"] for e in flagged] == [ids[1], ids[2]]
    order = sorted(build_queue(resolve_source(judged), priority="vlm"), key=lambda e: -e["priority"])
    assert [e["clip_id"] for e in order] == [ids[2], ids[1], ids[3], ids[0]]

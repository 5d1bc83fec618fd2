"""The vlm_filter stage and its judges: the real OpenAI-compatible client against a fake server on 127.0.0.1."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from mobjaverse import synthetic
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse.synthetic.defects import hold_frames, make_dataset
from mobjaverse_pipelines import LocalExecutor, Pipeline
from mobjaverse_pipelines.vlm import JudgeRequest, Unparseable, load_prompt, make_judge, parse_answer, read_verdicts
from mobjaverse_pipelines.vlm.fake_server import FakeVLM

REPO = Path(__file__).resolve().parents[2]


def request(i: int, frames: int = 16) -> JudgeRequest:
    clip = synthetic.make_clip(i, num_joints=6, num_frames=frames, seed=2)
    rgb = np.full((2, 2, 24, 24, 3), 200, np.uint8)
    return JudgeRequest(clip, rgb, np.zeros((2, 2, 24, 24), bool))


def client(server: FakeVLM, **kw):
    opts = {
        "base_url": server.base_url,
        "model": "fake-vl",
        "api_key_env": "FAKE_VLM_KEY",
        "concurrency": 4,
        "timeout_s": 2.0,
        "max_retries": 3,
        "backoff_s": 0.01,
        "max_backoff_s": 0.05,
        "parse_retries": 2,
    }
    opts.update(kw)
    return make_judge("openai", opts)


def test_parse_answer_schema():
    a = parse_answer(
        'Sure! ```json\n{"label": "static_or_broken", "confidence": 0.7, "category": "Biped", '
        '"rationale": "the arm {stretches}"}\n``` hope that helps'
    )
    assert (a.label, a.confidence, a.category) == ("static_or_broken", 0.7, "biped")
    assert a.rationale == "the arm {stretches}"
    assert parse_answer('{"label": "dynamic meaningful"}').label == "dynamic_meaningful"
    assert parse_answer('{"label": "dynamic_meaningful", "category": "dragon"}').category is None
    for bad in (
        "",
        "it moves",
        '{"label": "maybe"}',
        '{"label": "static_or_broken", "confidence": 7}',
        '{"label": "static_or_broken", "confidence": "high"}',
        "{not json}",
    ):
        with pytest.raises(Unparseable):
            parse_answer(bad)


def test_prompt_is_versioned_by_content():
    p = load_prompt("filter_v1")
    assert p.version.startswith("filter_v1:") and len(p.version) == len("filter_v1:") + 8
    assert "{clip_id}" in p.text and "dynamic_meaningful" in p.text
    with pytest.raises(ValueError):
        load_prompt("../../etc/passwd")


def test_client_retries_429_500_timeouts_and_reasks_malformed(monkeypatch):
    monkeypatch.setenv("FAKE_VLM_KEY", "sk-test")
    reqs = [request(i) for i in range(5)]
    ids = [r.clip_id for r in reqs]
    script = {
        ids[0]: ["429", "500", "503", "static"],
        ids[1]: ["garbage", "badjson", "badlabel"],
        ids[2]: ["slow", "dynamic"],
        ids[3]: ["500"] * 10,
        ids[4]: ["garbage", "dynamic"],
    }
    with FakeVLM(script, slow_s=1.0) as server:
        judge = client(server, timeout_s=0.4)
        verdicts = judge.judge_many(reqs)
    v = {x.clip_id: x for x in verdicts}
    assert [x.clip_id for x in verdicts] == ids  # in request order
    assert v[ids[0]].label == "static_or_broken" and v[ids[0]].final and server.counts[ids[0]] == 4
    assert v[ids[0]].category == "biped" and v[ids[0]].rationale == "fake says static_or_broken"
    assert v[ids[1]].label == "vlm_unparseable" and v[ids[1]].final and server.counts[ids[1]] == 3
    assert v[ids[2]].label == "dynamic_meaningful" and server.counts[ids[2]] == 2  # the slow reply timed out
    assert v[ids[3]].label == "vlm_error" and not v[ids[3]].final and server.counts[ids[3]] == 4
    assert v[ids[4]].label == "dynamic_meaningful" and v[ids[4]].attempts == 2
    assert set(server.auth) == {"Bearer sk-test"}
    assert min(server.images_seen) == 1  # one contact sheet per request
    assert judge.prompt_version == load_prompt().version and v[ids[0]].model == "fake-vl"


def test_client_keeps_concurrency_in_flight_and_respects_budget():
    reqs = [request(i) for i in range(8)]
    with FakeVLM(latency_s=0.25) as server:
        t0 = time.perf_counter()
        verdicts = client(server, concurrency=4, images="frames").judge_many(reqs)
        wall = time.perf_counter() - t0
        assert server.max_in_flight == 4 and wall < 8 * 0.25 * 0.75
        assert set(server.images_seen) == {4}  # 2 views x 2 frames as separate images
        assert all(v.label == "dynamic_meaningful" for v in verdicts)
        budget = client(server, concurrency=1, request_budget=3).judge_many(reqs[:5])
    assert [v.label for v in budget] == ["dynamic_meaningful"] * 3 + ["vlm_budget_exhausted"] * 2
    assert not budget[-1].final


def test_offline_judge_static_broken_and_moving():
    judge = make_judge("offline")
    clip = synthetic.make_clip(1, num_joints=10, num_frames=30, seed=3)
    asset = synthetic.make_asset(clip)
    from mobjaverse.render import RenderOptions, render_clip

    opts = RenderOptions(views=2, frames=4, size=96, mask=True)

    def verdict(c):
        res = render_clip(c, asset, opts)
        return judge.judge(JudgeRequest(c, res.rgb, res.mask))

    moving = verdict(clip)
    assert moving.label == "dynamic_meaningful" and moving.metrics["silhouette_change"] > 0.05
    static = verdict(hold_frames(clip, 0, 30))
    assert static.label == "static_or_broken" and "static" in static.rationale
    assert static.metrics["silhouette_change"] == 0.0
    from mobjaverse.data import Motion

    grow = np.linspace(1, 40, 30, dtype=np.float32)[:, None, None]
    offsets = clip.motion.offsets + grow * (
        clip.skeleton.rest_positions[None] - clip.skeleton.rest_positions[clip.skeleton.parents.clip(0)][None]
    )
    broken = verdict(clip.replace(motion=Motion(30, clip.motion.rotations, offsets)))
    assert broken.label == "static_or_broken" and "broken" in broken.rationale


def vlm_pipeline(base_url: str, verdicts_dir: Path, **opts) -> Pipeline:
    judge_options = {
        "base_url": base_url,
        "model": "fake-vl",
        "api_key_env": None,
        "concurrency": 3,
        "timeout_s": 2.0,
        "backoff_s": 0.01,
        "max_backoff_s": 0.02,
        **opts,
    }
    cfg = {
        "rows_per_task": 4,
        "stages": [
            {
                "stage": "vlm_filter",
                "judge": "openai",
                "judge_options": judge_options,
                "views": 2,
                "frames": 2,
                "size": 48,
                "verdicts_dir": str(verdicts_dir),
            }
        ],
    }
    return Pipeline.from_dict(cfg)


@pytest.fixture(scope="module")
def plain_ingest(tmp_path_factory):
    root = tmp_path_factory.mktemp("vlm_ingest")
    kinds = make_dataset(root, num_clips=10, num_joints=8, num_frames=12, seed=4, defects=False, row_group_rows=4)
    return root, sorted(kinds)


def test_stage_drops_with_rationale_reviews_unparseable_and_never_asks_twice(plain_ingest, tmp_path):
    root, ids = plain_ingest
    script = {ids[0]: ["static"], ids[1]: ["garbage"] * 3, ids[2]: ["500"] * 20}
    with FakeVLM(script) as server:
        vd = tmp_path / "verdicts"
        vlm_pipeline(server.base_url, vd, max_retries=1).run(root, tmp_path / "a", LocalExecutor(1), progress=False)
        first = dict(server.counts)
        # a rerun into another folder with the same verdict table asks only about the clip whose service failed
        vlm_pipeline(server.base_url, vd, max_retries=1).run(root, tmp_path / "b", LocalExecutor(1), progress=False)
        second = {k: server.counts[k] - first.get(k, 0) for k in server.counts}
    assert set(first) == set(ids) and first[ids[1]] == 3 and first[ids[2]] == 2
    assert {k: v for k, v in second.items() if v} == {ids[2]: 2}
    out = ShardReader(tmp_path / "a", "clips")  # the run's one clip table (vlm_filter is its last stage)
    assert ids[0] not in out.ids and len(out) == len(ids) - 1
    c1 = out.clip(ids[1])
    assert c1.meta["needs_review"] and c1.meta["vlm"]["label"] == "vlm_unparseable"
    assert out.clip(ids[2]).meta["vlm"]["label"] == "vlm_error" and out.clip(ids[3]).meta["vlm"]["category"] == "biped"
    dec = [r for f in shard_files(tmp_path / "a", "decisions") for r in pq.read_table(f).to_pylist()]
    by = {d["item_id"]: d for d in dec}
    assert by[ids[0]]["reason"] == "vlm_static_or_broken" and not by[ids[0]]["kept"]
    assert by[ids[0]]["message"] == "fake says static_or_broken"
    assert by[ids[1]]["reason"] == "vlm_unparseable" and by[ids[1]]["kept"]
    stored = {v.clip_id: v for v in read_verdicts(vd)}
    assert set(stored) == set(ids) - {ids[2]} and stored[ids[0]].label == "static_or_broken"
    assert list(vd.glob("journal-*")) == [] and pq.read_schema(next(vd.glob("part-*.parquet"))).field("label")


def test_killed_run_resumes_without_asking_again(plain_ingest, tmp_path):
    root, ids = plain_ingest
    vd, out = tmp_path / "verdicts", tmp_path / "run"
    with FakeVLM(latency_s=0.3) as server:
        script = textwrap.dedent(f"""
            from pathlib import Path
            from mobjaverse_pipelines import LocalExecutor
            from tests.pipelines.test_vlm import vlm_pipeline
            vlm_pipeline({server.base_url!r}, Path({str(vd)!r}), concurrency=1).run(
                Path({str(root)!r}), Path({str(out)!r}), LocalExecutor(1), progress=False)
        """)
        env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
        proc = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, env=env, start_new_session=True)
        deadline = time.monotonic() + 60
        while len(read_verdicts(vd)) < 3 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        asked_before = dict(server.counts)
        done_before = {v.clip_id for v in read_verdicts(vd)}
        assert 3 <= len(done_before) < len(ids), "the run was killed part way"
        vlm_pipeline(server.base_url, vd, concurrency=1).run(root, out, LocalExecutor(1), progress=False)
    # no clip whose answer was stored is asked again; only the one request in flight at the kill is repeated
    assert all(server.counts[c] == 1 for c in done_before), dict(server.counts)
    assert sum(server.counts[c] - 1 for c in ids) <= 1 and all(server.counts[c] >= 1 for c in ids)
    assert all(asked_before.get(c, 0) == 1 for c in done_before)
    assert len(ShardReader(out, "clips")) == len(ids)


def test_a_shard_a_kill_cut_short_is_swept_and_a_failed_compaction_leaves_nothing(plain_ingest, tmp_path, monkeypatch):
    # a kill between writing a verdict shard and renaming it left its temporary file (seen in a kill storm)
    root, ids = plain_ingest
    vd = tmp_path / "verdicts"
    vd.mkdir()
    stale = vd / ".part-00_vlm_filter-0123456789ab.parquet.4242-0123456789ab.tmp"
    stale.write_bytes(b"PAR1 cut short")
    with FakeVLM() as server:
        vlm_pipeline(server.base_url, vd).run(root, tmp_path / "run", LocalExecutor(1), progress=False)
    assert not stale.exists() and [p.name for p in vd.iterdir() if p.name.startswith(".")] == []
    assert {v.clip_id for v in read_verdicts(vd)} == set(ids)
    # a compaction that fails part way keeps its journal and leaves no temporary file behind
    from mobjaverse_pipelines.vlm import store as store_mod

    s = store_mod.VerdictStore(tmp_path / "v2", writer="w")
    s.add(next(iter(read_verdicts(vd))))

    def fail(tmp, final, durable=True):
        raise OSError("disk full")

    monkeypatch.setattr(store_mod, "commit", fail)
    with pytest.raises(OSError, match="disk full"):
        s.compact()
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "v2").iterdir()) == ["journal"]
    assert len(read_verdicts(tmp_path / "v2")) == 1


def test_categories_take_metadata_then_vlm_then_heuristic():
    from mobjaverse_pipelines.stages.categories import Categories

    stage = Categories()
    base = synthetic.make_clip(0, num_joints=9, num_frames=5, seed=1)
    vlm = {"label": "dynamic_meaningful", "category": "octopod", "judge": "openai", "model": "m", "confidence": 0.8}
    given = stage.transform(base.replace(meta_update={"category": "avian", "vlm": vlm}))[0]
    assert (given.meta["category"], given.meta["category_source"], given.meta["category_inferred"]) == (
        "avian",
        "metadata",
        False,
    )
    out, reason, message, metrics = stage.transform(base.replace(meta_update={"vlm": vlm}))
    assert (out.meta["category"], out.meta["category_source"], reason) == ("octopod", "vlm", "category_vlm")
    assert "openai" in message and metrics["confidence"] == 0.8 and metrics["rig_votes_octopod"] == 0.8
    offline = {**vlm, "category": None, "judge": "offline"}  # the offline judge names no category
    h = stage.transform(base.replace(meta_update={"vlm": offline}))[0]
    assert h.meta["category_source"] == "heuristic" and h.meta["category"] != "octopod"
    assert Categories(use_vlm=False).transform(base.replace(meta_update={"vlm": vlm}))[0].meta["category_source"] == (
        "heuristic"
    )

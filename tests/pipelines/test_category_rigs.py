"""One category per rig: the decision from all the clips of a rig, through the pipeline command and as a unit.

A rig is an asset and its skeleton. Its clips (walking, sitting, lying down, crawling) must all carry one label,
decided from the poses in which the rig stands and its rest pose; check_scale judges the rig once and writes
its finding to every clip of it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from mobjaverse import records
from mobjaverse.data import Motion, Skeleton
from mobjaverse.shards import ShardReader, ShardWriter, shard_files
from mobjaverse.synthetic.creatures import RIG_FAMILIES, make_rig
from mobjaverse_pipelines.category_eval import curate_clip, prefix_stages, write_corpus
from mobjaverse_pipelines.stages.categories import Categories, infer_category, rig_groups, skeleton_features

from ..conftest import REPO, asset

#: the curation stages that matter here (previews and the VLM judge's renders are left out for time)
STAGES = [
    "validate_tree",
    "prune_zero_weight_leaves",
    "collapse_pseudo_roots",
    "merge_static_frames",
    "standardise",
    "categories",
    "check_scale",
    "dedupe",
    "split",
    "stats",
]


def run_pipeline(src: Path, out: Path, config: Path, workers: int = 2) -> None:
    cmd = [sys.executable, "-m", "mobjaverse_pipelines", "run", "--input", str(src), "--output", str(out)]
    r = subprocess.run(
        [*cmd, "--config", str(config), "--workers", str(workers), "-q"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]


def table(folder: Path, name: str, columns=None) -> list[dict]:
    return [r for f in shard_files(folder, name) for r in pq.read_table(f, columns=columns).to_pylist()]


def final_clips(out: Path) -> list[dict]:
    return table(out, "clips", ["clip_id", "asset_id", "clip_name", "category", "category_source"])


def decisions(out: Path, stage: str) -> list[dict]:
    return [r for r in table(out, "decisions") if r["stage"] == stage]


def scaled(clips, factor: float, asset_id: str):
    """The clips of a rig with its skeleton and motion ``factor`` times larger, as another asset."""
    out = []
    for c in clips:
        s, m = c.skeleton, c.motion
        out.append(
            c.replace(
                clip_id=f"{asset_id}/{c.clip_id.split('/')[1]}",
                asset_id=asset_id,
                skeleton=Skeleton(s.parents, s.rest_rotations, s.rest_positions * factor, s.joint_names),
                motion=Motion(m.fps, m.rotations, m.offsets * factor),
            )
        )
    return out


@pytest.fixture(scope="module")
def corpus_run(tmp_path_factory):
    """The generated corpus (one rig of every family, the one-clip creatures, a humanoid robot 100x too large)
    curated by ``python -m mobjaverse_pipelines run``."""
    root = tmp_path_factory.mktemp("rigs")
    giant = scaled(make_rig("humanoid_robot", 5), 100.0, "rig_humanoid_robot_giant")  # not a duplicate of seed 0
    expected = write_corpus(root / "ingest", ["tuning"], per_family=1, extra=[(giant, "biped")])
    config = root / "curate.yaml"
    config.write_text(json.dumps({"stages": STAGES}))
    run_pipeline(root / "ingest", root / "out", config)
    return root, expected


def test_every_rig_of_the_generated_corpus_has_one_label_and_the_right_one(corpus_run):
    root, expected = corpus_run
    by_asset = defaultdict(set)
    clips = final_clips(root / "out")
    for r in clips:
        by_asset[r["asset_id"]].add(r["category"])
    assert set(by_asset) == set(expected)  # every rig reached the end
    assert {a: len(v) for a, v in by_asset.items() if len(v) != 1} == {}
    wrong = {a: (v, expected[a]) for a, v in by_asset.items() if v != {expected[a]}}
    assert wrong == {}


def test_humanoid_robot_with_13_varied_clips_is_biped_in_all(corpus_run):
    root, _ = corpus_run
    robot = [r for r in final_clips(root / "out") if r["asset_id"] == "rig_humanoid_robot_00000"]
    names = {r["clip_name"] for r in robot}
    assert len(robot) == 13 and {"lie_down", "sit_down", "crawl", "death_fall", "jump", "dance"} <= names
    assert {r["category"] for r in robot} == {"biped"}
    assert ShardReader(root / "ingest").clip("rig_humanoid_robot_00000/0000").skeleton.num_joints == 43


def test_decision_rows_say_what_decided(corpus_run):
    root, _ = corpus_run
    cat_dir = next(d for d in sorted((root / "out").iterdir()) if d.name.endswith("_categories"))
    rows = [r for r in decisions(root / "out", "categories") if r["item_id"].startswith("rig_humanoid_robot_00000/")]
    assert len(rows) == 13 and {r["reason"] for r in rows} == {"category_inferred"}
    lying = next(r for r in rows if r["item_id"].endswith("/0005"))  # lie_down
    metrics = dict(lying["metrics"])
    assert metrics["rig_clips"] == 13 and metrics["rig_votes_biped"] >= 10 and "clip_legs" in metrics
    assert "rig rig_humanoid_robot_00000 (13 clips)" in lying["message"] and "decided by" in lying["message"]
    plan = json.loads((cat_dir / "_plan.json").read_text())
    rig = next(r for r in plan["rigs"] if r["rig"] == "rig_humanoid_robot_00000")
    assert rig["label"] == "biped" and rig["clips"] == 13 and rig["decided_by"].startswith("rig_humanoid_robot_00000/")


def test_check_scale_flags_every_clip_of_a_mis_scaled_rig(corpus_run):
    root, _ = corpus_run
    rows = decisions(root / "out", "check_scale")
    giant = [r for r in rows if r["item_id"].startswith("rig_humanoid_robot_giant/")]
    assert len(giant) == 13 and {r["reason"] for r in giant} == {"implausible_scale"}
    assert all("a biped 1" in r["message"] and "m tall" in r["message"] for r in giant)
    assert not [r for r in rows if r["item_id"].startswith("rig_humanoid_robot_00000/")]  # the right size: silent


def test_report_counts_labels_per_rig(corpus_run):
    root, expected = corpus_run
    rep = json.loads((root / "out" / "report" / "report.json").read_text())["categories_by_rig"]
    assert rep["rigs"] == len(expected) and rep["rigs_with_several_labels"] == 0
    assert rep["per_category"]["biped"]["rigs"] == sum(1 for v in expected.values() if v == "biped")
    md = (root / "out" / "report" / "report.md").read_text()
    assert f"One label per rig (an asset and its skeleton): {len(expected)} rigs." in md
    assert "| category | rigs | clips |" in md


def test_shared_fox_and_greenman_one_label_and_every_fox_clip_flagged(tmp_path):
    fox, greenman = asset("gltf/Fox.glb"), asset("gltf/greenman.glb")
    ingest = [sys.executable, "-m", "mobjaverse.cli", "ingest", str(fox), str(greenman), "--out", str(tmp_path / "i")]
    r = subprocess.run([*ingest, "-q"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    config = tmp_path / "curate.yaml"
    config.write_text(json.dumps({"stages": STAGES}))
    run_pipeline(tmp_path / "i", tmp_path / "o", config, workers=1)
    clips = final_clips(tmp_path / "o")
    src = {r["clip_id"]: r["source_path"] for r in table(tmp_path / "i", "clips", ["clip_id", "source_path"])}
    labels = defaultdict(set)
    for c in clips:
        labels[Path(src[c["clip_id"]]).name].add(c["category"])
    assert labels == {"Fox.glb": {"quadruped"}, "greenman.glb": {"biped"}}
    fox_clips = {c["clip_id"] for c in clips if src[c["clip_id"]].endswith("Fox.glb")}
    flagged = {r["item_id"] for r in decisions(tmp_path / "o", "check_scale") if r["reason"] == "implausible_scale"}
    assert len(fox_clips) == 3 and flagged == fox_clips  # Survey, Walk and Run: the source is ~100x too large


# -- the decision as a unit ---------------------------------------------------------------------------------
def test_rig_groups_split_an_asset_only_where_it_holds_several_skeletons():
    """By topology: the rig hash of standardised clips of one skeleton differs with each clip's similarity."""
    names, codes = rig_groups(["b", "a", "b", "a", "c"], ["h1", "h2", "h1", "h3", "h4"])
    assert names == ["b", "a#h2", "a#h3", "c"]  # numbered by first clip
    assert codes.tolist() == [0, 1, 0, 2, 3]


def ev(label, stand=1.0, clip="x/0", given=None, vlm=None, conf=1.0):
    return {
        "clip_id": clip,
        "given": given,
        "vlm": vlm,
        "vlm_confidence": conf,
        "vlm_by": "j (m)",
        "label": label,
        "features": {"legs": 2.0},
        "stand_height": stand,
    }


REST_BIPED = {"label": "biped", "features": {}, "stand_height": 1.0}


def test_decide_votes_only_the_clips_that_stand():
    cat = Categories()
    clips = [ev("biped", 1.0, "r/0"), ev("octopod", 0.3, "r/1"), ev("aquatic", 0.2, "r/2"), ev("octopod", 0.4, "r/3")]
    rig = cat.decide("r", clips, REST_BIPED)
    assert rig["label"] == "biped" and rig["voters"] == 1 and rig["votes"] == {"biped": 2.0}
    assert rig["decided_by"] == "r/0"


def test_decide_ties_go_to_the_rest_pose_and_no_standing_clip_leaves_the_rest_pose():
    cat = Categories()
    rig = cat.decide("r", [ev("quadruped", 1.0, "r/0"), ev("quadruped", 1.0, "r/1")], REST_BIPED)
    assert rig["label"] == "quadruped"  # two clips outvote the rest pose
    rig = cat.decide("r", [ev("quadruped", 1.0, "r/0")], REST_BIPED)
    assert rig["label"] == "biped" and "tie" in rig["rule"]
    tall_rest = {**REST_BIPED, "stand_height": 5.0}
    rig = cat.decide("r", [ev("octopod", 1.0, "r/0")], tall_rest)
    assert rig["label"] == "biped" and rig["rule"] == "rest pose: no clip stands" and rig["decided_by"] == "rest_pose"


def test_decide_metadata_then_vlm_per_rig():
    cat = Categories()
    clips = [ev("biped", given="avian", clip="r/0"), ev("biped", clip="r/1"), ev("biped", given="avian", clip="r/2")]
    rig = cat.decide("r", clips, REST_BIPED)
    assert (rig["label"], rig["source"], rig["decided_by"]) == ("avian", "metadata", "r/0")
    clips = [ev("biped", vlm="octopod", conf=0.9, clip="r/0"), ev("biped", vlm="spider", clip="r/1")]
    clips += [ev("biped", vlm="hexapod", conf=0.4, clip="r/2"), ev("biped", vlm="hexapod", conf=0.3, clip="r/3")]
    clips[1]["vlm"] = None  # a label outside the eight never reaches the evidence
    rig = cat.decide("r", clips, REST_BIPED)
    assert (rig["label"], rig["source"]) == ("octopod", "vlm") and rig["confidence"] == pytest.approx(0.3)
    assert Categories(use_vlm=False).decide("r", clips, REST_BIPED)["source"] == "heuristic"


def test_each_clip_of_the_robot_is_judged_standing_where_the_whole_clip_is_not():
    """The poses a clip stands in decide its own label: lying down, sitting, crawling and falling clips of a
    43-joint robot each come out biped on their own, where the features of all their frames do not."""
    stages, cat = prefix_stages()
    clips = [curate_clip(c, stages)[0] for c in make_rig("humanoid_robot", 1)]
    assert {cat.infer(c)[0] for c in clips} == {"biped"}
    whole = {c.clip_name: infer_category(skeleton_features(c)) for c in clips}
    assert set(whole.values()) != {"biped"}  # what the features of every frame say


def test_mocap_skeletons_in_any_unit_are_biped():
    stages, cat = prefix_stages()
    joints = set()
    for seed in range(3):
        clips = [curate_clip(c, stages)[0] for c in make_rig("mocap_human", seed)]
        joints.add(clips[0].skeleton.num_joints)
        rig = cat.decide("m", [cat.evidence(c) for c in clips], cat.rest_evidence(clips[0]))
        assert rig["label"] == "biped", (seed, rig)
    assert all(26 <= j <= 38 for j in joints)


def test_the_plan_is_deterministic_and_labels_every_clip_of_a_rig(tmp_path):
    from mobjaverse_pipelines.base import DatasetView, TaskContext

    clips = make_rig("tailed_humanoid", 2) + make_rig("hexapod_robot", 1)
    w = ShardWriter(tmp_path / "in", "clips", prefix="part", max_row_group_rows=4)
    stages, _ = prefix_stages()
    for c in clips:
        w.write(records.clip_to_row(curate_clip(c, stages)[0]))
    w.close()
    ctx = TaskContext(tmp_path / "in", tmp_path, tmp_path, tmp_path / "in")
    plans = [Categories().plan(DatasetView(ctx)) for _ in range(2)]
    assert json.dumps(plans[0], sort_keys=True) == json.dumps(plans[1], sort_keys=True)
    assert [r["label"] for r in plans[0]["rigs"]] == [RIG_FAMILIES["tailed_humanoid"][1], "hexapod"]
    assert len(plans[0]["clips"]) == len(clips)


def test_published_card_states_labels_per_rig(corpus_run, tmp_path):
    root, expected = corpus_run
    cmd = [sys.executable, "-m", "mobjaverse.cli", "publish", str(root / "out"), "--out", str(tmp_path / "hub")]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    card = (tmp_path / "hub" / "README.md").read_text()
    assert f"One label per rig (an asset and its skeleton): {len(expected)} rigs." in card
    bipeds = sum(1 for v in expected.values() if v == "biped")
    assert any(line.startswith(f"| biped | {bipeds} |") for line in card.splitlines())


def test_apply_gives_a_metadata_rig_label_to_every_clip():
    cat = Categories()
    a, b = make_rig("quadruped", 0)[:2]
    a = a.replace(meta_update={"category": "quadruped"})
    evs = [cat.evidence(a), cat.evidence(b)]
    rig = cat.decide("r", evs, cat.rest_evidence(a))
    from mobjaverse_pipelines.stages.categories import _clip_row

    cat.prepare({"rigs": [rig], "clips": {e["clip_id"]: _clip_row(0, e, rig) for e in evs}})
    kept = cat.apply(a)[0]
    assert (kept.meta["category"], kept.meta["category_inferred"], kept.meta["category_source"]) == (
        "quadruped",
        False,
        "metadata",
    )
    out, reason, message, metrics = cat.apply(b)
    assert (out.meta["category"], out.meta["category_source"], reason) == ("quadruped", "metadata", "category_rig")
    assert f"decided by {a.clip_id}" in message and metrics["rig_clips"] == 2


def test_every_rig_of_the_shared_assets_has_one_label(assets_dir, tmp_path):
    """All the shared assets, ingested with ``mobjaverse ingest`` and curated: every rig one label, the labelled
    one (``pipelines/data/category_labels.csv``)."""
    from mobjaverse_pipelines.category_eval import read_labels

    ingest = [sys.executable, "-m", "mobjaverse.cli", "ingest", str(assets_dir), "--out", str(tmp_path / "i")]
    r = subprocess.run([*ingest, "--workers", "1", "-q"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    config = tmp_path / "curate.yaml"
    config.write_text(json.dumps({"stages": STAGES}))
    run_pipeline(tmp_path / "i", tmp_path / "o", config, workers=1)
    src = {r["clip_id"]: r["source_path"] for r in table(tmp_path / "i", "clips", ["clip_id", "source_path"])}
    expected = {s.split(":", 1)[1]: e for s, e, _ in read_labels() if s.startswith("shared:")}
    labels, files = defaultdict(set), {}
    for c in final_clips(tmp_path / "o"):
        labels[c["asset_id"]].add(c["category"])
        path = src[c["clip_id"]].replace("\\", "/")  # as given to ingest: relative to the folder
        files[c["asset_id"]] = path.split("assets/", 1)[1] if "assets/" in path else path
    assert len(labels) >= 15
    assert {a: v for a, v in labels.items() if len(v) != 1} == {}
    assert {files[a]: v for a, v in labels.items() if v != {expected[files[a]]}} == {}

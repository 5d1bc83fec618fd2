"""The category heuristic on the hand-labelled set: generated creatures always, shared assets when present."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from mobjaverse import quat
from mobjaverse.data import Motion
from mobjaverse.ingest import ingest
from mobjaverse.synthetic.creatures import CREATURES, make_creature
from mobjaverse_pipelines.category_eval import (
    LABELS,
    accuracy,
    consistency,
    curate_clip,
    evaluate,
    format_report,
    prefix_stages,
    read_labels,
    summary,
)

log = logging.getLogger(__name__)


def test_labels_table_covers_every_creature_and_category():
    rows = read_labels(LABELS)
    sources = {s for s, _, _ in rows}
    assert {f"generated:{n}" for n in CREATURES} <= sources
    assert {e for _, e, _ in rows} == {
        "aquatic",
        "avian",
        "biped",
        "hexapod",
        "octopod",
        "others",
        "quadruped",
        "serpentine",
    }
    assert all(why for _, _, why in rows)


@pytest.mark.parametrize("name", sorted(CREATURES))
def test_generated_creature_gets_its_label(name):
    stages, cat = prefix_stages()
    clip, dropped = curate_clip(make_creature(name), stages)
    assert dropped is None, f"{name} dropped by curation: {dropped}"
    label, feats = cat.infer(clip)
    assert label == CREATURES[name][1], (name, feats)


def test_labels_do_not_depend_on_joint_names():
    stages, cat = prefix_stages()
    clip, _ = curate_clip(make_creature("humanoid_robot"), stages)
    anonymous = clip.replace(
        skeleton=clip.skeleton.__class__(
            clip.skeleton.parents, clip.skeleton.rest_rotations, clip.skeleton.rest_positions, None
        )
    )
    assert cat.infer(anonymous)[0] == cat.infer(clip)[0] == "biped"


def test_first_frame_alone_does_not_decide():
    """A biped that starts with one knee raised: contacts over the whole clip still find both legs."""
    stages, cat = prefix_stages()
    clip = make_creature("human_t_pose")
    hip = clip.skeleton.joint_names.index("LLeg0")
    rot = np.array(clip.motion.rotations)
    rot[:6, hip] = quat.from_axis_angle(np.array([1.0, 0, 0]), np.array(-1.3))  # thigh forward and up
    clip = clip.replace(motion=Motion(clip.motion.fps, rot, clip.motion.offsets))
    clip, _ = curate_clip(clip, stages)
    assert cat.infer(clip)[1]["legs"] == 2
    first = clip.replace(motion=Motion(clip.motion.fps, clip.motion.rotations[:1], clip.motion.offsets[:1]))
    assert cat.infer(first)[1]["legs"] == 1  # what a first-frame rule would see


def test_confusion_matrix_on_shared_assets(assets_dir, tmp_path):
    ingest([assets_dir], tmp_path / "ingest", workers=1, progress=False)
    results = evaluate(tmp_path / "ingest", parts=("labelled",))
    report = format_report(results)
    log.info("category confusion matrix:\n%s", report)
    print(report)  # the matrix in the test output (pytest -s)
    shared = [r for r in results if r.source.startswith("shared:")]
    assert len(shared) >= 25
    right, n = accuracy(results)
    assert right >= 0.85 * n, report
    assert all(r.label == "biped" for r in results if r.expected == "biped"), report
    assert consistency(results) == (n, n), report
    fox = next(r for r in shared if r.source == "shared:gltf/Fox.glb")
    assert fox.clip_labels == ["quadruped"] * 3 and fox.decision["clips"] == 3


def test_per_rig_accuracy_and_consistency_on_tuning_and_held_out_rigs():
    """The evaluation prints both parts; every rig's clips carry one label in both. The held-out rigs were drawn
    from a seed tuning never read: the bar for them is lower (docs/categories.md reports the measurement)."""
    results = evaluate(parts=("tuning", "held_out"))
    report = format_report(results)
    print(report)
    for part, bar in (("tuning", 1.0), ("held_out", 0.8)):
        rs = [r for r in results if r.part == part]
        s = summary(rs)
        assert s["rigs"] == 36 and s["clips"] > 300
        assert s["consistency"] == 1.0, report
        assert s["accuracy"] >= bar, report
        assert f"| {part} | {s['rigs']} | {s['clips']} |" in report
    robots = [r for r in results if r.source.startswith("rig:humanoid_robot:")]
    assert len(robots) == 8 and all(r.clip_labels == ["biped"] * 13 for r in robots)
    tuning = {r.source for r in results if r.part == "tuning"}
    assert tuning.isdisjoint({r.source for r in results if r.part == "held_out"})


def test_evaluation_command_prints_both_parts(tmp_path):
    import subprocess
    import sys

    from ..conftest import REPO

    cmd = [sys.executable, "-m", "mobjaverse_pipelines.category_eval", "--parts", "labelled,held_out"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| labelled |" in r.stdout and "| held_out |" in r.stdout and "label consistency" in r.stdout

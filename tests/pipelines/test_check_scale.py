"""Scale plausibility warnings and unit overrides: every guessed unit can be found and overridden."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from mobjaverse.cli import main as mobjaverse_main
from mobjaverse.data import Motion, Skeleton
from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.creatures import make_creature
from mobjaverse.units import parse_unit_overrides, unit_override
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
from mobjaverse_pipelines.category_eval import curate_clip, prefix_stages
from mobjaverse_pipelines.stages.check_scale import CheckScale, rest_sizes_m

from ..conftest import asset


def curated(clip):
    stages, cat = prefix_stages()
    out, dropped = curate_clip(clip, stages)
    assert dropped is None
    label, _ = cat.infer(out)
    return out.replace(meta_update={"category": label})


def scaled(clip, s: float):
    sk = clip.skeleton
    m = clip.motion
    return clip.replace(
        skeleton=Skeleton(sk.parents, sk.rest_rotations, sk.rest_positions * s, sk.joint_names),
        motion=Motion(m.fps, m.rotations, m.offsets * s),
    )


def test_rest_sizes_undo_standardisation():
    human = make_creature("human_t_pose")
    out = curated(human)
    height, bones = rest_sizes_m(out)
    assert height == pytest.approx(np.ptp(human.skeleton.rest_positions[:, 1]), rel=1e-4)
    assert out.meta["standardise"]["scale"] != 1.0


@pytest.mark.parametrize(
    "factor,reason",
    [(1.0, None), (100.0, "implausible_scale"), (0.01, "implausible_scale"), (1e-4, "implausible_scale")],
)
def test_biped_height_and_bone_lengths(factor, reason):
    clip = curated(scaled(make_creature("human_t_pose"), factor))
    out, dec = CheckScale().process(clip)
    assert out is clip
    assert (dec.reason if dec else None) == reason
    if dec:
        assert dec.kept and not dec.changed and ("m tall" in dec.message or "mm long" in dec.message)


def test_guessed_units_are_reported_with_evidence():
    clip = curated(make_creature("dog")).replace(
        meta_update={
            "units_auto": True,
            "units": "cm",
            "units_evidence": {
                "rule": "skeleton_size: largest rest side 120 file units, below 800 means cm",
                "height_m_if": {"m": 60.0},
            },
        }
    )
    _, dec = CheckScale().process(clip)
    assert dec.reason == "units_guessed" and "skeleton_size" in dec.message
    assert dec.metrics["height_m_if_m"] == 60.0


def test_unit_override_rules():
    rules = parse_unit_overrides(["mocap/cmu/*.bvh=cmu", "*.bvh=cm"])
    assert unit_override("mocap/cmu/01_01.bvh", rules) == "cmu"
    assert unit_override("other/walk.bvh", rules) == "cm"
    assert unit_override("other/walk.glb", rules) is None
    for bad in ("*.bvh", "*.bvh=furlong", "=cm"):
        with pytest.raises(ValueError, match="units override"):
            parse_unit_overrides([bad])


def test_cmu_units_found_then_overridden(tmp_path):
    bvh = asset("bvh/01_01.bvh")
    assert mobjaverse_main(["ingest", str(bvh), "--out", str(tmp_path / "auto"), "-q"]) == 0
    assert mobjaverse_main(["ingest", str(bvh), "--out", str(tmp_path / "cm"), "-q", "--units", "*01_01.bvh=cm"]) == 0
    auto = ShardReader(tmp_path / "auto").clip(0)
    given = ShardReader(tmp_path / "cm").clip(0)
    assert auto.meta["units"] == "cmu" and auto.meta["units_auto"]
    assert given.meta["units"] == "cm" and not given.meta["units_auto"]
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    found = {}
    for name in ("auto", "cm"):
        p.run(tmp_path / name, tmp_path / f"{name}_curated", LocalExecutor(1), progress=False)
        files = sorted((tmp_path / f"{name}_curated").rglob("*.parquet"))
        rows = [r for f in files if "decisions" in f.parts for r in pq.read_table(f).to_pylist()]
        found[name] = {r["reason"]: r for r in rows if r["stage"] == "check_scale"}
    assert set(found["auto"]) == {"units_guessed"} and "cmu_skeleton" in found["auto"]["units_guessed"]["message"]
    assert set(found["cm"]) == {"implausible_scale"}  # a 0.26 m person: the wrong override is caught too
    assert "0.257 m tall" in found["cm"]["implausible_scale"]["message"]
    json.dumps(found["cm"]["implausible_scale"]["metrics"])

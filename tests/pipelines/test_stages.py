"""Each curation stage on generated clips: drops with the right reason, changes that keep what they must."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse import quat, records, synthetic
from mobjaverse.data import Clip, InvalidData, Motion, Provenance, Skeleton
from mobjaverse.rig import unstandardise
from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.defects import add_pseudo_roots, add_zero_weight_leaves, hold_frames
from mobjaverse_pipelines.base import Drop
from mobjaverse_pipelines.rig import source_joints
from mobjaverse_pipelines.stages.categories import Categories, infer_category, skeleton_features
from mobjaverse_pipelines.stages.collapse import CollapsePseudoRoots
from mobjaverse_pipelines.stages.merge_static import MergeStaticFrames
from mobjaverse_pipelines.stages.prune import PruneZeroWeightLeaves
from mobjaverse_pipelines.stages.split import plan_split
from mobjaverse_pipelines.stages.standardise import Standardise
from mobjaverse_pipelines.stages.validate_tree import ValidateTree
from mobjaverse_schemas import CATEGORIES


def run(stage, clip_or_row):
    """One clip (or raw row) through a stage: (output clip or None, decision row or None)."""
    row = clip_or_row if isinstance(clip_or_row, dict) else records.clip_to_row(clip_or_row)
    out = stage.process_row(row)
    dec = stage.take_decisions()
    assert len(dec) <= 1
    return (None if out is None else records.row_to_clip(records.decode(out))), (dec[0] if dec else None)


def world_pos(clip: Clip) -> np.ndarray:
    return clip.world()[1]


# -- validate_tree ----------------------------------------------------------------------------------------
def test_validate_tree_reasons(ingest):
    root, kinds = ingest
    st = ValidateTree()
    expect = {
        "too_many_joints": "too_many_joints",
        "cycle": "cyclic_hierarchy",
        "two_roots": "multiple_roots",
        "nan": "non_finite",
        "garbage_quat": "not_unit_quaternion",
    }
    reader = ShardReader(root, "clips")
    for batch in reader.iter_batches():
        for raw in batch.to_pylist():
            kind = kinds[raw["clip_id"]]
            out, dec = run(st, raw)
            if kind in expect:
                assert out is None and dec["reason"] == expect[kind] and not dec["kept"], kind
            elif kind == "drift":
                assert out is not None and dec["reason"] == "renormalised_quaternions" and dec["changed"]
                n = np.linalg.norm(out.motion.rotations.astype(np.float64), axis=-1)
                assert np.abs(n - 1).max() < 1e-6
                assert dict(dec["metrics"])["max_norm_drift"] > 3e-3
            else:
                assert out is not None and dec is None, kind
                assert out.meta["source_joints"] == list(range(out.skeleton.num_joints))


def test_validate_sees_raw_values():
    """A drift the data model would refuse (above its 1e-3) is renormalised by the stage, not lost."""
    row = records.clip_to_row(synthetic.make_clip(3, num_joints=6, num_frames=10))
    r = records.decode_array(row, "rotations") * np.float32(1.005)
    row["rotations"] = r.astype("<f4").tobytes()
    with pytest.raises(InvalidData, match="not_unit_quaternion"):
        records.row_to_clip(records.decode(row))
    out, dec = run(ValidateTree(), row)
    assert out is not None and dec["reason"] == "renormalised_quaternions"
    out, dec = run(ValidateTree(unit_tolerance=1e-3), row)
    assert out is None and dec["reason"] == "not_unit_quaternion"


def test_validate_joint_window():
    clip = synthetic.make_clip(0, num_joints=16, num_frames=5)
    assert run(ValidateTree(max_joints=10), clip)[1]["reason"] == "too_many_joints"
    assert run(ValidateTree(min_joints=20, max_joints=30), clip)[1]["reason"] == "too_few_joints"
    one = synthetic.make_clip(0, num_joints=1, num_frames=5)
    assert run(ValidateTree(), one)[1]["reason"] == "too_few_joints"


def test_validate_reorders_unsorted_tree():
    clip = synthetic.make_clip(5, num_joints=9, num_frames=7)
    perm = np.array([4, 0, 7, 2, 8, 1, 3, 6, 5])  # row position k holds original joint perm[k]
    inv = np.argsort(perm)
    row = records.clip_to_row(clip)
    row["parents"] = [-1 if clip.skeleton.parents[p] < 0 else int(inv[clip.skeleton.parents[p]]) for p in perm]
    for col in ("rest_positions", "rest_rotations", "joint_skin_weight"):
        row[col] = np.ascontiguousarray(records.decode_array(row, col)[perm]).astype("<f4").tobytes()
    for col in ("rotations", "offsets"):
        row[col] = np.ascontiguousarray(records.decode_array(row, col)[:, perm]).astype("<f4").tobytes()
    out, dec = run(ValidateTree(), row)
    assert dec["reason"] == "reordered_joints"
    src = np.asarray(out.meta["source_joints"])  # index in the row
    np.testing.assert_allclose(world_pos(out), world_pos(clip)[:, perm[src]], atol=1e-5)


# -- prune_zero_weight_leaves -------------------------------------------------------------------------------
def test_prune_control_bones_keeps_world_motion():
    rng = np.random.default_rng(0)
    base = synthetic.make_clip(2, num_joints=10, num_frames=12)
    clip, _ = add_zero_weight_leaves(base, None, 3, rng, chain=2)
    assert clip.skeleton.num_joints == 16
    out, dec = run(PruneZeroWeightLeaves(), clip)
    assert dec["reason"] == "pruned_zero_weight_leaves" and dict(dec["metrics"])["removed"] == 6
    assert out.meta["source_joints"] == list(range(10))
    np.testing.assert_allclose(world_pos(out), world_pos(clip)[:, :10], atol=1e-5)
    np.testing.assert_array_equal(out.skeleton.parents, base.skeleton.parents)


def test_prune_keeps_weighted_subtrees():
    """A zero-weight joint with a weighted descendant stays; the zero-weight subtree goes whole."""
    parents = np.array([-1, 0, 1, 2, 0, 4, 5])
    skel = synthetic.random_skeleton(parents=parents, rng=np.random.default_rng(1))
    w = np.array([1, 0, 0, 2, 0, 0, 0], np.float32)  # 1, 2 unweighted but above 3; 4-5-6 a dead chain
    clip = Clip("a/0", "a", "x", skel, synthetic.random_motion(skel, 5), synthetic.make_clip(0).provenance, w)
    out, _ = run(PruneZeroWeightLeaves(), clip)
    assert out.meta["source_joints"] == [0, 1, 2, 3]
    only_root = clip.replace(joint_skin_weight=np.array([1, 0, 0, 0, 0, 0, 0], np.float32))
    assert run(PruneZeroWeightLeaves(), only_root)[1]["reason"] == "too_few_joints"


def _bvh_like(num_frames=20):
    """A skeleton-only clip whose leaves are end sites: constant (identity) local motion."""
    parents = np.array([-1, 0, 1, 2, 0, 4, 5])
    skel = synthetic.random_skeleton(parents=parents, rng=np.random.default_rng(2))
    m = synthetic.random_motion(skel, num_frames, np.random.default_rng(3))
    r, o = np.array(m.rotations), np.array(m.offsets)
    r[:, [3, 6]] = [1, 0, 0, 0]
    o[:, [3, 6]] = 0
    return synthetic.make_clip(0, skinned=False).replace(
        skeleton=skel, motion=Motion(30, r, o), joint_skin_weight=np.zeros(7, np.float32)
    )


def test_prune_no_skin_policies():
    clip = _bvh_like()
    out, dec = run(PruneZeroWeightLeaves(no_skin="keep_all"), clip)
    assert dec is None and out.skeleton.num_joints == 7
    out, dec = run(PruneZeroWeightLeaves(no_skin="prune_end_sites_only"), clip)
    assert dec["reason"] == "pruned_end_sites" and out.meta["source_joints"] == [0, 1, 2, 4, 5]
    np.testing.assert_allclose(world_pos(out), world_pos(clip)[:, [0, 1, 2, 4, 5]], atol=1e-5)
    assert run(PruneZeroWeightLeaves(no_skin="drop"), clip)[1]["reason"] == "no_skin"


# -- collapse_pseudo_roots ------------------------------------------------------------------------------------
def test_collapse_pseudo_roots_keeps_world_motion():
    base = synthetic.make_clip(4, num_joints=8, num_frames=15)
    clip, _ = add_pseudo_roots(base, None, 3, np.random.default_rng(0))
    out, dec = run(CollapsePseudoRoots(), clip)
    assert dec["reason"] == "collapsed_pseudo_roots" and dict(dec["metrics"])["removed"] == 3
    assert out.skeleton.num_joints == 8 and out.meta["source_joints"] == list(range(3, 11))
    # FK before and after agree for every kept joint (positions and orientations)
    m0, p0 = clip.world()
    m1, p1 = out.world()
    np.testing.assert_allclose(p1, p0[:, 3:], atol=1e-5)
    assert quat.angle_between(m1, m0[:, 3:]).max() < 1e-3
    np.testing.assert_array_equal(out.skeleton.parents, base.skeleton.parents)


def test_collapse_leaves_real_roots():
    clip = synthetic.make_clip(4, num_joints=8, num_frames=15)
    assert run(CollapsePseudoRoots(), clip)[1] is None  # moving, skinned root
    # a constant unskinned root with two children is not a pseudo-root either
    parents = np.array([-1, 0, 0, 2])
    skel = synthetic.random_skeleton(parents=parents)
    m = synthetic.random_motion(skel, 6, root_motion=False)
    r = np.array(m.rotations)
    r[:, 0] = [1, 0, 0, 0]
    c = clip.replace(skeleton=skel, motion=Motion(30, r, m.offsets), joint_skin_weight=np.array([0, 1, 1, 1.0]))
    assert run(CollapsePseudoRoots(), c)[1] is None
    # never below min_joints: a constant root over a single leaf stays
    two = c.replace(
        skeleton=Skeleton([-1, 0], skel.rest_rotations[:2], skel.rest_positions[:2]),
        motion=Motion(30, r[:, :2], m.offsets[:, :2]),
        joint_skin_weight=np.array([0, 1.0]),
    )
    assert run(CollapsePseudoRoots(), two)[1] is None


# -- merge_static_frames --------------------------------------------------------------------------------------
def test_merge_static_segment():
    clip = hold_frames(synthetic.make_clip(6, num_joints=8, num_frames=40), 10, 30)
    out, dec = run(MergeStaticFrames(), clip)
    assert dec["reason"] == "merged_static_frames"
    src = out.meta["source_frames"]
    assert list(src) == list(range(0, 11)) + list(range(30, 40))
    np.testing.assert_array_equal(out.motion.rotations, clip.motion.rotations[src])
    # a second merge composes with the recorded frames
    again = hold_frames(out, 0, 5)
    out2, _ = run(MergeStaticFrames(), again)
    assert list(out2.meta["source_frames"]) == [0] + list(src[5:])


def test_merge_static_drops_static_and_keeps_slow_drift():
    clip = synthetic.make_clip(6, num_joints=8, num_frames=40)
    out, dec = run(MergeStaticFrames(), hold_frames(clip, 0, 40))
    assert out is None and dec["reason"] == "static_motion"
    # a root drifting by 1/4 of the tolerance per frame: kept every few frames, not merged away
    skel = clip.skeleton
    t = 200
    o = np.zeros((t, skel.num_joints, 3), np.float32)
    o[:, 0, 0] = np.arange(t) * 0.25 * 2e-3 * skel.extent()
    drift = clip.replace(motion=Motion(30, quat.identity((t, skel.num_joints)), o))
    out, dec = run(MergeStaticFrames(), drift)
    assert out is not None and 40 <= out.motion.num_frames <= 60


# -- standardise ---------------------------------------------------------------------------------------------
def test_standardise_and_undo():
    clip = synthetic.make_clip(8, num_joints=12, num_frames=30)
    out, dec = run(Standardise(), clip)
    assert dec["reason"] == "standardised"
    p = world_pos(out)
    assert np.ptp(p.reshape(-1, 3), axis=0).max() == pytest.approx(1.0, abs=1e-5)
    assert p[..., 1].min() == pytest.approx(0.0, abs=1e-5)
    np.testing.assert_allclose(p[0, 0, [0, 2]], 0.0, atol=1e-5)
    std = out.meta["standardise"]
    if std["heading"] == "trajectory":
        travel = p[-1, 0] - p[0, 0]
        assert abs(travel[0]) < 1e-4 and travel[2] > 0
    back = unstandardise(out)
    assert "standardise" not in back.meta
    np.testing.assert_allclose(world_pos(back), world_pos(clip), atol=1e-4)
    np.testing.assert_allclose(back.skeleton.rest_positions, clip.skeleton.rest_positions, atol=1e-5)


def test_standardise_heading_trajectory_and_twice():
    clip = synthetic.make_clip(9, num_joints=6, num_frames=30)
    p = world_pos(clip)
    o = np.array(clip.motion.offsets)
    o[:, 0] += quat.rotate(
        quat.conj(clip.skeleton.rest_rotations[0]), np.outer(np.arange(30), [0.05, 0, -0.05])
    ).astype(np.float32)  # walks along (1, 0, -1)
    walker = clip.replace(motion=Motion(30, clip.motion.rotations, o))
    out, _ = run(Standardise(heading="trajectory"), walker)
    q = world_pos(out)
    travel = q[-1, 0] - q[0, 0]
    assert out.meta["standardise"]["heading"] == "trajectory" and abs(travel[0]) < 1e-4 and travel[2] > 0
    twice, _ = run(Standardise(heading="trajectory"), out)
    np.testing.assert_allclose(world_pos(twice), q, atol=1e-4)
    np.testing.assert_allclose(world_pos(unstandardise(twice)), world_pos(walker), atol=1e-4)
    assert p.shape == q.shape


# -- categories -----------------------------------------------------------------------------------------------
def creature(legs: int, leg_len: int = 3) -> Skeleton:
    """A horizontal spine at y = 1 with ``legs`` legs hanging to the ground in pairs, and a raised head."""
    parents, pos = [-1], [[0.0, 1.0, 0.0]]
    spine = [0]
    for k in range(1, 5):
        parents.append(spine[-1])
        spine.append(len(pos))
        pos.append([0.0, 1.0, 0.3 * k])
    for leg in range(legs):
        attach = spine[min(4, (leg // 2) * max(1, 4 // max(1, legs // 2)))]
        side = -0.2 if leg % 2 else 0.2
        prev = attach
        for s in range(1, leg_len + 1):
            parents.append(prev)
            prev = len(pos)
            pos.append([side, 1.0 - s / leg_len, pos[attach][2]])
    parents += [spine[-1], len(pos)]
    pos += [[0, 1.2, 1.4], [0, 1.4, 1.5]]
    return Skeleton(np.array(parents), quat.identity((len(parents),)), np.array(pos))


def posed(skel: Skeleton, frames: int = 4) -> Clip:
    """A clip that holds the rest pose of ``skel``."""
    j = skel.num_joints
    motion = Motion(30.0, quat.identity((frames, j)), np.zeros((frames, j, 3), np.float32))
    prov = Provenance("test://rig", "0" * 64, "synthetic")
    return Clip("rig/0000", "rig", "rest", skel, motion, prov, np.ones(j, np.float32), {})


@pytest.mark.parametrize("legs,expected", [(2, "biped"), (4, "quadruped"), (6, "hexapod"), (8, "octopod")])
def test_category_from_legs(legs, expected):
    f = skeleton_features(posed(creature(legs)))
    assert f["legs"] == legs
    assert infer_category(f) == expected


def test_category_chain_and_metadata():
    flat = np.stack([np.zeros(8), np.zeros(8), np.arange(8.0)], 1)
    chain = Skeleton(np.arange(-1, 7), quat.identity((8,)), flat)
    assert infer_category(skeleton_features(posed(chain))) == "serpentine"
    standing = Skeleton(np.arange(-1, 7), quat.identity((8,)), flat[:, [0, 2, 1]])
    assert infer_category(skeleton_features(posed(standing))) == "others"  # an upright chain is no snake
    clip = synthetic.make_clip(1, num_joints=8, category="avian")
    out, dec = run(Categories(), clip)
    assert dec is None and out.meta["category"] == "avian" and out.meta["category_inferred"] is False
    out, dec = run(Categories(), synthetic.make_clip(1, num_joints=8))
    assert dec["reason"] == "category_inferred" and out.meta["category_inferred"] is True
    out, dec = run(Categories(), synthetic.make_clip(1, num_joints=8).replace(meta={"category": "furniture"}))
    assert dec["reason"] == "category_unknown_label" and out.meta["category"] in CATEGORIES


# -- split ---------------------------------------------------------------------------------------------------
def _split_input(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    sizes = np.concatenate([[600], rng.integers(1, 30, 200)])  # one dominant topology, a long tail
    topo = [f"t{k:04d}" for k, s in enumerate(sizes) for _ in range(s)][:n]
    ids = [f"c{i:06d}" for i in range(len(topo))]
    return ids, topo


def test_split_protocol():
    ids, topo = _split_input()
    plan = plan_split(ids, topo, 0.05, seed=3)
    unseen = set(plan["val_unseen_topologies"])
    seen = set(plan["val_seen"])
    n_unseen = sum(t in unseen for t in topo)
    assert abs(n_unseen - 50) <= 1 and len(seen) == 50  # 5 % of 2000, evenly
    train_topos = {t for i, t in zip(ids, topo, strict=True) if t not in unseen and i not in seen}
    assert unseen.isdisjoint(train_topos)
    assert {t for i, t in zip(ids, topo, strict=True) if i in seen} <= train_topos  # seen topologies stay in train
    assert "t0000" not in unseen  # the dominant topology is never held out whole
    assert plan == plan_split(ids, topo, 0.05, seed=3)
    perm = np.random.default_rng(9).permutation(len(ids))
    assert plan == plan_split([ids[k] for k in perm], [topo[k] for k in perm], 0.05, seed=3)  # order-free
    assert plan != plan_split(ids, topo, 0.05, seed=4)


def test_drop_carries_metrics():
    d = Drop("x", "y", {"a": 1})
    assert d.reason == "x" and d.metrics == {"a": 1}
    assert source_joints(synthetic.make_clip(0, num_joints=3)).tolist() == [0, 1, 2]


def test_collapse_interior_unskinned_joint_keeps_world_motion():
    """An animated, unskinned, single-child joint inside a skinned tree goes; its child's motion is refit."""
    parents = np.array([-1, 0, 1, 2, 0, 4])
    skel = synthetic.random_skeleton(parents=parents, rng=np.random.default_rng(3))
    m = synthetic.random_motion(skel, 20, np.random.default_rng(4), elastic=0.01)
    w = np.array([1, 1, 0, 1, 1, 1], np.float32)  # joint 2 (child 3) deforms nothing
    clip = synthetic.make_clip(0).replace(skeleton=skel, motion=m, joint_skin_weight=w)
    out, dec = run(CollapsePseudoRoots(), clip)
    assert dec["reason"] == "collapsed_unskinned_chains" and out.meta["source_joints"] == [0, 1, 3, 4, 5]
    np.testing.assert_allclose(world_pos(out), world_pos(clip)[:, [0, 1, 3, 4, 5]], atol=1e-5)
    assert quat.angle_between(out.world()[0], clip.world()[0][:, [0, 1, 3, 4, 5]]).max() < 1e-3
    assert run(CollapsePseudoRoots(interior=False), clip)[1] is None
    bvh = clip.replace(joint_skin_weight=np.zeros(6, np.float32))  # no skin: interior joints are kept
    assert run(CollapsePseudoRoots(), bvh)[1] is None


def test_split_plan_from_arrow_columns_is_the_plan_from_lists():
    import pyarrow as pa

    ids, topo = _split_input()
    chunked = [pa.chunked_array([pa.array(v[a : a + 300]) for a in range(0, len(v), 300)]) for v in (ids, topo)]
    assert plan_split(*chunked, 0.05, seed=3) == plan_split(ids, topo, 0.05, seed=3)
    assert plan_split([], [], 0.05, seed=3)["clips"] == 0


def test_report_counts_match_whole_table_statistics():
    """The report's streaming counts: numpy's median from value counts, distinct values as sets count them."""
    from collections import Counter

    from mobjaverse_pipelines import report

    rng = np.random.default_rng(0)
    for n in (1, 2, 7, 100, 1001):
        values = rng.integers(1, 40, n).tolist()
        assert report._median(Counter(values), n) == float(np.median(values))
    d = report._Distinct()
    seen: set = set()
    for _ in range(40):
        batch = [None if k == 0 else f"t{k}" for k in rng.integers(0, 5000, 3000)]
        d.add(batch)
        seen |= set(batch)
    assert len(d) == len(seen)

"""From a curated clip back to its asset: skin remapping and the standardised mesh."""

from __future__ import annotations

import numpy as np
import pytest

from mobjaverse import kinematics, records, synthetic
from mobjaverse.data import Asset, Mesh, Skin
from mobjaverse.synthetic.defects import add_pseudo_roots, add_zero_weight_leaves
from mobjaverse_pipelines.rig import asset_for_clip, remap_skin, similarity_points, subset_clip
from mobjaverse_pipelines.stages.collapse import CollapsePseudoRoots
from mobjaverse_pipelines.stages.prune import PruneZeroWeightLeaves
from mobjaverse_pipelines.stages.standardise import Standardise


def lbs(asset: Asset, clip) -> np.ndarray:
    """``(T, N, 3)`` skinned vertices of ``asset`` posed by ``clip``."""
    s = clip.skeleton
    m, p = clip.world()
    mats = kinematics.skinning_matrices(s.rest_rotations, s.rest_positions, m, p)
    return np.stack(
        [kinematics.linear_blend_skin(asset.mesh.vertices, asset.skin.joints, asset.skin.weights, mt) for mt in mats]
    )


def through(stage, clip):
    out = stage.process_row(records.clip_to_row(clip))
    return records.row_to_clip(records.decode(out))


def test_remap_gives_removed_weight_to_nearest_kept_ancestor():
    skel = synthetic.random_skeleton(parents=np.array([-1, 0, 1, 2, 1]))
    verts = np.zeros((4, 3), np.float32)
    skin = Skin(np.array([[2, 3], [3, 4], [0, 1], [2, 2]]), np.array([[0.5, 0.5], [0.3, 0.7], [1, 0], [0.4, 0.6]]), 5)
    asset = Asset("a", skel, synthetic.make_clip(0).provenance, Mesh(verts, np.zeros((0, 3), np.int32)), skin)
    clip = synthetic.make_clip(0, parents=skel.parents)
    curated = subset_clip(clip, np.array([0, 1, 4]))  # joints 2 and 3 removed: their weight goes to joint 1
    new = remap_skin(asset, curated)
    dense = np.zeros((4, 3))
    np.add.at(dense, (np.repeat(np.arange(4), 2), new.joints.ravel()), new.weights.ravel())
    np.testing.assert_allclose(dense, [[0, 1, 0], [0, 0.3, 0.7], [1, 0, 0], [0, 1, 0]], atol=1e-6)
    assert new.num_joints == 3
    np.testing.assert_allclose(new.joint_weight, [1, 2.3, 0.7], atol=1e-6)


def test_curated_clip_skins_the_asset_like_the_original():
    """After pruning control bones and collapsing pseudo-roots, the remapped skin deforms the mesh identically."""
    rng = np.random.default_rng(5)
    clip = synthetic.make_clip(7, num_joints=9, num_frames=6)
    asset = synthetic.make_asset(clip)
    clip, asset = add_pseudo_roots(clip, asset, 2, rng)
    clip, asset = add_zero_weight_leaves(clip, asset, 2, rng)
    curated = through(CollapsePseudoRoots(), through(PruneZeroWeightLeaves(), clip))
    assert curated.skeleton.num_joints == 9 and curated.meta["source_joints"] == list(range(2, 11))
    view = asset_for_clip(asset, curated)
    np.testing.assert_allclose(view.skin.joint_weight, curated.joint_skin_weight, atol=1e-4)
    np.testing.assert_allclose(lbs(view, curated), lbs(asset, clip), atol=1e-4)


@pytest.mark.parametrize("bbox", ["joints", "mesh"])
def test_standardised_clip_skins_the_standardised_mesh(bbox, tmp_path):
    from mobjaverse.shards import write_table
    from mobjaverse_pipelines.base import TaskContext

    clip = synthetic.make_clip(11, num_joints=8, num_frames=10)
    asset = synthetic.make_asset(clip)
    write_table(tmp_path, "assets", [records.asset_to_row(asset)])
    st = Standardise(bbox=bbox)
    st.setup(TaskContext(tmp_path, tmp_path, tmp_path, tmp_path))
    out = through(st, clip)
    std = out.meta["standardise"]
    assert std["bbox"] == bbox
    view = asset_for_clip(asset, out)
    expected = similarity_points(lbs(asset, clip), std["scale"], np.asarray(std["rotation"]), std["translation"])
    got = lbs(view, out)
    np.testing.assert_allclose(got, expected, atol=1e-4)
    pts = got if bbox == "mesh" else out.world()[1]
    if bbox == "mesh":  # the box holds the skinned mesh (sampled vertices) and the joints
        pts = np.concatenate([got, out.world()[1]], axis=1)
    assert np.ptp(pts.reshape(-1, 3), axis=0).max() == pytest.approx(1.0, abs=1e-3)
    assert pts[..., 1].min() == pytest.approx(0.0, abs=1e-3)

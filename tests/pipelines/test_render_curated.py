"""A curated clip (joints pruned and collapsed, standardised) renders its ingested asset's mesh in the same pose."""

from __future__ import annotations

import numpy as np

from mobjaverse import records, synthetic
from mobjaverse.render import RenderOptions, get_backend, pose_clip, render_clip, render_geometry
from mobjaverse.synthetic.defects import add_pseudo_roots, add_zero_weight_leaves
from mobjaverse_pipelines.stages.collapse import CollapsePseudoRoots
from mobjaverse_pipelines.stages.prune import PruneZeroWeightLeaves
from mobjaverse_pipelines.stages.standardise import Standardise


def through(stage, clip):
    out = stage.process_row(records.clip_to_row(clip))
    return records.row_to_clip(records.decode(out))


def test_curated_clip_poses_the_ingested_mesh():
    rng = np.random.default_rng(0)
    clip = synthetic.make_clip(3, num_joints=9, num_frames=12, seed=2)
    asset = synthetic.make_asset(clip)
    clip, asset = add_pseudo_roots(clip, asset, 2, rng)
    clip, asset = add_zero_weight_leaves(clip, asset, 2, rng)
    curated = through(CollapsePseudoRoots(), through(PruneZeroWeightLeaves(), clip))
    assert curated.skeleton.num_joints < clip.skeleton.num_joints and "source_joints" in curated.meta
    # before standardisation the curated clip poses the mesh exactly where the ingested one does
    a, b = pose_clip(clip, asset, 4), pose_clip(curated, asset, 4)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-4 * clip.skeleton.extent())
    with get_backend("pyrender") as backend:
        opts = RenderOptions(views=2, frames=3, size=96, mask=True)
        ga, gb = pose_clip(clip, asset, 3), pose_clip(curated, asset, 3)
        gb.bounds_points = ga.bounds_points  # the removed joints widened the ingested clip's box: same cameras
        ra, rb = render_geometry(ga, opts, backend), render_geometry(gb, opts, backend)
        assert (ra.mask & rb.mask).sum() / (ra.mask | rb.mask).sum() > 0.995 and ra.mask.sum() > 100
        # standardised: the mesh moves with the clip (same silhouette shape from the re-fitted cameras)
        std = through(Standardise(), curated)
        rs = render_clip(std, asset, opts.replace(azimuth_deg=0), backend)
        assert rs.mask.sum() > 0.5 * rb.mask.sum()
    g = pose_clip(std, asset, 3)
    joints = g.joints.reshape(-1, 3)
    lo, hi = g.vertices.reshape(-1, 3).min(0), g.vertices.reshape(-1, 3).max(0)
    assert np.all(joints >= lo - 0.05) and np.all(joints <= hi + 0.05)  # the mesh surrounds the standardised rig

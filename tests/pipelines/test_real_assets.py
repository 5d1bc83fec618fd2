"""The pipeline on real assets (``../shared/assets``), and the control-bone leg rig."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from mobjaverse import quat, records, synthetic
from mobjaverse.data import Clip, Motion, Skeleton
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline, asset_for_clip
from mobjaverse_pipelines.rig import similarity_points
from mobjaverse_pipelines.stages.collapse import CollapsePseudoRoots
from mobjaverse_pipelines.stages.prune import PruneZeroWeightLeaves

from ..conftest import asset
from .test_rig import lbs

NATIVE = ["gltf/Fox.glb", "gltf/greenman.glb", "gltf/SimpleSkin.gltf", "blend/06_parent-inverse-anim.gltf"]


def through(stage, clip):
    out = stage.process_row(records.clip_to_row(clip))
    return None if out is None else records.row_to_clip(records.decode(out))


def leg_with_control_bones() -> Clip:
    """The structure of ``dae/leg-with-control-bones.dae``: a skinned leg under an armature node whose foot
    hangs from an unskinned IK control, plus unskinned controls (foot roll, IK target, toe control, pole)."""
    names = [
        "Armature",
        "Upper.Leg.L",
        "Lower.Leg.L",
        "Leg.Control.L",
        "Foot.L",
        "Toe.L",
        "Foot.Roll.L",
        "Leg.IK.L",
        "Toe.Control.L",
        "Leg.Pole.Target.L",
    ]
    parents = np.array([-1, 0, 1, 0, 3, 4, 3, 6, 3, 0])
    pos = np.array(
        [
            [0, 0, 0],
            [0, 2, 0],
            [0, 1, 0.1],
            [0, 0.1, -0.2],
            [0, 0.1, 0],
            [0, 0, 0.3],
            [0, 0, -0.3],
            [0, 0.1, 0],
            [0, 0, 0.3],
            [0, 1, 1],
        ],
        np.float64,
    )
    skel = Skeleton(parents, quat.identity((10,)), pos, names)
    m = synthetic.random_motion(skel, 30, np.random.default_rng(0), root_motion=False)
    r = np.array(m.rotations)
    r[:, 0] = quat.from_axis_angle(np.array([1.0, 0, 0]), np.array(-np.pi / 2))  # Z-up armature, constant
    w = np.array([0, 9, 9, 0, 5, 4, 0, 0, 0, 0], np.float32)
    return synthetic.make_clip(0).replace(skeleton=skel, motion=Motion(30, r, m.offsets), joint_skin_weight=w)


def _check_leg(clip: Clip) -> None:
    pruned = through(PruneZeroWeightLeaves(), clip)
    kept = [clip.skeleton.joint_names.index(n) for n in pruned.skeleton.joint_names]
    assert pruned.skeleton.joint_names == (
        "Armature",
        "Upper.Leg.L",
        "Lower.Leg.L",
        "Leg.Control.L",
        "Foot.L",
        "Toe.L",
    )
    out = through(CollapsePseudoRoots(), pruned)  # the IK control the foot hangs from carries no weight: it goes
    assert out.skeleton.joint_names == ("Armature", "Upper.Leg.L", "Lower.Leg.L", "Foot.L", "Toe.L")
    src = out.meta["source_joints"]
    assert [clip.skeleton.joint_names[k] for k in src] == list(out.skeleton.joint_names)
    scale = clip.skeleton.extent()
    np.testing.assert_allclose(out.world()[1], clip.world()[1][:, src], atol=1e-5 * scale)
    assert quat.angle_between(out.world()[0], clip.world()[0][:, src]).max() < 1e-3
    assert kept == [0, 1, 2, 3, 4, 5]


def test_leg_rig_prune_then_collapse():
    _check_leg(leg_with_control_bones())


def test_leg_with_control_bones_dae():
    from mobjaverse.readers import IngestError, read_file

    path = asset("dae/leg-with-control-bones.dae")
    try:
        result = read_file(path)
    except IngestError as e:
        try:  # the native Collada reader, where the extension table does not dispatch to it yet
            from mobjaverse.readers.collada import read_collada
        except ImportError:
            pytest.skip(
                f"no reader ingests {path.name} here ({e.reason}: {e}); the same structure is tested on a "
                "generated rig in test_leg_rig_prune_then_collapse"
            )
        result = read_collada(path, fps=30.0)
    _check_leg(result.clips[0])


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    from mobjaverse.ingest import IngestOptions, ingest

    files = [asset(p) for p in NATIVE]
    root = tmp_path_factory.mktemp("real")
    ingest(files, root / "ingest", workers=1, options=IngestOptions(fps=30.0), progress=False)
    Pipeline.from_yaml(DEFAULT_CONFIG).run(root / "ingest", root / "curated", LocalExecutor(1), progress=False)
    return root / "ingest", root / "curated"


def test_real_assets_every_clip_accounted_for(real_run):
    src, cur = real_run
    ins = set(ShardReader(src, "clips").read_column("clip_id").to_pylist())
    outs = ShardReader(cur, "clips")
    kept = set(outs.read_column("clip_id").to_pylist())
    dropped = {
        r["item_id"]: r["reason"]
        for f in shard_files(cur, "decisions")  # the run's one decisions table
        for r in pq.read_table(f).to_pylist()
        if not r["kept"]
    }
    assert kept | set(dropped) == ins and not kept & set(dropped)
    names = dict(zip(outs.read_column("clip_id").to_pylist(), outs.read_column("clip_name").to_pylist(), strict=True))
    assert {"Walk", "Run", "Survey", "1_idle", "2_move", "3_attack"} <= set(names.values())
    assert "0_pose" not in names.values()  # a held pose: static_motion
    assert set(outs.read_column("split").to_pylist()) <= {"train", "val_seen", "val_unseen"}
    assert (cur / "report" / "categories.png").stat().st_size > 1000


def test_real_curated_clip_skins_its_asset(real_run):
    """greenman: zero-weight leaves pruned, pseudo-root collapsed, frames merged, standardised; its remapped
    skin on the curated clip deforms the mesh as the ingested rig does, up to the stored similarity."""
    src, cur = real_run
    outs = ShardReader(cur, "clips")
    name = dict(zip(outs.read_column("clip_name").to_pylist(), outs.read_column("clip_id").to_pylist(), strict=True))
    curated = outs.clip(name["2_move"])
    original = ShardReader(src, "clips").clip(name["2_move"])
    a = ShardReader(src, "assets").asset(curated.asset_id)
    assert curated.skeleton.num_joints < original.skeleton.num_joints
    view = asset_for_clip(a, curated)
    std = curated.meta["standardise"]
    frames = np.asarray(curated.meta["source_frames"])
    posed = original.replace(motion=Motion(30, original.motion.rotations[frames], original.motion.offsets[frames]))
    expected = similarity_points(lbs(a, posed), std["scale"], np.asarray(std["rotation"]), std["translation"])
    np.testing.assert_allclose(lbs(view, curated), expected, atol=2e-3)

"""Zero-shot retargeting (the paper's Sec. 6.1): encode a clip of one skeleton, decode z on another.

The source clip gives z (the mean, no sampling) on its own skeleton; the target rig's skeleton (taken from a
clip or asset row) provides the decoder's structural queries. The result is a new clip on the target
skeleton: a clip-table row (written with :class:`mobjaverse.shards.ShardWriter`), a BVH and a glTF file.
"""

from __future__ import annotations

import hashlib
import logging
import os
from pathlib import Path

import numpy as np
import torch

from mobjaverse.data import Asset, Clip, Motion, Provenance, Skeleton
from mobjaverse.records import clip_to_row
from mobjaverse.shards import ShardWriter
from mobjaverse.topology import joint_depths

from . import rotations as R
from .cvae import GraphCVAE

log = logging.getLogger(__name__)


def clip_item(clip: Clip, skeleton: Skeleton | None = None) -> dict:
    """A :func:`mobjaverse.torch_data.collate` item of a whole clip.

    With ``skeleton``, the item carries that skeleton and a rest-pose motion of the clip's length instead.
    """
    s = skeleton or clip.skeleton
    t = clip.motion.num_frames
    ident = np.tile(np.array([1, 0, 0, 0], np.float32), (t, s.num_joints, 1))
    rot = clip.motion.rotations if skeleton is None else ident
    off = clip.motion.offsets if skeleton is None else np.zeros((t, s.num_joints, 3), np.float32)
    parents = s.parents.astype(np.int64)
    return {
        "rotations": rot,
        "offsets": off,
        "rest_rotations": s.rest_rotations,
        "rest_positions": s.rest_positions,
        "parents": parents,
        "depth": joint_depths(parents),
        "joint_skin_weight": np.zeros(s.num_joints, np.float32),
        "fps": clip.motion.fps,
        "start": 0,
        "window": t,
        "clip_id": clip.clip_id,
        "topology_hash": s.topology_hash,
    }


def find_clip(data: str | os.PathLike, key: str) -> Clip:
    """A clip of ``data`` by clip id, or by position when ``key`` is an integer (errors name the folder)."""
    from mobjaverse.writers.export import find_clip as find

    return find(data, key)


@torch.no_grad()
def retarget(model: GraphCVAE, source: Clip, target: Clip, ground: bool = True) -> Clip:
    """``source``'s motion on ``target``'s skeleton, as a new clip.

    ``ground``: lift each frame whose lowest joint is below the target's ground (the lowest joint of its rest
    pose, the floor the standardised rig stands on) by the difference, moving the root only (the model has no
    foot contact; a source's dip or a longer decoded leg would put the feet through the floor)."""
    from mobjaverse.torch_data import collate

    model.eval()
    src = collate([clip_item(source)])
    tgt = collate([clip_item(source, target.skeleton)])  # target skeleton, source frame count
    mu, _ = model.encode(src)  # (1, T, L, d)
    # the source's root motion (trajectory in rest extents, orientation about its rest) placed on the target's root
    out = model.decode(mu, tgt, src["frame_mask"], root=model.input_root(src))
    scale = out["scale"][:, None, None, None]
    rot = R.normalize(out["local_rot"].float())[0].numpy()  # (T, J, 4)
    off = (out["local_off"].float() * scale)[0].numpy()  # (T, J, 3) metres
    if ground:
        off = _above_ground(target.skeleton, rot, off)
    digest = hashlib.sha256(f"{source.clip_id}->{target.clip_id}".encode()).hexdigest()
    prov = Provenance(
        f"retarget://{source.clip_id}->{target.clip_id}",
        digest,
        "topocap_retarget",
        source.provenance.licence,
        source.motion.fps,
    )
    meta = {"retarget_source": source.clip_id, "retarget_target": target.clip_id}
    for k in ("category", "standardise", "unit_scale", "source_joints"):  # placement (exports), joint map (renders)
        if k in target.meta:
            meta[k] = target.meta[k]
    return Clip(
        f"{target.asset_id}/rt{digest[:8]}",
        target.asset_id,
        f"retarget_{source.clip_name}",
        target.skeleton,
        Motion(source.motion.fps, rot, off),
        prov,
        target.joint_skin_weight,
        meta,
    )


def _above_ground(skeleton: Skeleton, rot: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Offsets ``(T, J, 3)`` with the root raised (along +Y) in every frame whose lowest joint is below the rest
    pose's lowest joint."""
    from . import kinematics as K

    as_t = lambda x: torch.as_tensor(np.array(x, np.float32))[None]  # noqa: E731
    par = torch.as_tensor(skeleton.parents.astype(np.int64))[None]
    _, pos = K.forward_doubling(
        par, as_t(skeleton.rest_rotations), as_t(skeleton.rest_positions), as_t(rot), as_t(off)
    )
    floor = float(np.asarray(skeleton.rest_positions)[:, 1].min())
    lift = np.maximum(floor - pos[0, :, :, 1].numpy().min(1), 0.0)  # (T,)
    if not lift.any():
        return off
    up = np.zeros((len(lift), 3), np.float32)
    up[:, 1] = lift
    m = torch.as_tensor(np.array(skeleton.rest_rotations[0], np.float32))
    local = R.rotate(R.conj(m)[None], torch.as_tensor(up)).numpy()  # (T, 3) in the root's rest frame
    out = off.copy()
    out[:, 0] += local
    return out


def write_outputs(
    clip: Clip, out: str | os.PathLike, asset: Asset | None = None, units: str = "standardised"
) -> dict[str, Path]:
    """Write ``clip`` to ``out/clips/`` (a shard, as decoded), ``out/retarget.bvh`` and ``out/retarget.glb``.

    ``asset``: the target rig's asset on the clip's skeleton (:func:`mobjaverse.writers.export.clip_asset`),
    so the glTF holds its skinned mesh and material; the skeleton alone (as an armature) without it.
    ``units``: the space of the BVH and glTF files, as ``mobjaverse export --units`` takes it
    (:func:`mobjaverse.writers.export.in_units`; ``source`` puts the motion where the target's source had it;
    give the asset mapped onto the clip in the same space).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    with ShardWriter(out, "clips", prefix="retarget") as w:
        w.write(clip_to_row(clip))
    paths["clips"] = w.files[0]
    try:
        from mobjaverse.writers.bvh import write_bvh
        from mobjaverse.writers.export import in_units
        from mobjaverse.writers.gltf import write_gltf
    except ImportError as e:  # the writers are part of the builder; say clearly when they are absent
        log.warning("BVH/glTF writers unavailable (%s); wrote the clip row only", e)
        return paths
    placed, length_scale = in_units(clip, units)
    write_bvh(placed, out / "retarget.bvh", length_scale=length_scale)
    paths["bvh"] = out / "retarget.bvh"
    write_gltf(placed, out / "retarget.glb", asset=asset)
    paths["gltf"] = out / "retarget.glb"
    return paths
    write_bvh(clip, out / "retarget.bvh")
    paths["bvh"] = out / "retarget.bvh"
    write_gltf(clip, out / "retarget.glb", asset=asset)
    paths["gltf"] = out / "retarget.glb"
    return paths

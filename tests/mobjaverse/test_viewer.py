"""The GLB the in-page player plays: the project's glTF export, with the asset's mesh matched to the clip."""

from __future__ import annotations

import json
import struct

from mobjaverse import synthetic
from mobjaverse.viewer import STATIC_DIR, clip_glb


def _json_chunk(glb: bytes) -> dict:
    magic, version, length = struct.unpack_from("<4sII", glb)
    assert (magic, version, length) == (b"glTF", 2, len(glb))
    n, kind = struct.unpack_from("<II", glb, 12)
    assert kind == 0x4E4F534A
    return json.loads(glb[20 : 20 + n])


def test_clip_glb_with_and_without_mesh():
    clip = synthetic.make_clip(0, num_joints=6, num_frames=10, seed=0)
    asset = synthetic.make_asset(clip)
    doc = _json_chunk(clip_glb(clip, asset))
    assert len(doc["skins"][0]["joints"]) == 6 and doc["meshes"]
    assert len(doc["animations"][0]["channels"]) == 12
    bones = _json_chunk(clip_glb(clip))
    assert "meshes" not in bones and len(bones["nodes"]) == 6


def test_unmatched_asset_falls_back_to_bones():
    clip = synthetic.make_clip(0, num_joints=6, num_frames=10, seed=0)
    other = synthetic.make_asset(synthetic.make_clip(1, num_joints=9, num_frames=10, seed=0))
    assert "meshes" not in _json_chunk(clip_glb(clip, other))  # 9 joints, no source_joints to map them


def test_player_source_and_lock_file_are_in_the_package():
    root = STATIC_DIR.parent
    assert (root / "src" / "player.js").is_file()
    lock = json.loads((root / "package-lock.json").read_text())
    assert (
        lock["packages"]["node_modules/three"]["version"]
        == json.loads((root / "package.json").read_text())["dependencies"]["three"]
    )

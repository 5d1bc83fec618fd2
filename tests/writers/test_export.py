"""Exports that open as characters: glTF with skinned mesh, skin and material; BVH in m or cm; validator; Blender."""

from __future__ import annotations

import json
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import synthetic
from mobjaverse.cli import main
from mobjaverse.data import Asset, Mesh, TextureRef
from mobjaverse.readers.bvh import read_bvh
from mobjaverse.readers.gltf import read_gltf
from mobjaverse.rig import asset_for_clip, unstandardise
from mobjaverse.shards import ShardReader
from mobjaverse.writers.bvh import write_bvh
from mobjaverse.writers.export import clip_asset, export_clip
from mobjaverse.writers.gltf import write_gltf
from tests.interface_helpers import assert_valid_gltf
from tests.readers.blender_helpers import BLENDER

HERE = Path(__file__).parent


def _png(w: int = 4, h: int = 4) -> bytes:
    """A small valid RGB PNG."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    raw = b"".join(b"\0" + b"".join(bytes([(x * 60) % 256, (y * 60) % 256, 128]) for x in range(w)) for y in range(h))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def _textured_asset(clip):
    a = synthetic.make_asset(clip)
    n = len(a.mesh.vertices)
    uvs = np.stack([np.linspace(0, 1, n), np.linspace(1, 0, n)], axis=1)
    mesh = Mesh(a.mesh.vertices, a.mesh.faces, uvs, (TextureRef(data=_png(), mime="image/png", name="albedo"),))
    return Asset(a.asset_id, a.skeleton, a.provenance, mesh, a.skin)


def _blender_import(*paths: Path) -> list[dict]:
    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    res = subprocess.run(
        [str(BLENDER), str(HERE / "blender_import.py"), "--", *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_written_gltf_validates_with_and_without_mesh(tmp_path, suffix):
    clip = synthetic.make_clip(2, num_joints=9, num_frames=12, seed=3)
    plain = write_gltf(clip, tmp_path / f"skeleton{suffix}")
    meshed = write_gltf(clip, tmp_path / f"mesh{suffix}", asset=synthetic.make_asset(clip))
    textured = write_gltf(clip, tmp_path / f"textured{suffix}", asset=_textured_asset(clip))
    assert_valid_gltf(plain, meshed, textured)
    doc = json.loads(textured.read_text()) if suffix == ".gltf" else None
    if doc is not None:
        assert doc["images"][0]["mimeType"] == "image/png" and doc["materials"][0]["pbrMetallicRoughness"][
            "baseColorTexture"
        ] == {"index": 0, "texCoord": 0}
        assert doc["skins"][0]["joints"] == list(range(9))
    back = read_gltf(textured, sample_times=np.arange(12) / clip.motion.fps)
    np.testing.assert_allclose(back.clips[0].world()[1], clip.world()[1], atol=1e-5 * clip.skeleton.extent())
    assert back.assets[0].mesh.textures and back.assets[0].mesh.textures[0].data == _png()


@pytest.mark.blender
def test_blender_imports_an_armature_with_the_skinned_mesh(tmp_path):
    clip = synthetic.make_clip(1, num_joints=7, num_frames=10, seed=2)
    skel = write_gltf(clip, tmp_path / "skeleton.glb")
    char = write_gltf(clip, tmp_path / "character.glb", asset=_textured_asset(clip))
    got = {Path(r["path"]).name: r for r in _blender_import(skel, char)}
    for name in ("skeleton.glb", "character.glb"):
        r = got[name]
        assert r["armatures"] == 1 and r["bones"] == [7] and r["empties"] == 0, r
        assert r["action"] is not None and r["seconds"] == pytest.approx(9 / 30, abs=0.02)
    c = got["character.glb"]
    assert c["skinned_meshes"] == 1 and c["vertex_groups"][0] >= 1 and c["materials"] == [1] and c["textures"] == 1
    assert got["skeleton.glb"]["skinned_meshes"] == 0


def test_export_curated_clip_carries_its_asset(curated_small, tmp_path, capsys):
    reader = ShardReader(curated_small)
    clip = reader.clip(0)
    asset = clip_asset(curated_small, clip)
    assert asset is not None and asset.skeleton.num_joints == clip.skeleton.num_joints
    args = ["export", str(curated_small), clip.clip_id, "--units", "standardised", "--out", str(tmp_path / "c.glb")]
    assert main(args) == 0
    assert main(["export", str(curated_small), "1", "--format", "gltf", "--out", str(tmp_path / "d"), "-q"]) == 0
    assert main(["export", str(curated_small), "-1", "--no-mesh", "--out", str(tmp_path / "e.glb")]) == 0
    assert_valid_gltf(tmp_path / "c.glb", tmp_path / "d.gltf", tmp_path / "e.glb")
    back = read_gltf(tmp_path / "c.glb", sample_times=np.arange(clip.motion.num_frames) / clip.motion.fps)
    assert back.assets[0].mesh is not None and back.assets[0].skin is not None
    np.testing.assert_allclose(back.assets[0].mesh.vertices, asset.mesh.vertices, atol=1e-5)  # standardised mesh
    np.testing.assert_allclose(back.clips[0].world()[1], clip.world()[1], atol=1e-5)
    assert read_gltf(tmp_path / "e.glb").assets[0].mesh is None
    capsys.readouterr()
    for bad, word in ((["99"], "out of range"), (["nope"], "nope"), (["0", "--units", "cm"], "bvh only")):
        assert main(["export", str(curated_small), *bad, "--out", str(tmp_path / "x.glb")]) == 2
        err = capsys.readouterr().err
        assert word in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize("units", ["m", "cm"])
def test_bvh_units(tmp_path, units):
    clip = synthetic.make_clip(4, num_joints=8, num_frames=15, seed=5)
    p = tmp_path / f"c_{units}.bvh"
    order = write_bvh(clip, p, units=units)
    back = read_bvh(p, units=units, sample_times=np.arange(15) / clip.motion.fps).clips[0]
    np.testing.assert_allclose(back.world()[1], clip.world()[1][:, order], atol=1e-5 * clip.skeleton.extent())
    off = [
        float(x)
        for x in next(
            line for line in p.read_text().splitlines() if "OFFSET" in line and any(float(v) for v in line.split()[1:])
        ).split()[1:]
    ]
    m_file = tmp_path / "ref.bvh"
    write_bvh(clip, m_file, units="m")
    off_m = [
        float(x)
        for x in next(
            line
            for line in m_file.read_text().splitlines()
            if "OFFSET" in line and any(float(v) for v in line.split()[1:])
        ).split()[1:]
    ]
    np.testing.assert_allclose(off, np.asarray(off_m) * (100 if units == "cm" else 1), rtol=1e-6)
    with pytest.raises(ValueError, match="units"):
        write_bvh(clip, p, units="ft")


def test_export_bvh_cli_in_cm(curated_small, tmp_path):
    args = ["export", str(curated_small), "2", "--format", "bvh", "--units", "cm", "--out", str(tmp_path / "a")]
    assert main(args) == 0
    clip = unstandardise(ShardReader(curated_small).clip(2))  # cm is metres placement, lengths in cm
    order = write_bvh(clip, tmp_path / "ref.bvh")
    back = read_bvh(tmp_path / "a.bvh", units="cm", sample_times=np.arange(clip.motion.num_frames) / clip.motion.fps)
    np.testing.assert_allclose(back.clips[0].world()[1], clip.world()[1][:, order], atol=1e-4)


def test_retarget_outputs_carry_the_target_mesh(curated_small, tmp_path):
    pytest.importorskip("torch")
    from topocap_model.retarget import write_outputs

    reader = ShardReader(curated_small)
    target = reader.clip(3)
    asset = clip_asset(curated_small, target)
    paths = write_outputs(target, tmp_path / "rt", asset=asset)
    assert_valid_gltf(paths["gltf"])
    assert read_gltf(paths["gltf"]).assets[0].mesh is not None


def test_export_real_skinned_asset(assets_dir, tmp_path):
    """A real skinned glTF, ingested natively and exported: valid, and Blender makes a character of it."""
    from mobjaverse.ingest import IngestOptions, ingest

    ingest([assets_dir / "gltf"], tmp_path / "data", options=IngestOptions(engine="native"), progress=False)
    reader = ShardReader(tmp_path / "data")
    assets = ShardReader(tmp_path / "data", "assets")
    skinned = [i for i in range(len(reader)) if (a := assets.asset(reader.row(i)["asset_id"])).skin is not None]
    if not skinned:
        pytest.skip("no skinned glTF among the real assets")
    outs = []
    for i in skinned[:3]:
        outs.append(export_clip(tmp_path / "data", i, tmp_path / f"real{i}.glb"))
    assert_valid_gltf(*outs)
    if BLENDER is not None:
        for r in _blender_import(*outs):
            assert r["armatures"] == 1 and r["skinned_meshes"] >= 1 and r["action"], r
    a = asset_for_clip(assets.asset(reader.row(skinned[0])["asset_id"]), reader.clip(skinned[0]))
    assert a.skin is not None


def test_texture_by_uri_beside_the_source_never_outside(tmp_path):
    clip = synthetic.make_clip(5, num_joints=4, num_frames=3)
    src = tmp_path / "src"
    src.mkdir()
    (src / "skin tex.png").write_bytes(_png())
    (tmp_path / "secret.png").write_bytes(_png(8, 8))
    base = _textured_asset(clip)
    for uri, embedded in (("skin%20tex.png", True), ("../secret.png", False), ("file:///etc/passwd", False)):
        prov = type(base.provenance)(str(src / "rig.gltf"), "0" * 64, "gltf")
        mesh = Mesh(base.mesh.vertices, base.mesh.faces, base.mesh.uvs, (TextureRef(uri=uri),))
        p = write_gltf(clip, tmp_path / "t.gltf", asset=Asset(base.asset_id, base.skeleton, prov, mesh, base.skin))
        doc = json.loads(p.read_text())
        assert ("images" in doc) == embedded, uri
        assert_valid_gltf(p)


def _ingested_view(ingested, curated_row: dict, clip):
    """The ingested clip's world positions on the curated clip's joints and frames."""
    joints = clip.meta.get("source_joints", list(range(clip.skeleton.num_joints)))
    frames = curated_row.get("source_frames")
    frames = np.arange(clip.motion.num_frames) if frames is None else np.frombuffer(frames, "<i4")
    return ingested.world()[1][frames][:, joints]


def test_export_in_source_units_undoes_the_standardisation(curated_small, tmp_path):
    """The default export puts a curated clip back where the ingested source had it; standardised keeps the box."""
    ingest = ShardReader(curated_small.parent / "ingest")
    reader = ShardReader(curated_small)
    clip = reader.clip(0)
    assert clip.meta.get("standardise"), "the curated clip is standardised"
    want = _ingested_view(ingest.clip(clip.clip_id), reader.row(0), clip)
    assert main(["export", str(curated_small), clip.clip_id, "--out", str(tmp_path / "src.glb"), "-q"]) == 0
    assert (
        main(["export", str(curated_small), "0", "--units", "standardised", "--out", str(tmp_path / "std.glb")]) == 0
    )
    assert_valid_gltf(tmp_path / "src.glb")
    t = np.arange(clip.motion.num_frames) / clip.motion.fps
    src = read_gltf(tmp_path / "src.glb", sample_times=t).clips[0]
    std = read_gltf(tmp_path / "std.glb", sample_times=t).clips[0]
    extent = clip.skeleton.extent()
    np.testing.assert_allclose(src.world()[1], want, atol=1e-5 * max(1.0, float(np.abs(want).max())))
    np.testing.assert_allclose(std.world()[1], clip.world()[1], atol=1e-5 * extent)
    assert np.abs(std.world()[1] - want).max() > 1e-2  # the two spaces differ: the test can fail


def test_export_bvh_in_the_source_unit(tmp_path):
    """A centimetre BVH, ingested and curated, exports in centimetres at its source placement by default."""
    from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline

    src = tmp_path / "src"
    src.mkdir()
    for i in range(3):
        c = synthetic.make_clip(i, num_joints=9, num_frames=40, seed=11 + i)
        write_bvh(c, src / f"walk{i}.bvh", units="cm")
    assert main(["ingest", str(src), "--out", str(tmp_path / "data"), "--units", "*.bvh=cm", "-q"]) == 0
    Pipeline.from_yaml(DEFAULT_CONFIG).run(tmp_path / "data", tmp_path / "cur", LocalExecutor(1), progress=False)
    from mobjaverse.publish import final_clip_table

    reader = ShardReader(final_clip_table(tmp_path / "cur"))
    assert len(reader) > 0
    clip = reader.clip(0)
    ingested = ShardReader(tmp_path / "data").clip(clip.clip_id)
    assert main(["export", str(tmp_path / "cur"), clip.clip_id, "--format", "bvh", "--out", str(tmp_path / "o")]) == 0
    t = np.arange(clip.motion.num_frames) / clip.motion.fps
    back = read_bvh(tmp_path / "o.bvh", units="cm", sample_times=t).clips[0]
    order = write_bvh(unstandardise(clip), tmp_path / "ref.bvh")
    want = _ingested_view(ingested, reader.row(0), clip)[:, order]
    np.testing.assert_allclose(back.world()[1], want, atol=1e-4 * ingested.skeleton.extent())
    # read as metres, the file's numbers are 100 times the metres: the lengths are in the source's centimetres
    as_m = read_bvh(tmp_path / "o.bvh", units="m", sample_times=t).clips[0]
    np.testing.assert_allclose(as_m.world()[1], 100 * want, atol=1e-2 * ingested.skeleton.extent())

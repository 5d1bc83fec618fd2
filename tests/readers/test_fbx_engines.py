"""The native FBX reader against the Blender path (``--engine blender``), file by file.

Every FBX of the shared assets, and the FBX files Blender's own exporter writes from the fixture scenes (an
NLA strip played with scale and repeat, a prop under a bone with the armature moving, an armature with an
animated light and a camera), goes through both: where Blender reads the file, the same outcome (the same
failure reason, or the same clip names and counts, frame counts, joint world positions within 1e-4 of the
skeleton's extent at every frame of the 30 fps grid, the same mesh and the same skin); where Blender cannot
(ASCII FBX, FBX older than 7.1), the native reader gives the file's own result.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mobjaverse.readers import read_file
from mobjaverse.readers.base import IngestError
from tests.conftest import ASSETS
from tests.readers.blender_helpers import BLENDER, ingest, needs_blender

pytestmark = needs_blender
pytest.importorskip("ufbx", reason="ufbx is not installed (pip install '.[fbx]')")

TOL = 1e-4
SHARED = sorted(p.name for p in (ASSETS / "fbx").glob("*.fbx")) if (ASSETS / "fbx").is_dir() else []
#: what Blender's importer refuses and the native reader reads (its clips, or the file's own reason)
BLENDER_CANNOT = {
    "max7_skin_5000_binary.fbx": "clips",
    "maya_character_6100_ascii.fbx": "no_animation",
}
EXPORTED = ["nla_timing", "props", "light_rig"]
#: shared glTF files exported to FBX by Blender: rigid object animation (no armature) and a skinned cylinder
GLTF_EXPORTS = ["blend/06_parent-inverse-anim.gltf", "blend/07_nla-anim.gltf", "blend/03_skinned_cylinder.gltf"]


def _both(pool, path, fps=30.0):
    blender = ingest(pool, path, fps=fps)
    try:
        native = read_file(path, fps=fps)
    except IngestError as e:
        native = e
    return native, blender


def _joint_error(cn, cb) -> float:
    sn, sb = cn.skeleton, cb.skeleton
    names = [n for n in sn.joint_names if n in sb.joint_names]
    assert len(names) >= sn.num_joints - int(sn.joint_names[0] not in sb.joint_names)
    i_n = [sn.joint_names.index(n) for n in names]
    i_b = [sb.joint_names.index(n) for n in names]
    _, pn = cn.world()
    _, pb = cb.world()
    return float(np.abs(pn[:, i_n] - pb[:, i_b]).max() / sn.extent())


def _same_mesh_and_skin(an, ab) -> None:
    if ab.mesh is None:
        assert an.mesh is None
        return
    mn, mb = an.mesh, ab.mesh
    assert mn.vertices.shape == mb.vertices.shape and mn.faces.shape == mb.faces.shape
    size = float(np.ptp(mb.vertices, axis=0).max())
    assert np.abs(mn.vertices - mb.vertices).max() / size < TOL
    assert (mn.uvs is None) == (mb.uvs is None)
    if ab.skin is None:
        assert an.skin is None
        return
    # the same influences, joints matched by name (each engine orders its joints its own way)
    sn, sb = an.skeleton.joint_names, ab.skeleton.joint_names

    def dense(skin, names):
        out = np.zeros((len(skin.joints), len(sb)))
        for k in range(skin.joints.shape[1]):
            cols = [sb.index(names[j]) if names[j] in sb else -1 for j in skin.joints[:, k]]
            np.add.at(out, (np.arange(len(cols)), cols), skin.weights[:, k])
        return out

    assert np.abs(dense(an.skin, sn) - dense(ab.skin, sb)).max() < 1e-4


def _compare(label, native, blender) -> float:
    if isinstance(blender, Exception):
        assert isinstance(native, IngestError), f"{label}: Blender {blender}, native read it"
        assert native.reason == blender.reason, (native, blender)
        return 0.0
    assert not isinstance(native, Exception), native
    assert len(native.assets) == len(blender.assets) == 1
    an, ab = native.assets[0], blender.assets[0]
    assert [c.clip_name for c in native.clips] == [c.clip_name for c in blender.clips]
    assert [c.motion.num_frames for c in native.clips] == [c.motion.num_frames for c in blender.clips]
    assert bool(native.clips) or any("not animated" in w for w in native.warnings)
    _same_mesh_and_skin(an, ab)
    worst = 0.0
    for cn, cb in zip(native.clips, blender.clips, strict=True):
        assert cn.meta["start_time_s"] == pytest.approx(cb.meta["start_time_s"], abs=1e-9)
        worst = max(worst, _joint_error(cn, cb))
    print(json.dumps({"file": label, "clips": len(native.clips), "worst": worst}))
    assert worst < TOL, f"{label}: worst joint error {worst:.2e} of the extent"
    return worst


@pytest.mark.parametrize("name", SHARED)
def test_native_fbx_matches_blender_on_shared_files(pool, name):
    native, blender = _both(pool, ASSETS / "fbx" / name)
    if name in BLENDER_CANNOT:
        assert isinstance(blender, IngestError) and blender.reason == "unsupported_format"
        if BLENDER_CANNOT[name] == "clips":
            assert not isinstance(native, Exception) and native.clips, native
        else:
            assert isinstance(native, IngestError) and native.reason == BLENDER_CANNOT[name]
        return
    _compare(name, native, blender)


@pytest.mark.parametrize("name", EXPORTED)
def test_native_fbx_matches_blender_on_blender_exports(pool, scenes, name):
    """Blender's exporter bakes what plays (NLA strips, object motion) into each take; a light and a camera
    are no joints in either engine."""
    native, blender = _both(pool, scenes["light_rig"].with_name(f"{name}.fbx"))
    _compare(name, native, blender)
    if name == "light_rig":
        assert not {"Light", "Camera"} & set(native.assets[0].skeleton.joint_names)


def test_cli_ingest_reads_fbx_natively_and_through_blender_on_request(tmp_path):
    """``mobjaverse ingest``: FBX by the native reader by default (an ASCII FBX too), through Blender with
    ``--engine blender`` (which refuses ASCII FBX, as Blender's importer does)."""
    import shutil
    import subprocess
    import sys

    from mobjaverse.shards import ShardReader
    from tests.readers.fbx_ascii import write_fbx7
    from tests.readers.test_fbx import _scene

    src = tmp_path / "in"
    src.mkdir()
    write_fbx7(_scene(), src / "leg_ascii.fbx")
    sausage = ASSETS / "fbx" / "maya_game_sausage_7500_binary_wiggle.fbx"
    if not sausage.is_file():
        pytest.skip(f"{sausage} is absent")
    shutil.copy(sausage, src / "sausage.fbx")
    rows = {}
    for engine in ("auto", "blender"):
        out = tmp_path / f"out_{engine}"
        cmd = [sys.executable, "-m", "mobjaverse.cli", "ingest", str(src), "--out", str(out), "-q"]
        cmd += ["--engine", engine] if engine != "auto" else []
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        clips = sorted((r["source_path"], r["clip_name"]) for r in ShardReader(out, "clips"))
        failures = {r["source_path"]: (r["source_format"], r["reason"]) for r in ShardReader(out, "failures")}
        rows[engine] = clips, failures
    assert rows["auto"][0] == [
        ("leg_ascii.fbx", "Rig|walk|Base"),
        ("leg_ascii.fbx", "Rig|wave"),
        ("sausage.fbx", "Armature|wiggle|BaseLayer"),
    ]
    assert rows["auto"][1] == {}
    assert rows["blender"][0] == [("sausage.fbx", "Armature|wiggle|BaseLayer")]
    assert rows["blender"][1] == {"leg_ascii.fbx": ("blender:fbx", "unsupported_format")}


@pytest.mark.parametrize("rel", GLTF_EXPORTS)
def test_native_fbx_matches_blender_on_object_animation(pool, tmp_path, rel):
    """No armature: the trees that hold animation are the rig in both engines, the clip named after the
    object the take moves."""
    import subprocess
    from pathlib import Path

    src = ASSETS / rel
    if not src.is_file():
        pytest.skip(f"{src} is absent")
    out = tmp_path / (src.stem + ".fbx")
    script = Path(__file__).with_name("blender_gltf_to_fbx.py")
    proc = subprocess.run([str(BLENDER), str(script), str(src), str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and out.is_file(), proc.stderr[-2000:]
    native, blender = _both(pool, out)
    _compare(rel, native, blender)
    if "03_" not in rel:
        assert native.assets[0].meta["rig_kind"] == "objects"

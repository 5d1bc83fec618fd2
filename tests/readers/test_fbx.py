"""The native FBX reader (ufbx): generated ASCII FBX 7.x and 6.1 files against plain matrix products, the
shared FBX files against their exported ground-truth meshes, against the Blender path and against ufbx's own
scene evaluation, and hostile input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mobjaverse import kinematics
from mobjaverse.readers import engine_for, read_file
from mobjaverse.readers.base import IngestError, Limits
from tests.conftest import ASSETS, asset
from tests.readers.fbx_ascii import Curve, Node, Scene, Take, world_positions, write_fbx7, write_fbx61

pytest.importorskip("ufbx", reason="ufbx is not installed (pip install '.[fbx]')")

TOL = 1e-4


def _scene(up_axis: int = 2, unit_cm: float = 1.0) -> Scene:
    """A leg under a null, with a light and a camera; two takes, the second with an additive layer."""
    nodes = [
        Node("Rig", "Null"),
        Node("hip", parent="Rig", t=(0, 100, 0)),
        Node("knee", parent="hip", t=(0, -40, 5), pre=(0, 0, 30)),
        Node("foot", parent="knee", t=(0, -45, 0)),
        Node("Lamp", "Light", t=(3, 200, 1)),
        Node("Cam", "Camera", t=(0, 150, 400)),
    ]
    walk = Take(
        "walk",
        [
            (
                "Base",
                1.0,
                [
                    Curve("hip", "R", 0, [0, 0.5, 1.0], [0, 40, -20]),
                    Curve("knee", "R", 2, [0, 1.0], [0, 60]),
                    Curve("hip", "T", 1, [0, 1.0], [100, 90]),
                ],
            )
        ],
    )
    wave = Take(
        "wave",
        [
            ("Base", 1.0, [Curve("knee", "R", 0, [0.25, 0.75], [10, -30])]),
            ("Extra", 1.0, [Curve("hip", "R", 1, [0.25, 0.75], [0, 25])]),
        ],
    )
    return Scene(nodes, [walk, wave], unit_cm=unit_cm, up_axis=up_axis)


def _check_against_products(sc: Scene, result, fps: float = 30.0) -> float:
    worst = 0.0
    for clip, take in zip(result.clips, sc.takes, strict=True):
        times = clip.meta["start_time_s"] + np.arange(clip.motion.num_frames) / fps
        ref = world_positions(sc, take, list(clip.skeleton.joint_names), times)
        _, p = clip.world()
        worst = max(worst, float(np.abs(p - ref).max() / np.ptp(ref[0], axis=0).max()))
    return worst


@pytest.mark.parametrize("version", [7400, 7500, 7700])
@pytest.mark.parametrize("up_axis,unit_cm", [(2, 1.0), (1, 2.54)])
def test_ascii_fbx7_matches_plain_matrix_products(tmp_path, version, up_axis, unit_cm):
    """Z up or Y up, centimetres or inches, pre-rotation, two takes (one with an additive layer), a light and a
    camera that are not joints."""
    sc = _scene(up_axis, unit_cm)
    path = tmp_path / "leg.fbx"
    write_fbx7(sc, path, version)
    assert path.read_text().startswith("; FBX")
    result = read_file(path, fps=30.0)
    (a,) = result.assets
    assert a.skeleton.joint_names == ("hip", "knee", "foot")
    assert [c.clip_name for c in result.clips] == ["Rig|walk|Base", "Rig|wave"]
    assert [c.motion.num_frames for c in result.clips] == [31, 16]
    assert result.clips[0].meta["fbx_version"] == version
    assert _check_against_products(sc, result) < 1e-6


def test_ascii_fbx61_matches_plain_matrix_products(tmp_path):
    sc = _scene()
    sc.takes = sc.takes[:1]
    path = tmp_path / "leg61.fbx"
    write_fbx61(sc, path)
    result = read_file(path, fps=30.0)
    assert result.assets[0].skeleton.joint_names == ("hip", "knee", "foot")
    (clip,) = result.clips
    assert clip.meta["fbx_version"] == 6100 and clip.motion.num_frames == 31
    assert _check_against_products(sc, result) < 1e-6


def test_rigid_node_animation_without_skin(tmp_path):
    """No limb node and no skin: the scene's nodes (not the light) are the rig, as glTF object animation."""
    nodes = [
        Node("Door", "Null", t=(0, 0, 0)),
        Node("Handle", "Null", parent="Door", t=(80, 100, 0)),
        Node("Sun", "Light"),
    ]
    take = Take("open", [("Base", 1.0, [Curve("Door", "R", 1, [0, 1], [0, 90])])])
    sc = Scene(nodes, [take], up_axis=1)
    path = tmp_path / "door.fbx"
    write_fbx7(sc, path)
    result = read_file(path, fps=24.0)
    (a,) = result.assets
    assert a.meta["rig_kind"] == "objects" and set(a.skeleton.joint_names) == {"Door", "Handle"}
    assert _check_against_products(sc, result, fps=24.0) < 1e-6
    (clip,) = result.clips
    _, p = clip.world()
    assert p[-1, list(a.skeleton.joint_names).index("Handle")] == pytest.approx([0, 1, -0.8], abs=1e-6)


def test_still_skeleton_is_no_animation(tmp_path):
    sc = _scene()
    sc.takes = []
    path = tmp_path / "still.fbx"
    write_fbx7(sc, path)
    with pytest.raises(IngestError) as e:
        read_file(path)
    assert e.value.reason == "no_animation" and "3 joints" in e.value.message and e.value.path == str(path)


def test_fbx_is_native_by_default_and_blender_on_request(tmp_path):
    assert engine_for(tmp_path / "a.fbx") == "native"
    assert engine_for(tmp_path / "a.FBX", "blender") == "blender"


def test_without_ufbx_fbx_goes_to_blender(tmp_path):
    """In a process where ufbx cannot be imported, ``.fbx`` is routed to Blender, with a note naming the extra."""
    code = (
        "import sys, logging; sys.modules['ufbx'] = None\n"
        "import importlib.util as u; real = u.find_spec\n"
        "u.find_spec = lambda n, *a: None if n == 'ufbx' else real(n, *a)\n"
        "logging.basicConfig(level=logging.INFO)\n"
        "from mobjaverse.readers import engine_for\n"
        "print(engine_for('x.fbx'), engine_for('x.glb'))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["blender", "native"]
    assert "mobjaverse[fbx]" in proc.stderr


# ----------------------------------------------------------------------------------------------- hostile input
def _good(tmp_path):
    path = tmp_path / "good.fbx"
    write_fbx7(_scene(), path)
    return path


@pytest.mark.parametrize(
    "name,data,reasons",
    [
        ("empty.fbx", b"", {"empty_file"}),
        ("garbage.fbx", b"\x00\x01garbage" * 300, {"parse_error"}),
        (
            "binary_garbage.fbx",
            b"Kaydara FBX Binary  \x00\x1a\x00" + bytes(range(256)) * 8,
            {"parse_error", "truncated", "unsupported_format"},
        ),
    ],
)
def test_hostile_bytes_fail_with_a_reason(tmp_path, name, data, reasons):
    bad = tmp_path / name
    bad.write_bytes(data)
    with pytest.raises(IngestError) as e:
        read_file(bad)
    assert e.value.reason in reasons and e.value.path == str(bad)
    assert read_file(_good(tmp_path)).clips  # a good file afterwards still reads


def test_truncated_real_file(tmp_path):
    src = asset("fbx/maya_game_sausage_7500_binary_wiggle.fbx").read_bytes()
    bad = tmp_path / "cut.fbx"
    bad.write_bytes(src[: len(src) // 2])
    with pytest.raises(IngestError) as e:
        read_file(bad)
    assert e.value.reason in {"truncated", "parse_error"}, e.value


@pytest.mark.parametrize(
    "limits,what",
    [
        (Limits(max_joints=2), "joints"),
        (Limits(max_nodes=3), "nodes"),
        (Limits(max_frames=10), "frames"),
        (Limits(max_file_bytes=100), "bytes"),
        (Limits(max_joint_frames=50), "joint-frames"),
    ],
)
def test_limits(tmp_path, limits, what):
    with pytest.raises(IngestError) as e:
        read_file(_good(tmp_path), limits=limits)
    assert e.value.reason == "too_large" and what in e.value.message


def test_texture_outside_the_folder_is_refused(tmp_path):
    nodes = [Node("Door", "Null"), Node("Body", "Mesh", parent="Door")]
    sc = Scene(nodes, [Take("open", [("Base", 1.0, [Curve("Door", "R", 1, [0, 1], [0, 90])])])])
    tex = (
        '\tTexture: 90001, "Texture::skin", "" {\n\t\tFileName: "/etc/passwd"\n'
        '\t\tRelativeFilename: "../../etc/passwd"\n\t}\n'
        '\tMaterial: 90002, "Material::m", "" {\n\t\tProperties70:  {\n\t\t}\n\t}\n'
    )
    path = tmp_path / "tex.fbx"
    con = '\tC: "OO",90002,1001\n\tC: "OP",90001,90002, "DiffuseColor"\n'
    write_fbx7(sc, path, extra_objects=tex, extra_connections=con)
    with pytest.raises(IngestError) as e:
        read_file(path)
    assert e.value.reason == "uri_escape" and "passwd" in e.value.message
    inside = tmp_path / "ok.fbx"
    write_fbx7(sc, inside, extra_objects=tex.replace("../../etc/passwd", "skin.png"), extra_connections=con)
    (a,) = read_file(inside).assets
    assert [t.uri for t in a.mesh.textures] == ["skin.png"]


# ------------------------------------------------------------------------------------------------ shared files
OBJ_CASES = [
    ("maya_kenney_character_7700_binary.fbx", None, "maya_kenney_character_4.obj", 4, 100.0, 24.0),
    ("maya_kenney_character_7700_binary.fbx", None, "maya_kenney_character_9.obj", 9, 100.0, 24.0),
    ("blender_279_sausage_7400_binary.fbx", "Wiggle", "blender_279_sausage_wiggle_20.obj", 20, 1.0, 24.0),
    ("maya_game_sausage_7500_binary_wiggle.fbx", None, "maya_game_sausage_wiggle_10.obj", 10, 100.0, 24.0),
    ("maya_game_sausage_7500_binary_wiggle.fbx", None, "maya_game_sausage_wiggle_18.obj", 18, 100.0, 24.0),
]


def _obj_vertices(path) -> np.ndarray:
    return np.array([[float(x) for x in line.split()[1:4]] for line in open(path) if line.startswith("v ")])


@pytest.mark.parametrize("fbx,take,obj,frame,units,fps", OBJ_CASES, ids=[c[2] for c in OBJ_CASES])
def test_native_skin_matches_exported_obj(fbx, take, obj, frame, units, fps):
    """Our LBS of the native reader's asset at the frame in the OBJ's name matches the exported vertices."""
    result = read_file(asset(f"fbx/{fbx}"), fps=fps)
    (a,) = result.assets
    clip = next(c for c in result.clips if take is None or take in c.clip_name)
    k = min(frame - int(round(clip.meta["source_frame_start"])), clip.motion.num_frames - 1)
    gq, gp = clip.world()
    mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gq[k], gp[k])
    ours = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats) * units
    ref = _obj_vertices(asset(f"fbx/{obj}"))
    assert ours.shape == ref.shape
    size = np.ptp(ref, axis=0).max()
    assert np.abs(ours - ref).max() / size < 1e-3
    assert np.abs(a.mesh.vertices * units - ref).max() / size > 1e-2


def test_fbx_5000_reads_natively():
    """``max7_skin_5000_binary.fbx`` (an FBX older than Blender's importer reads) ingests with its take."""
    result = read_file(asset("fbx/max7_skin_5000_binary.fbx"))
    assert [c.clip_name for c in result.clips] == ["Fbx_Root|Take 001|BaseLayer"]
    assert result.assets[0].skin is not None and result.clips[0].has_skin


def test_ascii_6100_shared_skeleton_is_no_animation():
    with pytest.raises(IngestError) as e:
        read_file(asset("fbx/maya_character_6100_ascii.fbx"))
    assert e.value.reason == "no_animation" and "Character1_Reference (62 joints)" in e.value.message


def _shared_fbx():
    return sorted(p.name for p in (ASSETS / "fbx").glob("*.fbx")) if (ASSETS / "fbx").is_dir() else []


@pytest.mark.parametrize("name", _shared_fbx())
def test_native_matches_ufbx_scene_evaluation(name):
    """The reader composes animated local transforms itself; ufbx's own whole-scene evaluation (in a child
    process, ``ufbx_reference.py``) must give the same joint world positions at every sample."""
    from tests.readers.ufbx_reference import evaluate

    try:
        result = read_file(ASSETS / "fbx" / name, fps=30.0)
    except IngestError as e:
        assert e.reason == "no_animation"
        return
    requests = []
    for c in result.clips:
        times = c.meta["start_time_s"] + np.arange(c.motion.num_frames) / 30.0
        requests.append((c.meta["source_take"], list(c.skeleton.joint_names), times))
    for c, (ref, known, _facts) in zip(result.clips, evaluate(ASSETS / "fbx" / name, requests), strict=True):
        assert known.all()
        _, p = c.world()
        size = float(np.ptp(ref[0], axis=0).max())
        assert np.abs(p - ref).max() / size < 1e-6, c.clip_name


# ------------------------------------------------------------------------------------- the parser's child process
def _ingest_rows(tmp_path, options):
    from mobjaverse.ingest import ingest
    from mobjaverse.shards import ShardReader

    out = tmp_path / "out"
    ingest([tmp_path / "in"], out, workers=0, options=options, progress=False)
    fails = {r["source_path"]: r["reason"] for r in ShardReader(out, "failures")}
    clips = sorted({r["source_path"] for r in ShardReader(out, "clips")})
    return fails, clips


def _two_files(tmp_path):
    (tmp_path / "in").mkdir()
    write_fbx7(_scene(), tmp_path / "in" / "bad.fbx")
    sc = _scene()
    sc.nodes[1].t = (0, 120, 0)
    write_fbx7(sc, tmp_path / "in" / "good.fbx")


def _hook(monkeypatch, action):
    """Make the parser's child do ``action`` for ``bad.fbx`` (the child is a fork: it runs the patched code)."""
    from mobjaverse.readers import fbx

    real = fbx._extract

    def patched(ufbx, path, *args):
        if path.name == "bad.fbx":
            action()
        return real(ufbx, path, *args)

    fbx.stop_helper()  # the next read forks a helper that runs the patched code
    monkeypatch.setattr(fbx, "_extract", patched)
    monkeypatch.setattr(fbx, "HELPER_MAX_READS", 1)  # a helper per file: the good file's is not the bad one's


@pytest.fixture(autouse=True)
def _fresh_helper():
    """Each test starts and ends without a parser helper (tests patch the code a helper runs)."""
    from mobjaverse.readers import fbx

    fbx.stop_helper()
    yield
    fbx.stop_helper()


def test_parser_crash_costs_that_file_only(tmp_path, monkeypatch):
    import os
    import signal

    from mobjaverse.ingest import IngestOptions

    _two_files(tmp_path)
    _hook(monkeypatch, lambda: os.kill(os.getpid(), signal.SIGSEGV))
    fails, clips = _ingest_rows(tmp_path, IngestOptions())
    assert fails == {"bad.fbx": "worker_crashed"} and clips == ["good.fbx"]


def test_parser_memory_allowance(tmp_path, monkeypatch):
    from mobjaverse.ingest import IngestOptions

    _two_files(tmp_path)
    _hook(monkeypatch, lambda: bytearray(1 << 30))  # 1 GB in the child, past its 200 MB allowance
    fails, clips = _ingest_rows(tmp_path, IngestOptions(native_memory_mb=200))
    assert fails == {"bad.fbx": "out_of_memory"} and clips == ["good.fbx"]


def test_parser_time_limit_kills_the_child(tmp_path, monkeypatch):
    import os
    import time

    from mobjaverse.ingest import IngestOptions

    _two_files(tmp_path)
    _hook(monkeypatch, lambda: time.sleep(60))
    t = time.monotonic()
    fails, clips = _ingest_rows(tmp_path, IngestOptions(native_timeout_s=1.0))
    assert fails == {"bad.fbx": "timeout"} and clips == ["good.fbx"]
    assert time.monotonic() - t < 30
    from mobjaverse.readers import fbx

    pid = fbx._helper.pid if fbx._helper is not None else None  # the helper started after the killed one
    fbx.stop_helper()
    if pid is not None:
        with pytest.raises(ChildProcessError):  # the stopped helper was reaped, not left behind
            os.waitpid(pid, os.WNOHANG)


@pytest.mark.parametrize("frame", [5, 15])
def test_fbx_5000_skin_matches_exported_obj(frame):
    """``max7_skin_*.obj`` (3ds Max's export, centimetres, its own vertex order): every exported vertex has
    one of ours within 1e-3 of the mesh's size and the other way round, at the frame in the name (30 fps)."""
    result = read_file(asset("fbx/max7_skin_5000_binary.fbx"), fps=30.0)
    (a,) = result.assets
    (clip,) = result.clips
    assert clip.provenance.source_fps == 30.0
    gq, gp = clip.world()
    mats = kinematics.skinning_matrices(a.skeleton.rest_rotations, a.skeleton.rest_positions, gq[frame], gp[frame])
    ours = kinematics.linear_blend_skin(a.mesh.vertices, a.skin.joints, a.skin.weights, mats) * 100.0
    ref = _obj_vertices(asset(f"fbx/max7_skin_{frame}.obj"))
    d = np.sqrt(((ours[:, None] - ref[None]) ** 2).sum(-1))
    size = np.ptp(ref, axis=0).max()
    assert ours.shape == ref.shape
    assert max(d.min(0).max(), d.min(1).max()) / size < 1e-3
    assert np.sqrt(((a.mesh.vertices[:, None] * 100.0 - ref[None]) ** 2).sum(-1)).min(1).max() / size > 1e-2


def test_helper_killed_between_reads_is_replaced(tmp_path):
    import os
    import signal

    from mobjaverse.readers import fbx

    path = _good(tmp_path)
    assert read_file(path).clips
    os.kill(fbx._helper.pid, signal.SIGKILL)  # e.g. the kernel's OOM killer, between two files
    os.waitpid(fbx._helper.pid, 0)
    assert read_file(path).clips

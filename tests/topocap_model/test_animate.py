import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from experiments.placeholder_videos import noise_frames, write_placeholder_videos
from mobjaverse import synthetic
from mobjaverse.readers import read_file
from mobjaverse.synthetic.topologies import write_unsplit
from mobjaverse.writers.gltf import write_gltf
from topocap_model.animate import animate
from topocap_model.animate.pipeline import check_rig, read_frames
from topocap_model.cli import main
from topocap_model.cvae import CVAEConfig
from topocap_model.train import load_config, train

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
VALIDATOR = ROOT / "tools" / "gltf-validator"


@pytest.fixture(scope="module")
def flow_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("anim")
    data = write_placeholder_videos(write_unsplit(root / "data", n=3, frames=10))
    common = ["batch_size=3", "window=8", "warmup=2", "ema=0", "log_every=5", "ckpt_every=1000"]
    mcfg, tcfg = load_config(None, "cvae", ["steps=5", *common])
    train(data, mcfg, tcfg, root / "cvae", progress=False)
    mcfg, tcfg = load_config(None, "flow", ["steps=5", f"cvae_checkpoint={root / 'cvae'}", *common])
    train(data, mcfg, tcfg, root / "flow", progress=False)
    frames = root / "frames"
    frames.mkdir()
    for k, f in enumerate(noise_frames(5, 19, 40)):  # 19 frames: windows of 8, 8 and 3
        Image.fromarray(f).save(frames / f"{k:04d}.png")
    return root


def _validate(*paths):
    """The Khronos validator (tools/gltf-validator) when installed: no errors and no warnings."""
    if not (VALIDATOR / "node_modules" / "gltf-validator").is_dir() or shutil.which("node") is None:
        return None
    r = subprocess.run(
        ["node", str(VALIDATOR / "validate.mjs"), *map(str, paths)], capture_output=True, text=True, timeout=120
    )
    reports = json.loads(r.stdout)
    assert all(x["errors"] == 0 and x["warnings"] == 0 for x in reports), reports
    return reports


def _assert_reproduces(path, clip, name="topocap"):
    res = read_file(path)
    back = next(c for c in res.clips if c.clip_name == name)
    assert back.motion.num_frames == clip.motion.num_frames
    _, p_back = back.world()
    _, p_pred = clip.world()
    extent = float(np.ptp(clip.skeleton.rest_positions, axis=0).max())
    assert np.abs(p_back - p_pred).max() < 1e-4 * max(extent, 1.0)
    return res


def test_animate_a_generated_skinned_rig_round_trips(flow_run, tmp_path):
    src = synthetic.make_clip(7, num_joints=9, num_frames=4)
    rig = write_gltf(src, tmp_path / "rig.glb", asset=synthetic.make_asset(src))
    paths, clip = animate(
        flow_run / "frames", rig, tmp_path / "out.glb", flow_run / "flow", bvh=tmp_path / "o.bvh", progress=False
    )
    assert clip.motion.num_frames == 19 and clip.skeleton.num_joints == 9
    assert np.isfinite(clip.motion.rotations).all() and np.isfinite(clip.motion.offsets).all()
    res = _assert_reproduces(paths["glb"], clip)
    before = read_file(rig)
    assert res.assets[0].mesh is not None and len(res.assets[0].mesh.vertices) == len(before.assets[0].mesh.vertices)
    assert [c.clip_name for c in res.clips][: len(before.clips)] == [c.clip_name for c in before.clips]  # kept
    assert (tmp_path / "o.bvh").read_text().startswith("HIERARCHY")
    _validate(paths["glb"])
    again, clip2 = animate(flow_run / "frames", rig, tmp_path / "again.glb", flow_run / "flow", progress=False)
    assert np.array_equal(clip2.motion.rotations, clip.motion.rotations)  # seeded: the same animation


def test_animate_real_rigs(flow_run, tmp_path, assets_dir):
    fox = assets_dir / "gltf" / "Fox.glb"
    bvh = assets_dir / "bvh" / "01_01.bvh"
    if not fox.is_file() or not bvh.is_file():
        pytest.skip("Fox.glb / 01_01.bvh not in the shared assets")
    paths, clip = animate(flow_run / "frames", fox, tmp_path / "fox.glb", flow_run / "flow", progress=False)
    res = _assert_reproduces(paths["glb"], clip)
    src = read_file(fox)
    assert [c.clip_name for c in res.clips] == [c.clip_name for c in src.clips] + ["topocap"]
    import pygltflib

    a, b = pygltflib.GLTF2().load(str(fox)), pygltflib.GLTF2().load(str(paths["glb"]))
    assert (len(b.meshes), len(b.skins), len(b.materials), len(b.textures)) == (
        len(a.meshes),
        len(a.skins),
        len(a.materials),
        len(a.textures),
    )
    paths2, clip2 = animate(flow_run / "frames", bvh, tmp_path / "cmu.glb", flow_run / "flow", progress=False)
    _assert_reproduces(paths2["glb"], clip2, name=clip2.clip_name)
    _validate(paths["glb"], paths2["glb"])


def test_animate_errors_are_clear(flow_run, tmp_path, capsys):
    rig = write_gltf(synthetic.make_clip(1, num_joints=5, num_frames=2), tmp_path / "rig.glb")
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"this is not a video")
    args = ["animate", "--rig", str(rig), "--out", str(tmp_path / "o.glb"), "--checkpoint", str(flow_run / "flow")]
    assert main([*args, "--video", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "broken.mp4" in err and "cannot decode" in err
    assert main([*args, "--video", str(tmp_path / "missing")]) == 2
    assert "no such video" in capsys.readouterr().err
    assert (
        main(
            [
                "animate",
                "--video",
                str(flow_run / "frames"),
                "--rig",
                str(tmp_path / "rig.txt"),
                "--out",
                str(tmp_path / "o.glb"),
                "--checkpoint",
                str(flow_run / "flow"),
            ]
        )
        == 2
    )
    assert "rig" in capsys.readouterr().err
    assert main([*args, "--video", str(flow_run / "frames"), "--checkpoint", str(flow_run / "cvae")]) == 2
    assert "needs a flow model" in capsys.readouterr().err
    huge = synthetic.make_clip(0, num_joints=600, num_frames=1).skeleton
    with pytest.raises(ValueError, match="more than the 512"):
        check_rig(huge, CVAEConfig(), "huge.glb")
    frames, fps = read_frames(flow_run / "frames", fps=12)
    assert frames.shape == (19, 40, 40, 3) and fps == 12


def test_compare_video_side_by_side(flow_run, tmp_path):
    try:
        from mobjaverse.render import get_backend

        get_backend("pyrender").close()
    except Exception as e:  # noqa: BLE001 - no OpenGL / OSMesa here
        pytest.skip(f"pyrender backend unavailable: {e}")
    import imageio.v3 as iio

    src = synthetic.make_clip(3, num_joints=6, num_frames=2)
    rig = write_gltf(src, tmp_path / "rig.glb", asset=synthetic.make_asset(src))
    paths, _ = animate(
        flow_run / "frames", rig, tmp_path / "o.glb", flow_run / "flow", compare=tmp_path / "c.mp4", progress=False
    )
    video = iio.imread(paths["compare"])
    assert video.shape[0] == 19 and video.shape[2] == 2 * video.shape[1]  # input | render, side by side
    frames, _ = read_frames(paths["compare"])  # and animate reads videos as well as folders
    assert len(frames) == 19


def test_the_camera_azimuth_turns_the_rig_the_flow_model_reads_from(flow_run):
    """animate's camera azimuth a: the motion read as by a camera at a on the rig, which is the motion read as by a
    camera at 0 on the rig turned by -a about its root (the heading frame, topocap_model.flow.heading)."""
    import dataclasses

    from mobjaverse import quat
    from topocap_model.animate.pipeline import predict_motion
    from topocap_model.checkpoint import load_model

    model, _ = load_model(flow_run / "flow")
    frames = np.stack([np.asarray(Image.open(p)) for p in sorted((flow_run / "frames").iterdir())])
    clip = synthetic.make_clip(5, num_joints=7, num_frames=4)
    az = 70.0
    seen = predict_motion(model, frames, clip, 30.0, window=8, progress=False, camera_azimuth_deg=az)
    q = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), -np.radians(az))
    sk = clip.skeleton
    p0 = sk.rest_positions[:1]
    turned = dataclasses.replace(
        sk,
        rest_rotations=quat.mul(np.broadcast_to(q, sk.rest_rotations.shape), sk.rest_rotations),
        rest_positions=p0 + quat.rotate(np.broadcast_to(q, sk.rest_rotations.shape), sk.rest_positions - p0),
    )
    front = predict_motion(model, frames, dataclasses.replace(clip, skeleton=turned), 30.0, window=8, progress=False)
    assert np.allclose(seen.motion.rotations, front.motion.rotations, atol=1e-4)
    assert np.allclose(seen.motion.offsets, front.motion.offsets, atol=1e-5)
    plain = predict_motion(model, frames, clip, 30.0, window=8, progress=False)
    assert not np.allclose(plain.motion.offsets, seen.motion.offsets, atol=1e-4)  # the azimuth matters


def test_animate_at_temperature_zero_does_not_depend_on_the_seed(flow_run):
    from topocap_model.animate.pipeline import predict_motion
    from topocap_model.checkpoint import load_model

    model, _ = load_model(flow_run / "flow")
    frames = np.stack([np.asarray(Image.open(p)) for p in sorted((flow_run / "frames").iterdir())])
    clip = synthetic.make_clip(5, num_joints=7, num_frames=4)
    run = [
        predict_motion(model, frames, clip, 30.0, window=8, progress=False, seed=s, temperature=t)
        for s, t in ((0, 0.0), (3, 0.0), (0, None), (3, None))
    ]
    assert np.array_equal(run[0].motion.offsets, run[1].motion.offsets)
    assert not np.allclose(run[2].motion.offsets, run[3].motion.offsets)  # sampled: the seed matters


@pytest.fixture(scope="module")
def keypoint_run(flow_run, tmp_path_factory):
    """A flow model with the keypoint encoder, trained a few steps on videos with cameras."""
    root = tmp_path_factory.mktemp("anim_kp")
    data = write_placeholder_videos(write_unsplit(root / "data", n=3, frames=10), camera=True)
    common = ["batch_size=3", "window=8", "warmup=2", "ema=0", "log_every=5", "ckpt_every=1000"]
    mcfg, tcfg = load_config(
        None,
        "flow",
        ["steps=3", "encoder=keypoints", "w_keypoints=10", f"cvae_checkpoint={flow_run / 'cvae'}", *common],
    )
    train(data, mcfg, tcfg, root / "kp", progress=False)
    return root / "kp"


def test_animate_with_the_keypoint_encoder(flow_run, keypoint_run, tmp_path):
    """A flow model with the keypoint encoder reads a video and the rig alone: ``animate`` runs on it (the
    keypoint loss needs the recorded cameras in training only)."""
    src = synthetic.make_clip(7, num_joints=9, num_frames=4)
    rig = write_gltf(src, tmp_path / "rig.glb", asset=synthetic.make_asset(src))
    paths, clip = animate(flow_run / "frames", rig, tmp_path / "out.glb", keypoint_run, progress=False)
    assert clip.motion.num_frames == 19 and clip.skeleton.num_joints == 9
    assert np.isfinite(clip.motion.rotations).all()
    _assert_reproduces(paths["glb"], clip)


def test_animate_a_real_rig_with_the_keypoint_encoder(flow_run, keypoint_run, tmp_path, assets_dir):
    """The keypoint encoder's heat maps are one per joint of whatever rig is given: a real glTF character (the
    Fox, its own skeleton and skin) animates, keeps its mesh, skin and materials, and reads back as predicted."""
    fox = assets_dir / "gltf" / "Fox.glb"
    if not fox.is_file():
        pytest.skip("Fox.glb not in the shared assets")
    paths, clip = animate(flow_run / "frames", fox, tmp_path / "fox.glb", keypoint_run, progress=False)
    src = read_file(fox)
    assert clip.skeleton.num_joints == src.clips[0].skeleton.num_joints and clip.motion.num_frames == 19
    assert np.isfinite(clip.motion.rotations).all()
    res = _assert_reproduces(paths["glb"], clip)
    assert [c.clip_name for c in res.clips] == [c.clip_name for c in src.clips] + ["topocap"]
    _validate(paths["glb"])


def test_animate_writes_bvh_in_the_rig_files_unit(flow_run, tmp_path):
    """A centimetre BVH rig: ``--units source`` (the default) writes the BVH in centimetres, ``metres`` in metres."""
    from mobjaverse.readers.bvh import read_bvh
    from mobjaverse.rig import similarity_clip
    from mobjaverse.writers.bvh import write_bvh

    src = synthetic.make_clip(3, num_joints=7, num_frames=4)
    src = similarity_clip(src, 1.7 / src.skeleton.extent(), np.array([1.0, 0, 0, 0]), np.zeros(3))  # human-sized
    write_bvh(src, tmp_path / "rig.bvh", units="cm")
    assert read_file(tmp_path / "rig.bvh").assets[0].meta["units"] == "cm"  # what the reader found
    args = ["animate", "--video", str(flow_run / "frames"), "--checkpoint", str(flow_run / "flow")]
    args += ["--rig", str(tmp_path / "rig.bvh"), "--out", str(tmp_path / "o.glb"), "-q"]
    assert main([*args, "--bvh", str(tmp_path / "cm.bvh"), "--units", "cm"]) == 0
    assert main([*args, "--bvh", str(tmp_path / "src.bvh")]) == 0
    assert main([*args, "--bvh", str(tmp_path / "m.bvh"), "--units", "metres"]) == 0
    m = read_bvh(tmp_path / "m.bvh", units="m").clips[0].world()[1]
    np.testing.assert_allclose(read_bvh(tmp_path / "src.bvh", units="cm").clips[0].world()[1], m, atol=1e-5)
    np.testing.assert_allclose(read_bvh(tmp_path / "cm.bvh", units="cm").clips[0].world()[1], m, atol=1e-5)
    assert np.abs(read_bvh(tmp_path / "src.bvh", units="m").clips[0].world()[1] - m).max() > 1e-3

"""The renderer: silhouettes against projected geometry, mirror symmetry, determinism, files, real assets."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from mobjaverse import synthetic
from mobjaverse.data import Asset, Clip, Mesh, Motion, Skeleton
from mobjaverse.render import RenderOptions, contact_sheet, get_backend, pose_clip, render_clip, write_outputs
from mobjaverse.render.batch import render_dataset
from mobjaverse.shards import write_table


@pytest.fixture(scope="module")
def backend():
    with get_backend("pyrender") as b:
        yield b


def generated(index: int = 3, joints: int = 10, frames: int = 24) -> tuple[Clip, Asset]:
    clip = synthetic.make_clip(index, num_joints=joints, num_frames=frames, seed=5)
    return clip, synthetic.make_asset(clip)


def mirrored(clip: Clip, asset: Asset) -> tuple[Clip, Asset]:
    """The clip and asset reflected in the plane x = 0 (rotations conjugated by the reflection)."""
    flip = np.array([1.0, 1.0, -1.0, -1.0], np.float32)
    s = clip.skeleton
    pos = s.rest_positions * np.array([-1.0, 1, 1], np.float32)
    skel = Skeleton(s.parents, s.rest_rotations * flip, pos, s.joint_names)
    m = clip.motion
    motion = Motion(m.fps, m.rotations * flip, m.offsets * np.array([-1.0, 1, 1], np.float32))
    mesh = Mesh(asset.mesh.vertices * np.array([-1.0, 1, 1], np.float32), asset.mesh.faces[:, ::-1])
    return clip.replace(skeleton=skel, motion=motion), Asset(asset.asset_id, skel, asset.provenance, mesh, asset.skin)


def dilate(mask: np.ndarray, r: int = 1) -> np.ndarray:
    out = mask.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            out |= np.roll(np.roll(mask, dy, 0), dx, 1)
    return out


def test_silhouette_matches_projected_mesh_and_joints(backend):
    clip, asset = generated()
    opts = RenderOptions(views=3, frames=3, size=160, mask=True, depth=True, elevation_deg=20)
    res = render_clip(clip, asset, opts, backend)
    geo = pose_clip(clip, asset, opts.frames)
    assert res.rgb.shape == (3, 3, 160, 160, 3) and res.mask.shape == (3, 3, 160, 160)
    assert res.kind == "skinned_mesh"
    for k, cam in enumerate(res.cameras):
        for m in range(len(res.frames)):
            mask = res.mask[k, m]
            uv, depth = cam.project(geo.vertices[m])
            assert np.all(depth > 0)
            px = np.floor(uv).astype(int)
            assert px.min() >= 0 and px.max() < 160, "the fitted camera must see the whole clip"
            near = dilate(mask, 1)
            assert near[px[:, 1], px[:, 0]].mean() > 0.99  # every vertex projects onto the silhouette
            ys, xs = np.nonzero(mask)
            assert abs(xs.min() - uv[:, 0].min()) < 2 and abs(xs.max() + 1 - uv[:, 0].max()) < 2
            assert abs(ys.min() - uv[:, 1].min()) < 2 and abs(ys.max() + 1 - uv[:, 1].max()) < 2
            # the rasterised surface is not behind the vertices that project there (front faces occlude);
            # a vertex on a silhouette edge may share its pixel with a farther surface (thin tubes: many do)
            d = res.depth[k, m][px[:, 1], px[:, 0]]
            hit = d > 0
            assert np.mean(d[hit] <= depth[hit] * 1.01) > 0.85
            # ... and the vertices facing the camera (a third of a hexagonal tube's) are the surface seen there
            assert np.mean(np.abs(d[hit] - depth[hit]) < 0.005 * depth[hit]) > 0.2
            # joints sit inside the tubes around the bones
            j_uv, _ = cam.project(geo.joints[m])
            jp = np.floor(j_uv).astype(int)
            assert dilate(mask, 2)[jp[:, 1], jp[:, 0]].all()
            assert np.allclose(res.joints_2d[k, m], j_uv)
    # background pixels are the background colour, silhouette pixels are not
    assert np.all(res.rgb[~res.mask] == 255)


def test_clip_and_its_mirror_render_as_mirror_images(backend):
    clip, asset = generated(7)
    mclip, masset = mirrored(clip, asset)
    for az in (0.0, 180.0):
        opts = RenderOptions(views=1, frames=4, size=128, mask=True, azimuth_deg=az, elevation_deg=10)
        a = render_clip(clip, asset, opts, backend)
        b = render_clip(mclip, masset, opts, backend)
        flipped = b.mask[:, :, :, ::-1]
        inter = (a.mask & flipped).sum()
        union = (a.mask | flipped).sum()
        assert union > 200 and inter / union > 0.98
        diff = np.abs(a.rgb.astype(int) - b.rgb[:, :, :, ::-1].astype(int))
        assert np.median(diff[a.mask & flipped]) <= 8
    # and it is not trivially symmetric: the unflipped mirror differs
    assert (a.mask ^ b.mask).sum() > 0.05 * a.mask.sum()


def test_renders_are_deterministic_for_a_seed(backend):
    clip, asset = generated(2)
    opts = RenderOptions(views=2, frames=2, size=64, azimuth_jitter_deg=30, seed=4)
    a = render_clip(clip, asset, opts, backend)
    b = render_clip(clip, asset, opts, backend)
    c = render_clip(clip, asset, opts.replace(seed=5), backend)
    assert np.array_equal(a.rgb, b.rgb)
    assert a.cameras[0].azimuth_deg == b.cameras[0].azimuth_deg != c.cameras[0].azimuth_deg
    assert not np.array_equal(a.rgb, c.rgb)


def test_rig_without_mesh_renders_as_bone_capsules_with_skeleton(backend):
    clip, _ = generated(4)
    res = render_clip(clip, None, RenderOptions(views=2, frames=2, size=192, mask=True, skeleton=True), backend)
    assert res.kind == "bone_capsules" and not res.textured
    assert res.mask.sum(axis=(2, 3)).min() > 8  # a small rig travelling far: the capsules are small but there
    for k, cam in enumerate(res.cameras):
        for m in range(2):
            jp = np.floor(cam.project(pose_clip(clip, None, 2).joints[m])[0]).astype(int)
            assert dilate(res.mask[k, m], 2)[jp[:, 1], jp[:, 0]].all()  # a ball at every joint
    red = (res.rgb[..., 0] > 180) & (res.rgb[..., 1] < 90) & (res.rgb[..., 2] < 90)
    assert red.sum() > 20  # the bones of the overlay


def two_colour_asset(asset: Asset, origin: str) -> Asset:
    """``asset`` with a texture whose top half is red and bottom half blue, every UV at v = 0.2 from ``origin``."""
    from io import BytesIO

    from PIL import Image

    from mobjaverse.data import TextureRef

    img = np.zeros((8, 8, 3), np.uint8)
    img[:4] = (250, 20, 20)
    img[4:] = (20, 20, 250)
    buf = BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    uv = np.tile([[0.5, 0.2]], (len(asset.mesh.vertices), 1)).astype(np.float32)
    mesh = Mesh(asset.mesh.vertices, asset.mesh.faces, uv, (TextureRef(data=buf.getvalue(), mime="image/png"),))
    return Asset(asset.asset_id, asset.skeleton, asset.provenance, mesh, asset.skin, {"uv_origin": origin})


def dominant_channel(res) -> float:
    px = res.rgb[res.mask].astype(int)
    return np.bincount(np.argmax(px, axis=1), minlength=3) / len(px)


def test_texture_is_used_and_uv_origin_respected(backend):
    clip, asset = generated(5)
    opts = RenderOptions(views=1, frames=1, size=64, mask=True)
    for origin, want in (("top_left", 0), ("bottom_left", 2)):  # v = 0.2 from the top is red, from the bottom blue
        res = render_clip(clip, two_colour_asset(asset, origin), opts, backend)
        assert res.textured
        assert dominant_channel(res)[want] > 0.9


@pytest.mark.blender
def test_workbench_backend_agrees_with_pyrender(backend):
    from mobjaverse.readers.blender.pool import blender_python

    if blender_python() is None:
        pytest.skip("the Blender environment (.venv-blender) is absent")
    clip, asset = generated(3)
    opts = RenderOptions(views=3, frames=2, size=128, mask=True)
    with get_backend("workbench") as wb:
        a = render_clip(clip, asset, opts, wb)
        textured = render_clip(clip, two_colour_asset(asset, "top_left"), opts.replace(views=1), wb)
    b = render_clip(clip, asset, opts, backend)
    assert a.backend == "workbench" and a.rgb.shape == b.rgb.shape
    assert (a.mask & b.mask).sum() / (a.mask | b.mask).sum() > 0.95  # the same cameras see the same silhouette
    assert textured.textured and dominant_channel(textured)[0] > 0.9


def test_outputs_sheet_preview_and_metadata(tmp_path, backend):
    clip, asset = generated(6)
    res = render_clip(clip, asset, RenderOptions(views=2, frames=3, size=64, depth=True, mask=True), backend)
    files = write_outputs(res, tmp_path)
    sheet = contact_sheet(res.rgb)
    assert sheet.shape == (2 * 66 + 2, 3 * 66 + 2, 3)
    import imageio.v2 as iio

    frames = iio.mimread(files["preview"])
    assert len(frames) == 3 and frames[0].shape[:2] == (64, 128)
    info = json.loads((tmp_path / "synthetic000500000006__0000" / "render.json").read_text())
    assert info["frames"] == [int(f) for f in res.frames] and len(info["cameras"]) == 2
    assert len(list((tmp_path / "synthetic000500000006__0000" / "frames").glob("depth_*.npy"))) == 6
    gif = write_outputs(res, tmp_path / "g", frames=False, video="gif")
    assert gif["preview"].endswith(".gif")
    # a writer killed mid-file left its temporary file; one still running (another process) keeps its own
    import subprocess
    import sys

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    folder = tmp_path / "g" / "synthetic000500000006__0000"
    dead = folder / f".preview.gif.tmp{int(gone.stdout)}.gif"
    live = folder / f".preview.gif.tmp{os.getppid()}.gif"
    for f in (dead, live):
        f.write_bytes(b"GIF89a cut short")
    write_outputs(res, tmp_path / "g", frames=False, video="gif")
    assert not dead.exists() and live.exists()


def test_render_cli_on_a_dataset_and_resume(tmp_path):
    from mobjaverse import records
    from mobjaverse.cli import main

    clips = [synthetic.make_clip(i, num_joints=8, num_frames=12, seed=1) for i in range(3)]
    write_table(tmp_path / "data", "clips", [records.clip_to_row(c) for c in clips])
    write_table(tmp_path / "data", "assets", [records.asset_to_row(synthetic.make_asset(c)) for c in clips[:2]])
    out = tmp_path / "r"
    ids = ",".join(c.clip_id for c in clips[:2])
    # an unknown id is refused before anything is rendered
    assert main(["render", str(tmp_path / "data"), "--clips", ids + ",nope/0000", "--out", str(out), "-q"]) == 2
    assert not out.exists()
    rc = main(
        [
            "render",
            str(tmp_path / "data"),
            "--clips",
            ids,
            "--out",
            str(out),
            "--views",
            "2",
            "--frames",
            "2",
            "--size",
            "48",
            "-q",
            "--video",
            "gif",
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(c.clip_id.replace("/", "__") for c in clips[:2])
    s = render_dataset(tmp_path / "data", out, options=RenderOptions(views=1, frames=1, size=32), video=None)
    assert sorted(s.skipped) == sorted(c.clip_id for c in clips[:2]) and s.rendered == [clips[2].clip_id]


@pytest.fixture(scope="module")
def shared_ingest(assets_dir, tmp_path_factory):
    """Every shared asset ingested (the Blender-read formats too, where the Blender environment exists)."""
    from mobjaverse.ingest import ingest

    out = tmp_path_factory.mktemp("shared_ingest")
    ingest([assets_dir], out, workers=2, progress=False)
    return out


def test_every_shared_asset_renders(shared_ingest, tmp_path, backend):
    from mobjaverse.shards import ShardReader

    clips = ShardReader(shared_ingest, "clips")
    assert len(clips) >= 20
    out = tmp_path / "renders"
    opts = RenderOptions(views=2, frames=2, size=64)
    summary = render_dataset(shared_ingest, out, options=opts, backend=backend, video="gif", frames=False)
    assert summary.failed == {} and len(summary.rendered) == len(clips)
    textured = 0
    for cid in clips.ids:
        folder = out / cid.replace("/", "__")
        info = json.loads((folder / "render.json").read_text())
        assert (folder / "contact_sheet.png").is_file() and (folder / "preview.gif").is_file()
        textured += info["textured"]
        from PIL import Image

        sheet = np.asarray(Image.open(folder / "contact_sheet.png"))
        assert (sheet < 250).any(axis=-1).sum() >= 8, f"{cid} rendered nothing visible"
    assert textured >= 2  # Fox and greenman carry textures


def test_previews_frame_the_figure_from_front_three_quarter_and_back(tmp_path):
    """`mobjaverse render`'s default previews: the figure fills most of each image, even on a clip that walks
    away, the views include a three-quarter one, and a bare skeleton is drawn in a colour that stands out."""
    pytest.importorskip("pyrender")
    from mobjaverse.readers.bvh import read_bvh
    from mobjaverse.shards import ShardWriter
    from mobjaverse.writers.bvh import write_bvh
    from tests.interface_helpers import run_python

    clip = synthetic.make_clip(2, num_joints=12, num_frames=60, seed=2)
    from mobjaverse import quat

    walk = np.zeros((60, 3))
    walk[:, 2] = np.linspace(0, 20 * clip.skeleton.extent(), 60)  # the root travels twenty body sizes along +Z
    rest = clip.skeleton.rest_rotations[0].astype(np.float64)  # offsets live in the root's rest frame
    off = clip.motion.offsets.copy()
    off[:, 0] += quat.rotate(quat.conj(rest)[None], walk).astype(np.float32)
    clip = clip.replace(motion=type(clip.motion)(clip.motion.fps, clip.motion.rotations, off))
    write_bvh(clip, tmp_path / "walk.bvh")
    bare = read_bvh(tmp_path / "walk.bvh").clips[0]  # a skeleton without a mesh: bone capsules
    from mobjaverse.records import clip_to_row

    with ShardWriter(tmp_path / "data", "clips") as w:
        w.write(clip_to_row(bare))
    r = run_python(
        [
            "-m",
            "mobjaverse.cli",
            "render",
            str(tmp_path / "data"),
            "--out",
            str(tmp_path / "r"),
            "--views",
            "3",
            "--frames",
            "4",
            "--size",
            "96",
            "--mask",
            "--video",
            "none",
            "-q",
        ]
    )
    assert r.returncode == 0, r.stderr[-2000:]
    folder = next((tmp_path / "r").iterdir())
    info = json.loads((folder / "render.json").read_text())
    assert [round(c["azimuth_deg"]) for c in info["cameras"]] == [0, 45, 180]
    from PIL import Image

    for v in range(3):
        masks = [np.asarray(Image.open(p)) > 0 for p in sorted((folder / "frames").glob(f"mask_v{v}_f*.png"))]
        assert len(masks) == 4

        def span(m):
            ys, xs = np.nonzero(m)
            return max(ys.max() - ys.min() + 1, xs.max() - xs.min() + 1) if len(ys) else 0

        assert span(np.any(masks, axis=0)) >= 0.75 * 96, v  # the figure fills the view, wherever it walked
        assert min(span(m) for m in masks) >= 0.4 * 96, v  # and is large in every frame
    rgb = np.asarray(Image.open(next((folder / "frames").glob("v0_f*.png"))).convert("RGB")).astype(int)
    blue = (rgb[..., 2] - rgb[..., 0] > 60).sum()
    assert blue > 0.02 * 96 * 96  # bone capsules in the preview colour, not grey on white

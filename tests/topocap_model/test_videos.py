import io
import json
import math

import numpy as np
import pytest
import torch

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic.topologies import write_unsplit
from topocap_model.cli import main
from topocap_model.flow.data import VideoWindowDataset, collate_video

torch.set_num_threads(1)


def _renderer_or_skip():
    try:
        from mobjaverse.render import get_backend

        get_backend("pyrender").close()
    except Exception as e:  # noqa: BLE001 - no OpenGL / OSMesa on this machine
        pytest.skip(f"pyrender backend unavailable: {e}")


def test_render_videos_table_resume_and_loader(tmp_path, capsys):
    _renderer_or_skip()
    data = write_unsplit(tmp_path / "d", n=3, frames=9)
    args = ["render-videos", "--data", str(data), "--size", "32", "--clips-per-shard", "2", "--quiet"]
    assert main(args) == 0
    assert "videos written 3" in capsys.readouterr().out
    files = sorted(p.name for p in (data / "videos").glob("*.parquet"))
    assert len(files) == 2 and not list((data / "videos").glob(".*"))
    assert main(args) == 0  # a rerun skips finished tasks
    assert "videos written 0, tasks already done 2" in capsys.readouterr().out
    videos = ShardReader(data, "videos", cache_dir=None)
    clips = ShardReader(data, "clips", cache_dir=None)
    assert len(videos) == 3
    row = videos.raw_row(1)
    assert row["clip_id"] == clips.raw_row(1)["clip_id"] and row["num_frames"] == len(row["frames"]) == 9
    cam = json.loads(row["camera"])
    pose = np.array(cam["pose"])
    assert pose.shape == (4, 4) and np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-5)
    assert 0 < cam["yfov"] < np.pi and cam["size"] == 32
    assert json.loads(row["render"])["renderer"] == "pyrender"
    cams = {tuple(np.round(json.loads(videos.raw_row(i)["camera"])["pose"], 3).ravel()) for i in range(3)}
    assert len(cams) == 3  # a random camera per clip
    ds = VideoWindowDataset(data, image_size=16, window=6, random_crop=False)
    batch = collate_video([ds[0], ds[1]])
    assert batch["frames"].shape == (2, 6, 16, 16, 3) and batch["frames"].dtype == torch.uint8
    assert batch["video_mask"].all() and batch["frames"].float().std() > 0
    # each window carries its video's camera heading: the turn about +Y that takes the camera's view onto -Z
    for k in range(2):
        az = json.loads(videos.raw_row(k)["camera"])["azimuth_deg"]
        turn = float(batch["camera_yaw"][k]) + np.radians(az)
        assert np.isclose(np.cos(turn), 1.0, atol=1e-5), (az, float(batch["camera_yaw"][k]))


def test_several_videos_per_clip_are_all_used_in_training(tmp_path):
    _renderer_or_skip()
    data = write_unsplit(tmp_path / "d", n=1, frames=4)
    args = ["render-videos", "--data", str(data), "--size", "16", "--videos-per-clip", "3", "--quiet"]
    assert main(args) == 0
    videos = ShardReader(data, "videos", cache_dir=None)
    assert len(videos) == 3
    yaws = {round(float(json.loads(videos.raw_row(k)["camera"])["azimuth_deg"]), 3) for k in range(3)}
    ds = VideoWindowDataset(data, image_size=16, window=4, random_crop=True)
    seen = set()
    for epoch in range(12):
        ds.set_epoch(epoch)
        batch = collate_video([ds[0]])
        seen.add(round(-math.degrees(float(batch["camera_yaw"][0])) % 360.0, 1))
    assert len(seen) == 3 and seen == {round(y % 360.0, 1) for y in yaws}  # each of the clip's videos, by epoch
    again = collate_video([ds[0]])
    assert torch.equal(again["frames"], collate_video([ds[0]])["frames"])  # the same for the same epoch
    fixed = VideoWindowDataset(data, image_size=16, window=4, random_crop=False)
    assert len({float(collate_video([fixed[0]])["camera_yaw"][0]) for _ in range(3)}) == 1  # evaluation: the first


def test_flow_results_on_window_clips_with_several_videos(tmp_path):
    """The experiment script end to end at a tiny size: CVAE, clips cut into windows, 2 videos each, flow model,
    tables at temperature 1 and 0."""
    _renderer_or_skip()
    from experiments import flow_results
    from mobjaverse.synthetic.topologies import write_dataset

    data = write_dataset(
        tmp_path / "data", clips_per_topology=2, frames=32, seen=((2, 3, 2, 0, 1),), unseen=((4, 3, 1, 1, 1),)
    )
    out = tmp_path / "out"
    overrides = ["train.steps=3", "train.batch_size=2"]
    look = {"capsule_radius": 0.05, "supersample": 2, "fill": (0.8, 1.0)}
    text = flow_results.run(
        data,
        out,
        0.01,
        0.01,
        "smoke",
        "flow_smoke",
        32,
        0,
        overrides,
        videos_per_clip=2,
        window_clips=16,
        more_clips=1,
        video=look,
    )
    vdata = out / "window_clips_16"
    # more clips: one per training tree (one tree here), cut into its two windows, two videos each, trained on
    # beside the dataset's videos, and kept out of the tables (evaluated on vdata)
    more = ShardReader(out / "more_clips_1", "clips")
    assert set(more.read_column("split").to_pylist()) == {"train"} and len(more) == 2
    assert len(ShardReader(out / "more_clips_1", "videos")) == 4
    for folder in (out / "more_clips_1", out / "window_clips_16"):  # every render has the look asked for
        draw = json.loads(ShardReader(folder, "videos").raw_row(0)["render"])
        assert (draw["capsule_radius"], draw["supersample"]) == (0.05, 2)
    both = ShardReader(out / "flow_data", "clips").read_column("clip_id").to_pylist()
    assert sorted(both) == sorted(
        ShardReader(vdata, "clips").read_column("clip_id").to_pylist() + more.read_column("clip_id").to_pylist()
    )
    assert len(ShardReader(out / "flow_data", "videos")) == len(ShardReader(vdata, "videos")) + 4
    ids = ShardReader(vdata, "clips").read_column("clip_id").to_pylist()
    src = ShardReader(data, "clips")
    pairs = zip(src.read_column("clip_id").to_pylist(), src.read_column("split").to_pylist(), strict=True)
    assert sorted(ids) == sorted(f"{c}-w{k:03d}" for c, s in pairs for k in range(2 if s == "train" else 1))
    assert len(ShardReader(vdata, "videos").read_column("clip_id").to_pylist()) == 2 * len(ids)
    assert not (data / "videos").exists()  # the videos show the windows, not the whole clips
    assert "| flow T=0 |" in text and "| val_unseen | flow | 1 |" in text
    results = json.loads((out / "results.json").read_text())
    assert {r["model"] for r in results["flow"]} >= {"flow", "flow T=0", "rest pose", "first frame held"}


def test_downsample_averages_blocks():
    from topocap_model.videos import downsample

    frames = np.zeros((2, 4, 4, 3), np.uint8)
    frames[0, :2, :2] = [10, 20, 255]  # one whole block
    frames[1, 0, 0, 0] = 255  # one pixel of a block: a quarter of it (63.75)
    frames[1, 2:, 2:, 1] = [[1, 2], [2, 2]]  # 7 / 4 rounds to 2
    out = downsample(frames, 2)
    assert out.shape == (2, 2, 2, 3) and out.dtype == np.uint8
    assert out[0, 0, 0].tolist() == [10, 20, 255] and not out[0].ravel()[3:].any()
    assert out[1, 0, 0].tolist() == [64, 0, 0] and out[1, 1, 1].tolist() == [0, 2, 0]
    assert downsample(frames, 1) is frames
    with pytest.raises(ValueError, match="divide"):
        downsample(frames[:, :3], 2)


def test_video_settings_refuse_bad_looks(tmp_path, capsys):
    from topocap_model.videos import VideoSettings

    for bad in (dict(supersample=0), dict(capsule_radius=0.0), dict(fill=(0.9, 0.5)), dict(fill=(0.0, 1.0))):
        with pytest.raises(ValueError):
            VideoSettings(**bad)
    data = write_unsplit(tmp_path / "d", n=1, frames=2)
    assert main(["render-videos", "--data", str(data), "--supersample", "0", "--quiet"]) != 0
    assert "supersample must be at least 1" in capsys.readouterr().err


def test_fill_sets_the_distance_from_the_lens_and_keeps_the_other_draws():
    from topocap_model.videos import VideoSettings, random_view

    plain = VideoSettings(seed=3)
    framed = VideoSettings(seed=3, fill=(0.8, 1.0))
    for pos, video in [(0, 0), (5, 2), (17, 1)]:
        a, b = random_view(plain, pos, video), random_view(framed, pos, video)
        assert a.replace(distance=b.distance) == b  # lens, angles, colours, seed: the same draws
        # the clip's bounding sphere spans fill = r / (D tan(yfov / 2)) of the height, D = distance * r
        fill = 1.0 / (b.distance * b.sensor_mm / (2.0 * b.focal_mm))
        assert 0.8 <= fill <= 1.0 and b.distance != a.distance


def _foreground(data):
    """Per video: the fraction of pixels unlike the corner pixel (the background), and the height they span."""
    from PIL import Image

    videos = ShardReader(data, "videos", cache_dir=None)
    out = []
    for i in range(len(videos)):
        row = videos.raw_row(i)
        img = np.asarray(Image.open(io.BytesIO(row["frames"][0])).convert("RGB")).astype(int)
        fg = np.abs(img - img[0, 0]).sum(-1) > 30
        rows = np.flatnonzero(fg.any(1))
        out.append((fg.mean(), rows.max() - rows.min() + 1 if rows.size else 0))
    return out


def test_supersampled_thick_and_framed_videos(tmp_path):
    """``--supersample`` is the larger render averaged down; thicker capsules and a fuller framing draw the
    creature larger."""
    _renderer_or_skip()
    from PIL import Image

    from topocap_model.videos import VideoSettings, downsample, render_videos

    def render(name, **kw):
        d = write_unsplit(tmp_path / name, n=2, frames=3)
        render_videos(d, VideoSettings(seed=1, **kw), progress=False)
        return d

    big, small = render("big", size=64), render("small", size=32, supersample=2)
    vb, vs = ShardReader(big, "videos", cache_dir=None), ShardReader(small, "videos", cache_dir=None)
    for i in range(2):
        rb, rs = vb.raw_row(i), vs.raw_row(i)
        for fb, fs in zip(rb["frames"], rs["frames"], strict=True):
            hi = np.asarray(Image.open(io.BytesIO(fb)).convert("RGB"))[None]
            lo = np.asarray(Image.open(io.BytesIO(fs)).convert("RGB"))
            assert lo.shape == (32, 32, 3) and np.array_equal(downsample(hi, 2)[0], lo)
        cb, cs = json.loads(rb["camera"]), json.loads(rs["camera"])
        assert cs["size"] == rs["width"] == 32 and np.isclose(cs["focal_px"], cb["focal_px"] / 2)
        assert np.isclose(cs["yfov"], cb["yfov"]) and cs["pose"] == cb["pose"]
        assert json.loads(rs["render"])["supersample"] == 2
    thin = _foreground(render("thin", size=48))
    thick = _foreground(render("thick", size=48, capsule_radius=0.08))
    assert all(k[0] > 1.5 * t[0] for k, t in zip(thick, thin, strict=True)), (thin, thick)
    half = _foreground(render("half", size=48, fill=(0.5, 0.5)))
    full = _foreground(render("full", size=48, fill=(1.0, 1.0)))
    for h, f in zip(half, full, strict=True):
        assert 1.5 < f[1] / h[1] < 2.5 and f[1] <= 48, (half, full)  # twice the fill, about twice as tall


def test_the_rendered_characters_joints_project_onto_the_character(tmp_path):
    """The recorded camera is the one the frames were drawn with: a window's joints (``joints=True``), projected
    through it, fall on the drawn character (not its background), in random windows of supersampled, framed
    renders too."""
    _renderer_or_skip()
    from topocap_model.visual.joints import image_coordinates

    data = write_unsplit(tmp_path / "d", n=3, frames=10)
    args = [
        "render-videos",
        "--data",
        str(data),
        "--size",
        "48",
        "--supersample",
        "2",
        "--fill",
        "0.8",
        "1.0",
        "--quiet",
    ]
    assert main(args) == 0
    ds = VideoWindowDataset(data, image_size=48, window=6, random_crop=True, seed=2, joints=True)
    on = seen = 0
    for i in range(len(ds)):
        it = ds[i]
        uv = image_coordinates(torch.from_numpy(it["joints_camera"]), it["focal"]).numpy()  # (T, J, 2)
        px = np.floor((uv + 1) * 24).astype(int)
        inside = ((px >= 0) & (px < 48)).all(-1)
        assert inside.mean() > 0.9  # framed: the character is in view
        frames = it["frames"].astype(int)  # (T, 48, 48, 3)
        t_idx, j_idx = np.nonzero(inside)
        colour = frames[t_idx, px[t_idx, j_idx, 1], px[t_idx, j_idx, 0]]  # (n, 3)
        on += int((np.abs(colour - frames[t_idx, 0, 0]).sum(-1) > 30).sum())  # unlike the corner: the character
        seen += len(t_idx)
    assert on >= 0.95 * seen, (on, seen)
    # and a joint's projection moves with it: the first and last frames of a window differ where the clip moves
    uv0 = image_coordinates(torch.from_numpy(ds[0]["joints_camera"]), ds[0]["focal"])
    assert (uv0[0] - uv0[-1]).abs().max() > 1e-3


def test_decoded_frames_are_cached_within_a_bound_and_equal_to_decoding(tmp_path, monkeypatch):
    """The dataset keeps decoded frames (least recently used out first, within ``frame_cache_mb``): a second
    epoch decodes nothing while the cache holds the dataset, the frames equal those decoded afresh, and a bound
    smaller than the dataset keeps the cache at that bound."""
    from experiments.placeholder_videos import write_placeholder_videos
    from topocap_model.flow import data as flow_data

    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=3, frames=10), size=24)
    calls = []
    decode = flow_data.decode_frame
    monkeypatch.setattr(flow_data, "decode_frame", lambda b, size=None: calls.append(1) or decode(b, size))

    def epoch(ds, e):
        ds.set_epoch(e)
        return [ds[i]["frames"] for i in range(len(ds))]

    fresh = VideoWindowDataset(data, image_size=16, window=6, random_crop=True, seed=3, frame_cache_mb=0)
    cached = VideoWindowDataset(data, image_size=16, window=6, random_crop=True, seed=3)
    for e in range(3):
        a, b = epoch(fresh, e), epoch(cached, e)
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    calls.clear()
    epoch(cached, 0)  # the same windows as epoch 0: every frame in the cache
    assert calls == []
    epoch(fresh, 0)
    assert len(calls) == 3 * 6  # without the cache each of the 3 windows decodes its 6 frames
    assert len(cached._cache) <= 3 * 10 and len(fresh._cache) == 0

    one_frame = 16 * 16 * 3 / 2**20  # MiB
    small = VideoWindowDataset(data, image_size=16, window=6, random_crop=True, seed=3, frame_cache_mb=4 * one_frame)
    for e in range(3):
        got = epoch(small, e)
        assert all(np.array_equal(x, y) for x, y in zip(got, epoch(fresh, e), strict=True))
        assert len(small._cache) == 4  # filled to its bound and no further
    with pytest.raises(ValueError, match="frame_cache_mb"):
        VideoWindowDataset(data, image_size=16, window=6, frame_cache_mb=-1)

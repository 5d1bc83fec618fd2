import numpy as np
import pytest
import torch

import experiments.diagnostics  # noqa: F401 (registers the true-joints diagnostic, encoder "joints")
from topocap_model.visual import build_encoder, frames_to_tensor

torch.set_num_threads(1)


def test_frames_to_tensor_and_builtin_encoder():
    frames = np.random.default_rng(0).integers(0, 256, (3, 40, 50, 3), dtype=np.uint8)
    x = frames_to_tensor(frames, 32)
    assert x.shape == (3, 3, 32, 32) and 0 <= float(x.min()) and float(x.max()) <= 1
    enc = build_encoder("builtin", grid=2, width=24)
    tok = enc(x)
    assert tok.shape == (3, 4, 24) and not enc.frozen
    tok.sum().backward()
    assert all(p.grad is not None for p in enc.parameters())
    with pytest.raises(ValueError, match="shape"):
        frames_to_tensor(frames[0], 32)
    with pytest.raises(ValueError, match="unknown visual encoder"):
        build_encoder("clip", grid=2)


def test_dinov2_from_a_local_folder(tmp_path):
    transformers = pytest.importorskip("transformers")
    cfg = transformers.Dinov2Config(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, patch_size=8, image_size=32
    )
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    enc = build_encoder("dinov2", grid=2, path=str(tmp_path / "dino"))
    assert enc.frozen and enc.out_dim == 32 and not list(enc.parameters())  # nothing for the optimiser
    assert enc.state_dict() == {}  # its weights stay in their folder, not in our checkpoints
    x = torch.rand(2, 3, 40, 40)
    tok = enc(x)
    assert tok.shape == (2, 4, 32) and torch.isfinite(tok).all()
    assert torch.equal(enc(x), tok)  # frozen, eval mode: deterministic
    with pytest.raises(ValueError, match="encoder_path"):
        build_encoder("dinov2", grid=2)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        build_encoder("dinov2", grid=2, path=str(tmp_path))


def test_feature_cache_feeds_flow_training(tmp_path, capsys):
    transformers = pytest.importorskip("transformers")
    from experiments.placeholder_videos import write_placeholder_videos
    from mobjaverse.shards import ShardReader
    from mobjaverse.synthetic.topologies import write_unsplit
    from topocap_model.checkpoint import load_model
    from topocap_model.cli import main
    from topocap_model.flow.data import VideoWindowDataset, collate_video

    cfg = transformers.Dinov2Config(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32, patch_size=8, image_size=32
    )
    torch.manual_seed(0)
    transformers.Dinov2Model(cfg).save_pretrained(tmp_path / "dino")
    data = write_placeholder_videos(write_unsplit(tmp_path / "d", n=2, frames=8))
    args = [
        "features",
        "--data",
        str(data),
        "--encoder-path",
        str(tmp_path / "dino"),
        "--grid",
        "2",
        "--image-size",
        "32",
        "--quiet",
    ]
    assert main(args) == 0 and "features of 2 videos" in capsys.readouterr().out
    assert main(args) == 0 and "features of 0 videos" in capsys.readouterr().out  # finished tasks are skipped
    feats = ShardReader(data, "features", cache_dir=None)
    row = feats.raw_row(0)
    assert (row["num_frames"], row["num_tokens"], row["dim"]) == (8, 4, 16) and row["encoder"] == "dinov2:dino"
    ds = VideoWindowDataset(data, use_features=True, window=6, random_crop=False)
    batch = collate_video([ds[0], ds[1]])
    assert batch["features"].shape == (2, 6, 4, 16) and "frames" not in batch
    videos = ShardReader(data, "videos", cache_dir=None)
    by_video = {videos.raw_row(k)["video_id"]: videos.raw_row(k)["camera"] for k in range(len(videos))}
    assert ds.cameras == [by_video[feats.raw_row(k)["video_id"]] for k in range(len(feats))]  # each row's camera
    run = tmp_path / "cvae"
    common = ["batch_size=2", "window=6", "warmup=1", "ckpt_every=100", "log_every=1"]
    assert main(["train", "cvae", "--data", str(data), "--out", str(run), "--quiet", "steps=2", *common]) == 0
    flow = [
        "train",
        "flow",
        "--data",
        str(data),
        "--out",
        str(tmp_path / "flow"),
        "--quiet",
        "steps=2",
        f"cvae_checkpoint={run}",
        "encoder=dinov2",
        f"encoder_path={tmp_path / 'dino'}",
        "grid=2",
        "image_size=32",
        "cached_features=true",
        *common,
    ]
    assert main(flow) == 0
    model, meta = load_model(tmp_path / "flow")
    assert meta["model_config"]["cached_features"] and model.encoder.frozen
    assert not any(k.startswith("encoder.") for k in model.state_dict())  # the backbone stays in its folder


def test_spatial_softmax_gives_position_and_spread_in_frame_coordinates():
    from topocap_model.visual.builtin import spatial_softmax

    logits = torch.full((1, 3, 8, 16), -1e4)
    logits[0, 0, 2, 12] = 0.0  # one pixel: its centre, no spread
    logits[0, 1, 5, 3] = logits[0, 1, 5, 9] = 0.0  # two equal pixels in a row: between them, spread half the gap
    logits[0, 2] = 0.0  # uniform
    kp = spatial_softmax(logits)[0]  # (3, 4)
    assert kp.shape == (3, 4)
    torch.testing.assert_close(kp[0, :2], torch.tensor([12.5 / 8 - 1, 2.5 / 4 - 1]))
    assert float(kp[0, 2:].max()) < 1e-2
    torch.testing.assert_close(kp[1], torch.tensor([6.5 / 8 - 1, 5.5 / 4 - 1, 3 / 8, 0.0]), atol=1e-2, rtol=0)
    xs = (torch.arange(16) + 0.5) / 8 - 1
    torch.testing.assert_close(kp[2, :2], torch.zeros(2), atol=1e-6, rtol=0)
    torch.testing.assert_close(kp[2, 2], xs.square().mean().sqrt(), atol=1e-4, rtol=0)
    # the same picture at twice the resolution gives the same keypoints
    blob = torch.randn(1, 2, 6, 6)
    fine = blob.repeat_interleave(2, 2).repeat_interleave(2, 3)  # (1, 2, 12, 12)
    torch.testing.assert_close(spatial_softmax(fine)[..., :2], spatial_softmax(blob)[..., :2], atol=1e-5, rtol=0)


def test_builtin_encoder_keypoint_token():
    plain = build_encoder("builtin", grid=2, width=24)
    enc = build_encoder("builtin", grid=2, width=24, keypoints=5)
    assert (plain.tokens, enc.tokens, enc.extra_tokens) == (4, 5, 1)
    # the patch path keeps its parameter names, so a checkpoint without keypoints reads the same
    assert set(plain.state_dict()) < set(enc.state_dict())
    x = torch.rand(3, 3, 32, 32)
    tok = enc(x)
    assert tok.shape == (3, 5, 24)
    enc.load_state_dict({**enc.state_dict(), **plain.state_dict()})
    torch.testing.assert_close(enc(x)[:, :4], plain(x))  # the patch tokens are the plain encoder's
    enc(x)[:, 4].square().sum().backward()
    assert enc.heat.weight.grad.abs().sum() > 0 and enc.net[0].weight.grad.abs().sum() > 0
    last = enc.net[-3].weight.grad  # the keypoints read the second stage, not the last
    assert last is None or not last.any()
    with pytest.raises(ValueError, match="keypoints must be >= 0"):
        build_encoder("builtin", grid=2, keypoints=-1)
    with pytest.raises(ValueError, match="feature of the builtin encoder"):
        build_encoder("dinov2", grid=2, path="x", keypoints=4)


def test_builtin_encoder_depth_adds_residual_convolutions_per_stage():
    plain = build_encoder("builtin", grid=2, width=24)
    assert set(build_encoder("builtin", grid=2, width=24, depth=1).state_dict()) == set(plain.state_dict())
    deep = build_encoder("builtin", grid=2, width=24, depth=3, keypoints=2)
    assert len(deep.blocks) == 4 and all(len(b) == 2 for b in deep.blocks)
    # the stride-2 path keeps its names: a depth-1 checkpoint's weights load into it; with the blocks'
    # convolutions zeroed (each block then adds GELU(GroupNorm(0)) = 0), it is the plain encoder again
    deep.load_state_dict({**deep.state_dict(), **plain.state_dict()})
    x = torch.rand(3, 3, 32, 32)
    assert deep(x).shape == (3, 5, 24)
    with torch.no_grad():
        for stage in deep.blocks:
            for block in stage:
                block[0].weight.zero_()
                block[0].bias.zero_()
    torch.testing.assert_close(deep(x)[:, :4], plain(x))
    deep = build_encoder("builtin", grid=2, width=24, depth=2, keypoints=2)
    deep(x)[:, 4].square().sum().backward()  # the keypoints read the second stage after its blocks
    assert deep.blocks[1][0][0].weight.grad.abs().sum() > 0
    assert deep.blocks[2][0][0].weight.grad is None or not deep.blocks[2][0][0].weight.grad.any()
    with pytest.raises(ValueError, match="depth"):
        build_encoder("builtin", grid=2, depth=0)
    with pytest.raises(ValueError, match="feature of the builtin encoder"):
        build_encoder("dinov2", grid=2, path="x", depth=2)


def test_keypoint_token_alone_learns_where_a_square_is():
    """A linear reading of the keypoint token alone (not the patch tokens) finds a square's centre on a noisy
    background to under a pixel after a short training."""
    size, n = 32, 64

    def squares(gen):
        c = torch.randint(4, size - 4, (n, 2), generator=gen)  # centre (x, y) in pixels
        img = torch.rand(n, 3, size, size, generator=gen) * 0.4
        for i, (cx, cy) in enumerate(c.tolist()):
            img[i, :, cy - 3 : cy + 3, cx - 3 : cx + 3] = 1.0
        return img, c.float() * (2.0 / size) - 1.0  # frame coordinates

    torch.manual_seed(0)
    enc = build_encoder("builtin", grid=2, width=16, keypoints=4)
    read = torch.nn.Linear(16, 2)
    opt = torch.optim.Adam([*enc.parameters(), *read.parameters()], lr=3e-3)
    gen = torch.Generator().manual_seed(1)
    img, c = squares(torch.Generator().manual_seed(2))
    with torch.no_grad():
        before = float((read(enc(img)[:, -1]) - c).abs().mean()) * size / 2  # pixels
    for _ in range(150):
        x, y = squares(gen)
        loss = (read(enc(x)[:, -1]) - y).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float((read(enc(img)[:, -1]) - c).abs().mean()) * size / 2
    assert after < 1.0 and after < 0.2 * before, (before, after)


def test_image_coordinates_are_the_cameras_pixels():
    from mobjaverse.render.cameras import Camera, look_at
    from topocap_model.visual.joints import image_coordinates

    rng = np.random.default_rng(3)
    cam = Camera(look_at(np.array([1.0, 0.8, 3.0]), np.zeros(3)), focal_px=37.0, size=48, znear=0.1, zfar=10.0)
    world = rng.normal(0, 0.4, (5, 3))
    pixels, depth = cam.project(world)
    assert (depth > 0).all()
    uv = image_coordinates(torch.from_numpy(cam.camera_points(world)), 2 * 37.0 / 48).numpy()
    np.testing.assert_allclose(48 / 2 * (1 + uv), pixels, rtol=1e-6, atol=1e-6)


def _joint_inputs(n=3, j=6, dim=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(n, j, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, -3.0])  # in front of the camera
    mask = torch.ones(n, j, dtype=torch.bool)
    mask[0, 4:] = False  # a smaller rig in the batch: two padding joints
    parents = torch.tensor([-1, 0, 1, 0, 3, 4]).expand(n, j).clone()
    parents[0, 4:] = -1  # padding
    skel = torch.randn(n, j, dim, generator=g)
    return pts, mask, torch.full((n,), 1.5), pts[:, 0].clone(), torch.full((n,), 0.7), skel, parents


@pytest.mark.parametrize("relations", [True, False])
def test_joint_evidence_encoder_reads_a_set_of_joints(relations):
    torch.manual_seed(0)
    enc = build_encoder("joints", grid=2, width=16, skeleton_dim=8, joint_relations=relations)
    assert enc.reads == "joints" and not enc.frozen and enc.tokens == 4 and enc.relations == relations
    pts, mask, focal, ref, scale, skel, par = _joint_inputs()
    tok = enc(pts, mask, focal, ref, scale, skel, par)
    assert tok.shape == (3, 4, 16) and torch.isfinite(tok).all()
    # padding joints are not read, whatever they hold
    moved = pts.clone()
    moved[0, 4:] = 123.0
    assert torch.allclose(enc(moved, mask, focal, ref, scale, skel, par), tok, atol=1e-6)
    # a set: the same joints in another order (with their structural tokens and parents) give the same tokens
    perm = torch.tensor([2, 0, 3, 1, 4, 5])
    where = torch.argsort(perm)  # old index -> new index
    par_p = torch.where(par[:, perm] >= 0, where[par[:, perm].clamp_min(0)], -1)
    again = enc(pts[:, perm], mask[:, perm], focal, ref, scale, skel[:, perm], par_p)
    assert torch.allclose(again, tok, atol=1e-5)
    # which joint a point is matters: the same points with the structural tokens swapped read differently
    assert not torch.allclose(enc(pts, mask, focal, ref, scale, skel[:, perm], par), tok, atol=1e-3)
    if relations:  # and so does the tree: the same points under other parents read differently
        other = torch.tensor([-1, 0, 0, 0, 0, 0]).expand_as(par)
        assert not torch.allclose(enc(pts, mask, focal, ref, scale, skel, other), tok, atol=1e-3)
        with pytest.raises(ValueError, match="parent"):
            enc(pts, mask, focal, ref, scale, skel)
    tok.square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


def test_the_joint_relations_are_the_bones():
    enc = build_encoder("joints", grid=2, width=16, skeleton_dim=8, joint_depth=True)
    pts, mask, focal, ref, scale, skel, par = _joint_inputs()
    seen = {}
    enc.point.register_forward_hook(lambda m, args, out: seen.update(inputs=args[0]))  # (returns None)
    enc(pts, mask, focal, ref, scale, skel, par)
    feats = enc.features(pts, focal, ref, scale)  # (N, J, 5)
    got = seen["inputs"]  # (N, J, 10): the points, then the bones
    torch.testing.assert_close(got[1, :, :5], feats[1])
    torch.testing.assert_close(got[1, 4, 5:], feats[1, 4] - feats[1, 3])  # joint 4's parent is 3
    assert got[1, 0, 5:].abs().max() == 0 and got[0, 4:].abs().max() == 0  # the root's bone; padding


def test_the_2d_reading_sees_only_the_image_and_the_3d_one_sees_depth():
    """Points moved along their own rays (each to a new depth) project to the same pixels: the 2D reading cannot
    tell them apart, the 3D one can."""
    pts, mask, focal, ref, scale, skel, par = _joint_inputs(seed=1)
    along = pts * torch.linspace(0.8, 1.3, pts.shape[1])[None, :, None]  # every joint to another depth, same ray
    torch.manual_seed(0)
    flat = build_encoder("joints", grid=2, width=16, skeleton_dim=8)
    assert torch.allclose(
        flat(along, mask, focal, ref, scale, skel, par), flat(pts, mask, focal, ref, scale, skel, par), atol=1e-5
    )
    torch.manual_seed(0)
    deep = build_encoder("joints", grid=2, width=16, skeleton_dim=8, joint_depth=True)
    feats = deep.features(pts, focal, ref, scale)
    assert feats.shape == (3, 6, 5)
    torch.testing.assert_close(feats[..., 2:], (pts - ref[:, None]) / scale[:, None, None])
    assert not torch.allclose(
        deep(along, mask, focal, ref, scale, skel, par), deep(pts, mask, focal, ref, scale, skel, par), atol=1e-3
    )


def test_joint_encoder_refusals():
    with pytest.raises(ValueError, match="skeleton_dim"):
        build_encoder("joints", grid=2)
    with pytest.raises(ValueError, match="joint_depth"):
        build_encoder("builtin", grid=2, joint_depth=True)
    with pytest.raises(ValueError, match="keypoints"):
        build_encoder("joints", grid=2, keypoints=2, skeleton_dim=8)
    with pytest.raises(ValueError, match="depth"):
        build_encoder("joints", grid=2, depth=3, skeleton_dim=8)
    with pytest.raises(ValueError, match="joint_noise"):
        build_encoder("builtin", grid=2, joint_noise=0.1)
    with pytest.raises(ValueError, match="noise"):
        build_encoder("joints", grid=2, skeleton_dim=8, joint_noise=-0.1)


def test_the_joints_reading_with_noise_jitters_the_image_positions():
    """``joint_noise``: the image positions get Gaussian noise of that standard deviation (a detector's error);
    the depth part of the 3D reading does not."""
    pts, mask, focal, ref, scale, _, _ = _joint_inputs(n=2000, j=6)
    exact = build_encoder("joints", grid=2, width=16, skeleton_dim=8, joint_depth=True)
    noisy = build_encoder("joints", grid=2, width=16, skeleton_dim=8, joint_depth=True, joint_noise=0.05)
    torch.manual_seed(0)
    a, b = exact.features(pts, focal, ref, scale), noisy.features(pts, focal, ref, scale)
    diff = b - a
    assert torch.equal(diff[..., 2:], torch.zeros_like(diff[..., 2:]))  # depth untouched
    assert float(diff[..., :2].std()) == pytest.approx(0.05, rel=0.03) and abs(float(diff[..., :2].mean())) < 2e-3


def test_coordinate_channels_are_the_spatial_softmax_grid():
    from topocap_model.visual.builtin import spatial_softmax
    from topocap_model.visual.keypoints import coordinate_channels

    grid = coordinate_channels(2, 4, 6)
    assert grid.shape == (2, 2, 4, 6)
    for y, x in [(0, 0), (3, 5), (1, 4)]:
        logits = torch.full((1, 1, 4, 6), -1e4)
        logits[0, 0, y, x] = 0.0  # all the weight on one pixel: its position is that pixel's centre
        kp = spatial_softmax(logits)[0, 0]
        assert torch.allclose(kp[:2], grid[0, :, y, x], atol=1e-5)
    assert torch.allclose(grid[0, 0, 0], (torch.arange(6) + 0.5) / 3 - 1)  # +x right, pixel centres
    assert torch.allclose(grid[0, 1, :, 0], (torch.arange(4) + 0.5) / 2 - 1)  # +y down


def _keypoint_rig(n=3, j=5, dim=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    skel = torch.randn(n, j, dim, generator=g)
    mask = torch.ones(n, j, dtype=torch.bool)
    mask[0, 3:] = False  # a smaller rig in the batch: two padding joints
    parents = torch.tensor([-1, 0, 1, 0, 3]).expand(n, j).clone()
    parents[0, 3:] = -1
    return skel, mask, parents


def test_keypoint_encoder_finds_a_map_per_joint_of_any_rig():
    torch.manual_seed(0)
    enc = build_encoder("keypoints", grid=2, width=16, skeleton_dim=8, depth=2)
    assert enc.reads == "frames_and_rig" and not enc.frozen and enc.tokens == 8
    frames = torch.rand(3, 3, 32, 32)
    skel, mask, parents = _keypoint_rig()
    tok, kp = enc(frames, skel, mask, parents)
    assert tok.shape == (3, 8, 16) and kp.shape == (3, 5, 4) and torch.isfinite(tok).all()
    assert (kp[..., :2].abs() <= 1).all() and (kp[..., 2:] > 0).all()  # inside the frame, with a spread
    logits, _ = enc.heat_maps(frames, skel)
    assert logits.shape == (3, 5, 8, 8)  # a quarter of the frame's resolution, one map per joint
    # the padding joints' maps and places are not read
    other = skel.clone()
    other[0, 3:] = 50.0
    tok2, kp2 = enc(frames, other, mask, parents)
    assert torch.allclose(tok2, tok, atol=1e-5) and torch.allclose(kp2[:, :3], kp[:, :3])
    # each joint's map is its own: another joint's structural token moves only that joint's keypoint
    other = skel.clone()
    other[1, 2] = torch.randn(8)
    _, kp3 = enc(frames, other, mask, parents)
    assert not torch.allclose(kp3[1, 2], kp[1, 2]) and torch.allclose(kp3[1, [0, 1, 3, 4]], kp[1, [0, 1, 3, 4]])
    # a rig with more joints works with the same weights
    skel7, mask7, parents7 = (
        skel[:, [0, 1, 2, 3, 4, 1, 2]],
        torch.ones(3, 7, dtype=torch.bool),
        torch.tensor([-1, 0, 1, 0, 3, 4, 5]).expand(3, 7),
    )
    tok7, kp7 = enc(frames, skel7, mask7, parents7)
    assert tok7.shape == (3, 8, 16) and kp7.shape == (3, 7, 4)
    (tok.square().sum() + kp.square().sum()).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())


def test_keypoint_encoder_learns_which_joint_is_where():
    """Two joints told apart only by their structural tokens, a red and a blue square at random places on a noisy
    background: trained on the squared distance alone, each joint's keypoint goes to its own square, to about a
    pixel."""
    size, n = 32, 48

    def scene(gen):
        c = torch.randint(4, size - 4, (n, 2, 2), generator=gen)  # (frame, joint, (x, y)) in pixels
        img = torch.rand(n, 3, size, size, generator=gen) * 0.3
        for i in range(n):
            for j, colour in enumerate(([1.0, 0.1, 0.1], [0.1, 0.1, 1.0])):
                x, y = c[i, j].tolist()
                img[i, :, y - 2 : y + 2, x - 2 : x + 2] = torch.tensor(colour)[:, None, None]
        return img, (c.float() + 0.0) * (2.0 / size) - 1.0  # frame coordinates of the squares' centres

    torch.manual_seed(0)
    enc = build_encoder("keypoints", grid=2, width=16, skeleton_dim=4)
    skel = torch.eye(4)[:2][None].expand(n, -1, -1)  # joint 0 and joint 1
    mask, parents = torch.ones(n, 2, dtype=torch.bool), torch.tensor([-1, 0]).expand(n, 2)
    opt = torch.optim.Adam(enc.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(1)
    img, c = scene(torch.Generator().manual_seed(2))

    def error(x, want):  # mean distance in pixels
        return float((enc(x, skel, mask, parents)[1][..., :2] - want).norm(dim=-1).mean()) * size / 2

    with torch.no_grad():
        before = error(img, c)
    for _ in range(200):
        x, y = scene(gen)
        loss = (enc(x, skel, mask, parents)[1][..., :2] - y).square().sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after, swapped = error(img, c), error(img, c.flip(1))
    assert after < 1.5 and after < 0.2 * before and swapped > 4 * after, (before, after, swapped)


def test_keypoint_encoder_refusals():
    with pytest.raises(ValueError, match="skeleton_dim"):
        build_encoder("keypoints", grid=2, width=16)
    with pytest.raises(ValueError, match="no count of soft keypoints"):
        build_encoder("keypoints", grid=2, width=16, skeleton_dim=8, keypoints=3)
    with pytest.raises(ValueError, match="joint_depth"):
        build_encoder("keypoints", grid=2, width=16, skeleton_dim=8, joint_depth=True)

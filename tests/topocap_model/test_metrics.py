import math

import pytest
import torch

from topocap_model import metrics as M


def _line(n_frames=4):
    """One sample, 3 joints (2 real: a 1 m vertical bone, 1 padded), rest extent 2 m."""
    rest = torch.tensor([[[0.0, 0, 0], [0, 2, 0], [0, 0, 0]]])
    pos = rest[:, None].repeat(1, n_frames, 1, 1)  # (1, T, 3, 3)
    jm = torch.tensor([[True, True, False]])
    fm = torch.ones(1, n_frames, dtype=torch.bool)
    fm[0, -1] = False  # the last frame is padding
    par = torch.tensor([[-1, 0, -1]])
    return rest, pos, jm, fm, par


def test_mm_scale_uses_rest_extent():
    rest, _, jm, _, _ = _line()
    assert M.mm_scale(rest, jm).tolist() == [500.0]  # 2 m -> 1000 mm
    assert M.mm_scale(rest, jm, extent_mm=100).tolist() == [50.0]


def test_mpjpe_known_value_and_masks():
    rest, true, jm, fm, _ = _line()
    pred = true + torch.tensor([0.1, 0, 0])
    pred[:, :, 2] += 100.0  # padded joint: ignored
    pred[:, -1] += 100.0  # padded frame: ignored
    assert M.mpjpe(pred, true, jm, fm, M.mm_scale(rest, jm)).item() == pytest.approx(50.0)


def test_pose_and_travel_split_the_position_error():
    rest, true, jm, fm, _ = _line()
    scale = M.mm_scale(rest, jm)  # 500 per metre
    shifted = true + torch.tensor([0.3, 0.0, 0.4])  # the whole skeleton 0.5 m off: travel only
    shifted[:, :, 2] += 9.0  # padded joint: ignored (also in the centroid)
    shifted[:, -1] += 9.0  # padded frame: ignored
    pose, travel = M.pose_and_travel(shifted, true, jm, fm, scale)
    assert pose.item() == pytest.approx(0.0, abs=1e-4) and travel.item() == pytest.approx(250.0)
    assert M.mpjpe(shifted, true, jm, fm, scale).item() == pytest.approx(250.0)
    bent = true.clone()
    bent[:, :, 1] += torch.tensor([0.2, 0.0, 0.0])  # the child joint 0.2 m aside: the centroid moves 0.1 m
    pose, travel = M.pose_and_travel(bent, true, jm, fm, scale)
    assert travel.item() == pytest.approx(50.0) and pose.item() == pytest.approx(50.0)  # each joint 0.1 m off centred
    # squared errors split exactly: mean |e|^2 = |mean e|^2 + mean |e - mean e|^2
    g = torch.Generator().manual_seed(0)
    pred = true + torch.randn(true.shape, generator=g) * 0.1
    pred[:, :, 2] = 0.0
    e = (pred - true)[:, :3][:, :, :2]  # real frames and joints
    c = e.mean(2, keepdim=True)
    torch.testing.assert_close(e.square().sum(-1).mean(), c.square().sum(-1).mean() + (e - c).square().sum(-1).mean())
    pose, travel = M.pose_and_travel(pred, true, jm, fm, scale)
    torch.testing.assert_close(travel, c[:, :, 0].norm(dim=-1).mean(1) * 500)
    torch.testing.assert_close(pose, (e - c).norm(dim=-1).mean((1, 2)) * 500)


def test_travel_along_view_splits_by_the_cameras_axes():
    import numpy as np

    from mobjaverse.render.cameras import look_at
    from topocap_model.flow.heading import camera_yaw

    rest, true, jm, fm, _ = _line()
    scale = M.mm_scale(rest, jm)  # 500 per metre
    eye = np.array([3.0 * math.sin(math.radians(30)), 1.2, 3.0 * math.cos(math.radians(30))])  # up and to one side
    pose = look_at(eye, np.zeros(3))
    yaw = torch.tensor([camera_yaw({"pose": pose.tolist()})], dtype=torch.float32)
    flat = lambda v: torch.tensor([v[0], 0.0, v[2]], dtype=torch.float32) / float(np.hypot(v[0], v[2]))  # noqa: E731
    view, right = flat(-pose[:3, 2]), flat(pose[:3, 0])
    for shift, want in (
        (0.4 * view, [0, 0, 200]),
        (0.2 * right, [100, 0, 0]),
        (torch.tensor([0, 0.1, 0]), [0, 50, 0]),
        (0.4 * view + 0.2 * right, [100, 0, 200]),
    ):
        moved = true + shift
        moved[:, :, 2] += 9.0  # padded joint: ignored
        moved[:, -1] += 9.0  # padded frame: ignored
        got = M.travel_along_view(moved, true, jm, fm, scale, yaw)
        torch.testing.assert_close(got, torch.tensor([want], dtype=torch.float32), atol=1e-3, rtol=1e-4)
    # a bent joint moves the centroid across the view only when the bend is
    bent = true.clone()
    bent[:, :, 1] += 0.2 * right  # the child 0.2 m to the camera's right: the centroid 0.1 m
    torch.testing.assert_close(
        M.travel_along_view(bent, true, jm, fm, scale, yaw), torch.tensor([[50.0, 0, 0]]), atol=1e-3, rtol=1e-4
    )


def test_mpjve_known_value():
    rest, true, jm, fm, _ = _line(5)
    t = torch.arange(5, dtype=torch.float32)[None, :, None, None]
    pred = true + t * torch.tensor([0.0, 0.0, 0.01])  # drifts 1 cm per frame
    pred[:, -1] += 7.0  # the padded frame's jump is ignored
    assert M.mpjve(pred, true, jm, fm, M.mm_scale(rest, jm)).item() == pytest.approx(5.0, rel=1e-5)
    assert M.mpjve(true, true, jm, fm, M.mm_scale(rest, jm)).item() == 0.0


def test_geodesic_known_value():
    _, _, jm, fm, _ = _line()
    q = torch.zeros(1, 4, 3, 4)
    q[..., 0] = 1
    r = q.clone()
    r[..., 0] = math.cos(math.pi / 4)
    r[..., 1] = math.sin(math.pi / 4)  # 90 degrees about x
    r[:, :, 2] = torch.tensor([0.0, 1, 0, 0])  # padded joint at 180 degrees: ignored
    assert M.geodesic(r, q, jm, fm).item() == pytest.approx(math.pi / 2, rel=1e-5)
    assert M.geodesic(-q, q, jm, fm).item() == pytest.approx(0.0, abs=1e-3)  # double cover


def test_chamfer_shift_and_cross_topology():
    rest = torch.tensor([[[0.0, 0, 0], [0, 1, 0]]])
    pos = rest[:, None]  # (1, 1, 2, 3)
    par = torch.tensor([[-1, 0]])
    jm = torch.ones(1, 2, dtype=torch.bool)
    fm = torch.ones(1, 1, dtype=torch.bool)
    same = M.chamfer_skeletons(pos, par, jm, pos, par, jm, fm, rest)
    assert same.item() == pytest.approx(0.0, abs=1e-6)
    shifted = M.chamfer_skeletons(pos + torch.tensor([0, 0, 0.2]), par, jm, pos, par, jm, fm, rest)
    assert shifted.item() == pytest.approx(0.2, rel=1e-5)
    # a 3-joint chain along the same bone: pred points at eighths, true at quarters
    pred = torch.tensor([[[[0.0, 0, 0], [0, 0.5, 0], [0, 1, 0]]]])
    cd = M.chamfer_skeletons(
        pred, torch.tensor([[-1, 0, 1]]), torch.ones(1, 3, dtype=torch.bool), pos, par, jm, fm, rest
    )
    assert cd.item() == pytest.approx(0.5 * 4 * 0.125 / 9, rel=1e-5)


def test_skeleton_points_masks_padding():
    _, pos, jm, _, par = _line(1)
    pts, mask = M.skeleton_points(pos, par, jm, bone_samples=1)
    assert pts.shape == (1, 1, 6, 3)
    assert mask.tolist() == [[True, True, False, False, True, False]]  # joints, then one sample per bone
    assert pts[0, 0, 4].tolist() == [0.0, 1.0, 0.0]

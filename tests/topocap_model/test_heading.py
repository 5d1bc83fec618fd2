"""The camera's heading frame (topocap_model.flow.heading): the turn a camera gives, and the rig turned by it."""

import json
import math

import numpy as np
import pytest
import torch

from mobjaverse.render.cameras import fit_cameras
from topocap_model import kinematics as K
from topocap_model import rotations as R
from topocap_model.flow.heading import camera_yaw, turn_rig, yaw_quaternion

from .helpers import batch_from_clips, make_clips


@pytest.mark.parametrize("azimuth", [0.0, 37.0, 90.0, 181.0, 300.0])
@pytest.mark.parametrize("elevation", [-5.0, 30.0])
def test_the_camera_yaw_turns_its_view_onto_minus_z(azimuth, elevation):
    points = np.random.default_rng(0).normal(size=(20, 3))
    cam = fit_cameras(points, views=1, azimuth_deg=azimuth, elevation_deg=elevation)[0]
    yaw = camera_yaw(json.dumps({"pose": cam.pose.tolist()}))
    assert math.cos(yaw + math.radians(azimuth)) == pytest.approx(1.0, abs=1e-9)  # the renderer's azimuth, undone
    forward = -np.asarray(cam.pose)[:3, 2]
    turned = R.rotate(yaw_quaternion(torch.tensor([yaw], dtype=torch.float64)), torch.from_numpy(forward)[None])[0]
    horizontal = turned[[0, 2]] / turned[[0, 2]].norm()
    assert torch.allclose(horizontal, torch.tensor([0.0, -1.0], dtype=torch.float64), atol=1e-9)
    assert float(turned[1]) == pytest.approx(forward[1])  # the elevation is kept
    per_frame = camera_yaw({"pose": [np.eye(4).tolist(), cam.pose.tolist()]}, frame=1)
    assert per_frame == pytest.approx(yaw)


def test_unknown_and_degenerate_cameras():
    assert camera_yaw(json.dumps({"placeholder": True})) is None
    down = np.eye(4)
    down[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looking down -Y, the image's top along -Z
    assert math.cos(camera_yaw({"pose": down.tolist()})) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="4x4"):
        camera_yaw({"pose": [[1, 0], [0, 1]]})


def test_turning_the_rig_turns_the_posed_character_and_keeps_the_motion():
    batch = batch_from_clips(make_clips(3, joints=(5, 9, 7), frames=6), dtype=torch.float64)
    yaw = torch.tensor([0.3, -2.0, 3.1], dtype=torch.float64)
    turned = turn_rig(batch, yaw)
    assert turned["rotations"] is batch["rotations"] and turned["offsets"] is batch["offsets"]

    def fk(b):
        return K.forward_doubling(b["parents"], b["rest_rotations"], b["rest_positions"], b["rotations"], b["offsets"])

    (g_rot, g_pos), (g_rot2, g_pos2) = fk(batch), fk(turned)
    q = yaw_quaternion(yaw)[:, None, None]  # (B, 1, 1, 4)
    pivot = batch["rest_positions"][:, None, :1]  # (B, 1, 1, 3)
    real = batch["joint_mask"][:, None, :, None]
    want_pos = pivot + R.rotate(q, g_pos - pivot)
    assert torch.allclose(torch.where(real, g_pos2, 0), torch.where(real, want_pos, 0), atol=1e-7)  # float32 data
    want_rot = R.mul(q.expand_as(g_rot), g_rot)
    dots = (torch.where(real, g_rot2, 0) * torch.where(real, want_rot, 0)).sum(-1).abs()
    assert torch.allclose(dots[real[..., 0].expand_as(dots)], torch.ones(()).double(), atol=1e-7)
    pad = ~batch["joint_mask"]  # padding joints are left as the loader made them
    assert torch.equal(turned["rest_rotations"][pad], batch["rest_rotations"][pad])
    assert torch.equal(turned["rest_positions"][pad], batch["rest_positions"][pad])

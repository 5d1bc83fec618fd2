"""A visual encoder that finds each of the rig's joints in the frame, as a 2D keypoint detector does, and reads the
frame's pose from where it put them.

Why: the true-joints diagnostic (:mod:`.joints`) shows that the flow model reads a pose from the joints' image
positions alone (benchmarks/results/topocap-log.md: the 2D reading's pose error near the CVAE's floor), while from
the built-in encoder's pooled patch tokens it never does. This encoder puts that reading behind a detector, so
that it works on pixels, and so on a user's video:

1. **Features.** The built-in encoder's four convolutional stages (:meth:`.builtin.BuiltinEncoder.stages`, at
   strides 2 to 16) and a top-down path (a feature pyramid: the deeper maps projected, upsampled and added to the
   shallower ones) give a map at a quarter of the frame's resolution that has seen the whole frame, plus the
   pixel's normalised position (two coordinate channels) projected with it into the keys.
2. **Heat maps, one per joint.** Which joint is which comes from the rig: each joint's query is the frozen CVAE's
   structural token of that joint (on the rig in the camera's heading frame, where a joint's rest place tells
   which side of the image it is likely on), projected to the key width, plus a projection of the frame's
   pooled features (how the character stands in this frame). A joint's heat map is the scaled dot product of its
   query with every pixel's key, so any rig, of any joint count, gets one map per joint.
3. **Soft keypoints.** A spatial softmax of each map (:func:`.builtin.spatial_softmax`) gives the joint's image
   position ``(u, v)`` in the normalised image coordinates of :func:`.joints.image_coordinates` (-1 to 1 across
   the frame, +v down) and the spread of the map about it: differentiable, at sub-pixel precision.
4. **Tokens.** The detected positions go through the true-joints diagnostic's 2D reading (each point with its
   bone to its parent's, one self-attention over the frame's joints, ``grid**2`` learned queries gathering them:
   :meth:`.joints.JointEvidenceEncoder.read_points`), after the last stage's pooled patch tokens (what the
   points leave out: how large the character is in the frame, which says how far away it is). A frame gives
   ``2 * grid**2`` tokens.

The detector learns from the labels a rendered video comes with: ``model.w_keypoints`` weighs the squared
distance of the detections from the true image positions of the joints (the recorded camera's projection of
the clip's joints), over the frames with video and the joints inside the frame
(:func:`topocap_model.flow.locate.joint_location_error`); the flow model's other losses reach it through the
reading. At inference it needs only the frames and the rig, so ``topocap animate`` can use it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .base import VisualEncoder
from .builtin import BuiltinEncoder, pixel_centres, spatial_softmax
from .joints import JointEvidenceEncoder


def coordinate_channels(n: int, h: int, w: int, device=None, dtype=None) -> torch.Tensor:
    """``(n, 2, h, w)``: each pixel centre's normalised ``(x, y)`` (-1 to 1 across the map, +y down), the grid
    :func:`.builtin.spatial_softmax` measures positions on."""
    ys, xs = pixel_centres(h, device, dtype), pixel_centres(w, device, dtype)
    grid = torch.stack([xs[None, :].expand(h, w), ys[:, None].expand(h, w)], 0)  # (2, h, w)
    return grid[None].expand(n, -1, -1, -1)


class KeypointEncoder(VisualEncoder):
    """Frames ``(N, 3, H, W)`` and each frame's rig -> tokens ``(N, 2 * grid**2, width)`` and soft keypoints
    ``(N, J, 4)``; see the module docstring.

    Args:
        width: token width (the built-in backbone's last stage; the heat maps' keys are ``width // 2`` wide).
        grid: ``grid**2`` tokens from the joints' reading and as many pooled patch tokens per frame.
        skeleton_dim: width of the structural tokens that say which joint is which (the CVAE's ``dim``).
        depth: convolutions per backbone stage (:class:`.builtin.BuiltinEncoder`).
        heads: attention heads of the joints' reading.
    """

    frozen = False
    reads = "frames_and_rig"

    def __init__(self, width: int = 64, grid: int = 4, skeleton_dim: int = 64, depth: int = 1, heads: int = 2):
        super().__init__()
        self.out_dim, self.grid = width, grid
        self.extra_tokens = grid * grid  # the joints' reading's tokens, after the patch tokens
        self.backbone = BuiltinEncoder(width, grid, 0, depth)
        self.key_dim = kd = max(8, width // 2)
        self.lateral = nn.ModuleList(nn.Conv2d(c, kd, 1) for c in self.backbone.channels[1:])  # strides 4, 8, 16
        self.smooth = nn.Sequential(nn.Conv2d(kd, kd, 3, padding=1), nn.GroupNorm(math.gcd(8, kd), kd), nn.GELU())
        self.keys = nn.Conv2d(kd + 2, kd, 1)
        self.query = nn.Sequential(
            nn.LayerNorm(skeleton_dim), nn.Linear(skeleton_dim, kd), nn.GELU(), nn.Linear(kd, kd)
        )
        self.frame_query = nn.Linear(width, kd)
        self.reader = JointEvidenceEncoder(width, grid, skeleton_dim, depth=False, heads=heads, relations=True)

    def feature_map(self, maps: list[torch.Tensor]) -> torch.Tensor:
        """The top-down map ``(N, key_dim, H/4, W/4)`` of the backbone's stage maps (strides 2, 4, 8, 16)."""
        x = self.lateral[2](maps[3])
        for level in (1, 0):  # strides 8, then 4
            skip = self.lateral[level](maps[level + 1])
            x = skip + F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        return self.smooth(x)

    def heat_maps(self, frames: torch.Tensor, skeleton: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-joint heat-map logits ``(N, J, H/4, W/4)`` of ``frames (N, 3, H, W)`` for the joints whose
        structural tokens are ``skeleton (N, J, skeleton_dim)``, and the last stage's map (for the patch tokens)."""
        maps = self.backbone.stages(frames)
        fmap = self.feature_map(maps)  # (N, kd, h, w)
        n, _, h, w = fmap.shape
        keys = self.keys(torch.cat([fmap, coordinate_channels(n, h, w, fmap.device, fmap.dtype)], 1))  # (N, kd, h, w)
        pooled = maps[3].mean((2, 3))  # (N, width)
        q = self.query(skeleton.to(keys.dtype)) + self.frame_query(pooled)[:, None]  # (N, J, kd)
        logits = torch.einsum("njc,nchw->njhw", q, keys) / math.sqrt(self.key_dim)
        return logits, maps[3]

    def forward(
        self, frames: torch.Tensor, skeleton: torch.Tensor, joint_mask: torch.Tensor, parents: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Tokens ``(N, 2 * grid**2, width)`` (the patch tokens, then the joints' reading) and soft keypoints
        ``(N, J, 4)`` (``u, v`` and the spreads, :func:`.builtin.spatial_softmax`) of ``N`` frames.

        Args:
            frames: ``(N, 3, H, W)`` in [0, 1].
            skeleton: ``(N, J, skeleton_dim)`` each joint's structural token.
            joint_mask: ``(N, J)`` True for the rig's real joints.
            parents: ``(N, J)`` each joint's parent (-1 for the root and padding).
        """
        logits, last = self.heat_maps(frames, skeleton)
        kp = spatial_softmax(logits)  # (N, J, 4)
        joints = self.reader.read_points(kp[..., :2].to(last.dtype), joint_mask, skeleton, parents)  # (N, P, C)
        return torch.cat([self.backbone.patch_tokens(last), joints], 1), kp

"""The true-joints reading: a diagnostic stand-in for the visual encoder that is given, instead of the video's
pixels, the clip's own joints as the video's camera sees them.

It answers one question about the flow model: when it fails to read a motion from a video, is it the pixels
(the visual encoder cannot find the joints in the frames) or the rest of the model (the refiner, the DiT and the
regression head cannot turn even perfectly known joints into the CVAE's latent)? With ``model.encoder=joints``
the flow model trains and is evaluated exactly as with a visual encoder (the same windows, cameras, keyframe
masking, heading frame, losses and tables) except that each frame's tokens come from here.

Per frame and joint it reads the joint's image position ``(u, v)`` under the recorded camera (the normalised
image coordinates of :func:`image_coordinates`: what a perfect 2D keypoint detector would give, including
the travel across the frame and, through the size of the projected skeleton, towards the camera) and, with
``depth``, also its position in the camera's frame relative to the window's first root position, in rest
extents (what a perfect 3D reading would give: no depth ambiguity). Which joint a point is comes from the
frozen CVAE's structural token of that joint (:meth:`topocap_model.cvae.GraphCVAE.skeleton_tokens`, on the rig
turned into the camera's heading frame), so the reading works on any rig. Each joint becomes a token (an MLP of
its point plus its projected structural token), and ``grid**2`` learned queries attend over the frame's joints
(padding joints masked), so a frame gives the same number of tokens as a visual encoder, whatever the rig.
With ``relations`` (the default) the pose is made explicit before that: each joint's point comes with its
difference from its parent's (the bone as the camera sees it; zero at the root), and one self-attention block
over the frame's joints lets every joint's token see the others. Without them a pose can only be read from
the set of absolute points through the pooling.

It needs the ``joints_camera`` and ``focal`` batch keys (:class:`topocap_model.flow.data.VideoWindowDataset`
with ``joints=True``, which the flow model's loaders set for this encoder), so it cannot read a user's video:
``topocap animate`` refuses such a model.
"""

from __future__ import annotations

import torch
from torch import nn

from ..attention import AttnBlock, FFBlock
from .base import VisualEncoder

#: Nearest depth (metres along the view) a joint is projected at; a joint behind the camera is clamped to it.
MIN_DEPTH = 1e-4


def image_coordinates(camera_points: torch.Tensor, focal: torch.Tensor) -> torch.Tensor:
    """Normalised image coordinates ``(..., 2)`` of points ``(..., 3)`` in an OpenGL camera's frame (in front of
    the camera means z < 0): -1 to 1 across the frame, +u right, +v down, so that pixel ``(px, py)`` of a square
    image of ``S`` pixels is ``S/2 * (1 + u, 1 + v)`` (:meth:`mobjaverse.render.cameras.Camera.project`).

    ``focal`` is the focal length in half image widths (``2 * focal_px / S``), a number or a tensor that broadcasts
    against ``camera_points.shape[:-1]``."""
    depth = (-camera_points[..., 2]).clamp_min(MIN_DEPTH)
    return torch.stack([focal * camera_points[..., 0] / depth, -focal * camera_points[..., 1] / depth], -1)


class JointEvidenceEncoder(VisualEncoder):
    """True joints of a frame ``(N, J, 3)`` (camera frame, metres) -> tokens ``(N, grid**2, width)``; see the
    module docstring.

    Args:
        width: token width.
        grid: ``grid**2`` tokens per frame (learned queries over the frame's joints).
        skeleton_dim: width of the structural tokens that say which joint a point is (the CVAE's ``dim``).
        depth: also read each joint's camera-frame position (3D), not its image position alone (2D).
        heads: attention heads (``width`` must divide by it).
        relations: each point's difference from its parent's, and self-attention over the frame's joints.
        noise: standard deviation of Gaussian noise added to every image position ``(u, v)`` (normalised image
            units, 2 across the frame; 0: exact), in training and evaluation alike: how precisely a 2D keypoint
            detector would have to find the joints for the reading to work.
    """

    frozen = False
    reads = "joints"

    def __init__(
        self,
        width: int = 64,
        grid: int = 4,
        skeleton_dim: int = 64,
        depth: bool = False,
        heads: int = 2,
        relations: bool = True,
        noise: float = 0.0,
    ):
        super().__init__()
        if noise < 0:
            raise ValueError(f"noise (the image positions' standard deviation) must be >= 0, got {noise}")
        self.out_dim, self.grid, self.depth, self.relations = width, grid, bool(depth), bool(relations)
        self.noise = float(noise)
        n_in = (5 if depth else 2) * (2 if relations else 1)
        self.point = nn.Sequential(nn.Linear(n_in, width), nn.GELU(), nn.Linear(width, width))
        self.role = nn.Sequential(nn.LayerNorm(skeleton_dim), nn.Linear(skeleton_dim, width))
        self.joint_attn = AttnBlock(width, heads) if relations else None
        self.joint_ff = FFBlock(width, 2.0)
        self.queries = nn.Parameter(torch.randn(grid * grid, width) * 0.02)
        self.gather = AttnBlock(width, heads, context_dim=width)  # (the joints' tokens layer-normed too)
        self.out_ff = FFBlock(width, 2.0)

    def features(
        self, camera_points: torch.Tensor, focal: torch.Tensor, reference: torch.Tensor, scale: torch.Tensor
    ) -> torch.Tensor:
        """``(N, J, 2|5)``: the image coordinates and, with ``depth``, ``(p - reference) / scale`` (camera frame).

        ``camera_points (N, J, 3)``, ``focal (N,)``, ``reference (N, 3)`` (the window's first root position in
        the same camera frame), ``scale (N,)`` (the rig's rest extent, metres)."""
        uv = image_coordinates(camera_points, focal[:, None])  # (N, J, 2)
        if self.noise > 0:  # a detector's error: the image positions jittered, in training and in evaluation alike
            uv = uv + self.noise * torch.randn_like(uv)
        if not self.depth:
            return uv
        rel = (camera_points - reference[:, None]) / scale[:, None, None]  # (N, J, 3)
        return torch.cat([uv, rel], -1)

    def forward(
        self,
        camera_points: torch.Tensor,
        joint_mask: torch.Tensor,
        focal: torch.Tensor,
        reference: torch.Tensor,
        scale: torch.Tensor,
        skeleton: torch.Tensor,
        parents: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Tokens ``(N, grid**2, width)`` of ``N`` frames.

        Args:
            camera_points: ``(N, J, 3)`` the frame's joints in its camera's frame (metres; any value where masked).
            joint_mask: ``(N, J)`` bool, True for the rig's real joints (a frame with none gives zero attention).
            focal, reference, scale: as in :meth:`features`.
            skeleton: ``(N, J, skeleton_dim)`` structural token of each joint.
            parents: ``(N, J)`` each joint's parent index (-1 for the root and padding); needed with ``relations``.
        """
        feats = self.features(camera_points.float(), focal.float(), reference.float(), scale.float())
        return self.read_points(feats, joint_mask, skeleton, parents)

    def read_points(
        self,
        feats: torch.Tensor,
        joint_mask: torch.Tensor,
        skeleton: torch.Tensor,
        parents: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Tokens ``(N, grid**2, width)`` of each frame's per-joint points ``feats (N, J, 2|5)`` (those of
        :meth:`features`, or a 2D keypoint detector's image positions: :class:`~.keypoints.KeypointEncoder`); the
        other arguments as in :meth:`forward`."""
        feats = torch.where(joint_mask[..., None], feats, 0.0)  # (N, J, n_in): padding reads as nothing
        if self.relations:
            if parents is None:
                raise ValueError("the joints encoder with relations needs each joint's parent")
            own = torch.arange(feats.shape[1], device=feats.device).expand_as(parents)
            par = torch.where(parents >= 0, parents, own)  # (N, J): the root is its own parent (a zero bone)
            parent_feats = torch.gather(feats, 1, par[..., None].expand_as(feats))
            feats = torch.cat([feats, feats - parent_feats], -1)  # (N, J, 2 n_in)
        joints = self.point(feats) + self.role(skeleton)  # (N, J, C)
        if self.joint_attn is not None:
            joints = self.joint_attn(joints, mask=joint_mask[:, None])  # every joint sees the frame's others
        joints = self.joint_ff(joints)  # (N, J, C)
        q = self.queries[None].expand(len(joints), -1, -1)  # (N, P, C)
        return self.out_ff(self.gather(q, joints, mask=joint_mask[:, None]))  # (N, P, C)

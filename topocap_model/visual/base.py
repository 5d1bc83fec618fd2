"""The visual-encoder interface and frame preprocessing (the factory is :mod:`.factory`)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class VisualEncoder(nn.Module):
    """Frames ``(N, 3, H, W)`` in [0, 1] -> tokens ``(N, tokens, out_dim)``: ``grid**2`` patch tokens, then
    ``extra_tokens`` more (the built-in encoder's keypoint token).

    Attributes:
        out_dim: token width C.
        grid: tokens per side after pooling (``grid**2`` patch tokens).
        extra_tokens: tokens per frame after the patch tokens (0 unless the encoder adds some).
        frozen: True when the weights are never trained (a pretrained backbone).
        reads: what ``forward`` takes: ``"frames"`` (most visual encoders), ``"frames_and_rig"`` (the frames and
            each frame's rig: :class:`~.keypoints.KeypointEncoder`, which also returns its soft keypoints) or
            ``"joints"`` (the true-joints diagnostic, :class:`~.joints.JointEvidenceEncoder`, whose arguments are
            the batch's joints instead).
    """

    out_dim: int
    grid: int
    extra_tokens: int = 0
    frozen: bool = False
    reads: str = "frames"

    @property
    def tokens(self) -> int:
        """P, the tokens per frame: ``grid**2 + extra_tokens``."""
        return self.grid**2 + self.extra_tokens

    def pool(self, tokens: torch.Tensor, side: int) -> torch.Tensor:
        """Average-pool a square token map ``(N, side*side, C)`` to ``(N, grid*grid, C)``."""
        n, _, c = tokens.shape
        x = tokens.transpose(1, 2).reshape(n, c, side, side)  # (N, C, s, s)
        x = F.adaptive_avg_pool2d(x, self.grid)  # (N, C, g, g)
        return x.flatten(2).transpose(1, 2)  # (N, P, C)


def frames_to_tensor(frames: np.ndarray | torch.Tensor, size: int) -> torch.Tensor:
    """Frames ``(N, H, W, 3)`` uint8 (or ``(N, 3, H, W)`` floats in [0, 1]) -> ``(N, 3, size, size)`` floats.

    Non-square frames are resized without cropping (the aspect ratio is not kept; a render is square).
    """
    x = torch.as_tensor(frames)
    if x.ndim != 4:
        raise ValueError(f"frames must be (N, H, W, 3) or (N, 3, H, W), got shape {tuple(x.shape)}")
    if x.dtype == torch.uint8:
        if x.shape[-1] != 3:
            raise ValueError(f"uint8 frames must be (N, H, W, 3), got shape {tuple(x.shape)}")
        x = x.permute(0, 3, 1, 2).float() / 255.0  # (N, 3, H, W)
    x = x.float()
    if x.shape[-2:] != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    return x

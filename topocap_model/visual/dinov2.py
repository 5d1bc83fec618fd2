"""A frozen DINOv2-class backbone read from a local checkpoint folder through ``transformers``.

The folder is what ``save_pretrained`` writes (``config.json`` plus ``model.safetensors``); it is read with
``local_files_only=True``, so nothing is ever downloaded. Frames are normalised with the ImageNet mean and
deviation, resized to a multiple of the patch size, and the last hidden state's patch tokens (class and
register tokens dropped) are average-pooled to a ``grid x grid`` map.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn.functional as F

from .base import VisualEncoder

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


def _transformers():
    try:
        import transformers
    except ImportError as e:
        raise ImportError("the dinov2 visual encoder needs transformers: pip install 'mobjaverse[video]'") from e
    return transformers


class Dinov2Encoder(VisualEncoder):
    """Frozen backbone; ``forward`` runs without gradients.

    Args:
        path: local folder of a DINOv2 (or DINOv2-with-registers) checkpoint.
        grid: tokens per side after pooling.
    """

    frozen = True

    def __init__(self, path: str | os.PathLike, grid: int = 4):
        super().__init__()
        path = Path(path)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"{path}: not a local checkpoint folder (no config.json)")
        tf = _transformers()
        try:
            backbone = tf.AutoModel.from_pretrained(str(path), local_files_only=True)
        except Exception as e:  # noqa: BLE001 - transformers raises several types for a bad folder
            raise ValueError(f"{path}: cannot load a backbone from this folder ({e})") from e
        # Not a registered submodule: its weights live in their own folder, never in our checkpoints, and
        # the optimiser never sees them.
        object.__setattr__(self, "backbone", backbone.eval().requires_grad_(False))
        self.path = str(path)
        cfg = backbone.config
        self.patch = int(cfg.patch_size)
        self.skip = 1 + int(getattr(cfg, "num_register_tokens", 0) or 0)  # class (+ register) tokens
        self.out_dim, self.grid = int(cfg.hidden_size), grid
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """``frames (N, 3, H, W)`` in [0, 1] -> ``(N, grid**2, hidden)``."""
        side = max(self.patch, round(frames.shape[-1] / self.patch) * self.patch)
        x = F.interpolate(frames, size=(side, side), mode="bilinear", align_corners=False)  # (N, 3, S, S)
        x = (x - self.mean) / self.std
        self.backbone.to(x.device)  # a no-op once there; .to() of the parent does not reach it
        h = self.backbone(pixel_values=x).last_hidden_state  # (N, skip + s*s, C)
        return self.pool(h[:, self.skip :], side // self.patch)  # (N, P, C)

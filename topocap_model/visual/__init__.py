"""Visual encoders: video frames to patch tokens per frame, one interface, two implementations.

* :class:`~.builtin.BuiltinEncoder` (``"builtin"``, the offline default): a small convolutional patch encoder
  trained from scratch with the flow model.
* :class:`~.dinov2.Dinov2Encoder` (``"dinov2"``): a frozen DINOv2-class backbone read from a local checkpoint
  folder through ``transformers`` (never downloaded).

Both take frames ``(N, 3, H, W)`` as floats in [0, 1] and return tokens ``(N, P, C)`` with ``P = grid**2`` (plus
one with the built-in encoder's keypoint token: ``encoder.tokens``).
"""

from __future__ import annotations

from .base import VisualEncoder, build_encoder, frames_to_tensor

__all__ = ["VisualEncoder", "build_encoder", "frames_to_tensor"]

"""Visual encoders: video frames to patch tokens per frame, one interface, several implementations.

* :class:`~.builtin.BuiltinEncoder` (``"builtin"``, the offline default): a small convolutional patch encoder
  trained from scratch with the flow model.
* :class:`~.keypoints.KeypointEncoder` (``"keypoints"``): the built-in backbone with a heat map per joint of the
  target rig, read as a 2D keypoint detector's output (given the rig as well as the frames; it also returns the
  joints' image positions, which rendered videos supervise).
* :class:`~.dinov2.Dinov2Encoder` (``"dinov2"``): a frozen DINOv2-class backbone read from a local checkpoint
  folder through ``transformers`` (never downloaded).

Each takes frames ``(N, 3, H, W)`` as floats in [0, 1] and returns tokens ``(N, P, C)`` with ``P = grid**2`` (plus
one with the built-in encoder's keypoint token, and ``grid**2`` with the keypoint encoder's joints:
``encoder.tokens``). ``joints`` (:class:`~.joints.JointEvidenceEncoder`) is a diagnostic, not an encoder of
frames: it reads the clip's true joints.
"""

from __future__ import annotations

from .base import VisualEncoder, frames_to_tensor
from .factory import build_encoder, register_encoder

__all__ = ["VisualEncoder", "build_encoder", "frames_to_tensor", "register_encoder"]

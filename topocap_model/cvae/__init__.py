"""The stage-I Graph CVAE (:mod:`.model`) and its registry entry (:mod:`.spec`)."""

from __future__ import annotations

from .model import (
    PRESETS,
    CVAEConfig,
    GraphCVAE,
    block_masks,
    cvae_base,
    cvae_small,
    cvae_smoke,
    frame_code,
    normalised_offsets,
    root_shift,
)

__all__ = [
    "PRESETS",
    "CVAEConfig",
    "GraphCVAE",
    "block_masks",
    "cvae_base",
    "cvae_small",
    "cvae_smoke",
    "frame_code",
    "normalised_offsets",
    "root_shift",
]

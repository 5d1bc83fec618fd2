"""Placeholder videos for tests: a ``videos`` table of seeded noise frames, one video per clip.

These frames show nothing of the motion; each clip gets its own pattern, drifting a little from frame to
frame. They exercise the video plumbing (tables, loaders, encoders, the flow model's training and
sampling) and let a test check that the flow model can memorise a few clips from their videos. Real
training videos come from ``topocap render-videos`` (the project's renderer).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mobjaverse.shards import ShardReader, ShardWriter

from ..flow.data import encode_frame


def noise_frames(seed: int, frames: int, size: int) -> np.ndarray:
    """``(frames, size, size, 3)`` uint8: a per-clip random image plus a slow per-frame drift."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (size, size, 3)).astype(np.float32)
    drift = rng.normal(0, 1, (size, size, 3)).astype(np.float32)
    t = np.arange(frames, dtype=np.float32)[:, None, None, None]
    return np.clip(base[None] + 4.0 * t * drift[None], 0, 255).astype(np.uint8)


def write_placeholder_videos(root: str | os.PathLike, size: int = 32, seed: int = 0) -> Path:
    """Write ``root/videos/`` with one noise video per clip of ``root/clips/``."""
    reader = ShardReader(root, "clips", columns=["clip_id", "num_frames", "fps"], cache_dir=None)
    with ShardWriter(root, "videos") as w:
        for i in range(len(reader)):
            row = reader.raw_row(i)
            frames = noise_frames(seed * 100_003 + i, int(row["num_frames"]), size)
            w.write({"clip_id": row["clip_id"], "video_id": f"{row['clip_id']}/0", "num_frames": len(frames),
                     "width": size, "height": size, "fps": float(row["fps"]), "image_format": "png",
                     "frames": [encode_frame(f) for f in frames],
                     "camera": json.dumps({"placeholder": True}),
                     "render": json.dumps({"renderer": "noise"})})  # fmt: skip
    return Path(root)

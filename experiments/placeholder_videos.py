"""Placeholder videos for tests: a ``videos`` table of seeded noise frames, one video per clip.

These frames show nothing of the motion; each clip gets its own pattern, drifting a little from frame to
frame. They exercise the video plumbing (tables, loaders, encoders, the flow model's training and
sampling) and let a test check that the flow model can memorise a few clips from their videos. Real
training videos come from ``topocap render-videos`` (the project's renderer).

With ``camera=True`` each video also records a camera as ``render-videos`` does (pose, focal length, size):
one looking at the clip's rest root from three rest extents away, at an azimuth of its own and a little above,
so that the heading frame and the true-joints diagnostic (:mod:`topocap_model.visual.joints`) have one to use.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mobjaverse.shards import ShardReader, ShardWriter
from topocap_model.flow.data import encode_frame


def noise_frames(seed: int, frames: int, size: int) -> np.ndarray:
    """``(frames, size, size, 3)`` uint8: a per-clip random image plus a slow per-frame drift."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (size, size, 3)).astype(np.float32)
    drift = rng.normal(0, 1, (size, size, 3)).astype(np.float32)
    t = np.arange(frames, dtype=np.float32)[:, None, None, None]
    return np.clip(base[None] + 4.0 * t * drift[None], 0, 255).astype(np.uint8)


def placeholder_camera(clip, size: int, azimuth_deg: float) -> dict:
    """A camera of ``size`` px looking at ``clip``'s rest root from three rest extents away, ``azimuth_deg`` from
    +Z towards +X and 20 degrees above it (the ``videos`` table's camera JSON fields)."""
    from mobjaverse.render.cameras import look_at

    rest = clip.skeleton.rest_positions
    target = rest[0]
    az, el = np.radians(azimuth_deg), np.radians(20.0)
    direction = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    eye = target + 3.0 * clip.skeleton.extent() * direction
    focal = float(size)  # a 53 degree field of view
    return {
        "placeholder": True,
        "pose": look_at(eye, target).round(6).tolist(),
        "focal_px": focal,
        "size": int(size),
        "yfov": 2.0 * float(np.arctan(size / (2.0 * focal))),
        "aspect": 1.0,
        "azimuth_deg": float(azimuth_deg),
    }


def write_placeholder_videos(root: str | os.PathLike, size: int = 32, seed: int = 0, camera: bool = False) -> Path:
    """Write ``root/videos/`` with one noise video per clip of ``root/clips/`` (``camera``: module docstring)."""
    reader = ShardReader(root, "clips", cache_dir=None)
    with ShardWriter(root, "videos") as w:
        for i in range(len(reader)):
            row = reader.raw_row(i)
            frames = noise_frames(seed * 100_003 + i, int(row["num_frames"]), size)
            cam = {"placeholder": True}
            if camera:
                cam = placeholder_camera(reader.clip(i), size, 137.5 * i + 40.0 * seed)
            w.write(
                {
                    "clip_id": row["clip_id"],
                    "video_id": f"{row['clip_id']}/0",
                    "num_frames": len(frames),
                    "width": size,
                    "height": size,
                    "fps": float(row["fps"]),
                    "image_format": "png",
                    "frames": [encode_frame(f) for f in frames],
                    "camera": json.dumps(cam),
                    "render": json.dumps({"renderer": "noise"}),
                }
            )
    return Path(root)

"""Side-by-side MP4 of the input frames and the rig rendered with the predicted motion (``--compare``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mobjaverse.data import Asset, Clip


def write_comparison(
    frames: np.ndarray,
    clip: Clip,
    asset: Asset | None,
    out: str | os.PathLike,
    fps: float,
    size: int = 256,
    backend: str = "pyrender",
    azimuth_deg: float = 0.0,
) -> Path:
    """Render ``clip`` (with ``asset``'s mesh when it has one) from the camera's azimuth (0: the front view of a
    character facing +Z) and write it beside ``frames``."""
    import imageio.v3 as iio
    from PIL import Image

    from mobjaverse.render import RenderOptions, render_clip

    opts = RenderOptions(views=1, frames=0, size=size, elevation_deg=10.0, azimuth_deg=azimuth_deg)
    rgb = render_clip(clip, asset, opts, backend).rgb[0]  # (T, S, S, 3)
    left = np.stack([np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR)) for f in frames[: len(rgb)]])
    side = np.concatenate([left, rgb[: len(left)]], axis=2)  # (T, S, 2S, 3)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    iio.imwrite(tmp, side, fps=fps, codec="libx264")
    os.replace(tmp, out)
    return out

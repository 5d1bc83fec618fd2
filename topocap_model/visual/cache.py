"""Precomputed visual features (``topocap features``): a frozen encoder's tokens of every video, cached to shards.

A frozen backbone (``dinov2``) gives the same tokens at every epoch, so they are computed once: for every row
of the ``videos`` table, the frames are resized to ``image_size``, encoded in batches of ``batch_frames``, and
the ``(T, P, C)`` tokens are stored as float16 in the ``features`` table (``mobjaverse_schemas.FEATURE_SCHEMA``)
next to it. The flow model reads them instead of frames with ``model.cached_features=true``. Work is split into
tasks of ``videos_per_shard`` videos, each written atomically under its own name; a rerun skips finished
tasks. (The built-in encoder is trained with the flow model, so its tokens are not cached.)
"""

from __future__ import annotations

import os

import numpy as np
import torch

from mobjaverse_schemas import layout


@torch.no_grad()
def cache_features(
    data: str | os.PathLike,
    encoder,
    encoder_name: str,
    image_size: int,
    batch_frames: int = 64,
    videos_per_shard: int = 64,
    device: str = "cpu",
    progress: bool = True,
) -> int:
    """Write ``data/features/`` for every video of ``data/videos/``; returns the number of videos encoded."""
    from tqdm import tqdm

    from mobjaverse.shards import ShardReader, ShardWriter

    from ..flow.data import decode_frame
    from .base import frames_to_tensor

    if not layout.table_dir(data, layout.VIDEOS).is_dir():
        raise ValueError(f"{data}: no videos table (run `topocap render-videos` first)")
    videos = ShardReader(data, "videos", columns=["video_id", "clip_id", "frames"], cache_dir=None)
    encoder = encoder.to(device).eval()
    out_dir = layout.table_dir(data, layout.FEATURES)
    slug = "".join(ch if ch.isalnum() else "_" for ch in encoder_name)[:40]
    done = 0
    n = len(videos)
    with tqdm(total=n, desc="features", unit="video", disable=not progress) as bar:
        for k, start in enumerate(range(0, n, videos_per_shard)):
            prefix = f"features-{slug}-{image_size}px-t{k:05d}"
            rows = range(start, min(n, start + videos_per_shard))
            if out_dir.is_dir() and any(out_dir.glob(f"{prefix}-*.parquet")):
                bar.update(len(rows))
                continue
            with ShardWriter(data, "features", prefix=prefix) as w:
                for i in rows:
                    row = videos.raw_row(i)
                    frames = np.stack([decode_frame(f, image_size) for f in row["frames"]])  # (T, S, S, 3)
                    toks = []
                    for b in range(0, len(frames), batch_frames):
                        x = frames_to_tensor(frames[b : b + batch_frames], image_size).to(device)
                        toks.append(encoder(x).float().cpu())  # (n, P, C)
                    tok = torch.cat(toks).numpy().astype("<f2")  # (T, P, C)
                    w.write(
                        {
                            "video_id": row["video_id"],
                            "clip_id": row["clip_id"],
                            "encoder": encoder_name,
                            "num_frames": tok.shape[0],
                            "num_tokens": tok.shape[1],
                            "dim": tok.shape[2],
                            "features": tok.tobytes(),
                        }
                    )
                    done += 1
                    bar.update(1)
    return done

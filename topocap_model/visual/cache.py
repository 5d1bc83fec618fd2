"""Precomputed visual features (``topocap features``): a frozen encoder's tokens of every video, cached to shards.

A frozen backbone (``dinov2``) gives the same tokens at every epoch, so they are computed once: for every row
of the ``videos`` table, the frames are resized to ``image_size``, encoded in batches of ``batch_frames``, and
the ``(T, P, C)`` tokens are stored as float16 in the ``features`` table (``mobjaverse_schemas.FEATURE_SCHEMA``)
next to it. The flow model reads them instead of frames with ``model.cached_features=true``. The table is
written on the task framework (:mod:`topocap_model.table_tasks`): tasks of ``videos_per_shard`` videos, each
committed atomically with a completion marker, under a plan of the encoder's identity (name, options, the
checksums of its weights' files), every option here and the videos table's checksums. A rerun resumes; one
with another encoder or options, or after the videos were rendered again, is refused unless ``overwrite``.
(The built-in encoder is trained with the flow model, so its tokens are not cached.)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mobjaverse_schemas import layout

from ..table_tasks import TableStage, TableTask, build_table, make_tasks, shard_identity


@dataclass
class FeatureStage(TableStage):
    """``features`` as a stage of the task framework, run in the process holding the encoder: task ``k`` encodes
    its videos into ``features/task-k-*``."""

    out: Path
    data: Path
    encoder: Any
    encoder_name: str
    image_size: int
    batch_frames: int = 64
    device: str = "cpu"
    table = "features"

    def progress(self, videos: int) -> None:
        """Called after each video (the driver's progress bar)."""

    @torch.no_grad()
    def execute(self, task: TableTask, sink, isolate: bool) -> dict:
        from mobjaverse.shards import ShardReader

        from ..flow.data import decode_frame
        from .base import frames_to_tensor

        if "_videos" not in self.__dict__:
            self._videos = ShardReader(self.data, "videos", columns=["video_id", "clip_id", "frames"], cache_dir=None)
        for i in task.rows:
            row = self._videos.raw_row(i)
            frames = np.stack([decode_frame(f, self.image_size) for f in row["frames"]])  # (T, S, S, 3)
            toks = []
            for b in range(0, len(frames), self.batch_frames):
                x = frames_to_tensor(frames[b : b + self.batch_frames], self.image_size).to(self.device)
                toks.append(self.encoder(x).float().cpu())  # (n, P, C)
            tok = torch.cat(toks).numpy().astype("<f2")  # (T, P, C)
            sink.write(
                "features",
                {
                    "video_id": row["video_id"],
                    "clip_id": row["clip_id"],
                    "encoder": self.encoder_name,
                    "num_frames": tok.shape[0],
                    "num_tokens": tok.shape[1],
                    "dim": tok.shape[2],
                    "features": tok.tobytes(),
                },
            )
            self.progress(1)
        return {"written": len(task.rows)}


def cache_features(
    data: str | os.PathLike,
    encoder,
    encoder_name: str,
    image_size: int,
    batch_frames: int = 64,
    videos_per_shard: int = 64,
    device: str = "cpu",
    progress: bool = True,
    identity: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> int:
    """Write ``data/features/`` for every video of ``data/videos/``; returns the number of videos encoded now.

    Args:
        identity: what makes ``encoder`` the encoder it is, beyond ``encoder_name`` (its options, its weights'
            :func:`~topocap_model.table_tasks.folder_identity`): part of the plan, so another encoder is refused.
        overwrite: replace a features table made otherwise (once the new one is complete) instead of refusing it.

    Raises:
        mobjaverse.tasks.PlanMismatch: ``data/features`` was made otherwise and ``overwrite`` is off.
    """
    from tqdm import tqdm

    from mobjaverse.shards import ShardReader

    data = Path(data)
    if not layout.table_dir(data, layout.VIDEOS).is_dir():
        raise ValueError(f"{data}: no videos table (run `topocap render-videos` first)")
    ids = ShardReader(data, "videos", columns=["video_id"], cache_dir=None).read_column("video_id").to_pylist()
    tasks = make_tasks(list(range(len(ids))), ids, videos_per_shard)
    plan = {
        "command": "topocap features",
        "encoder": {"name": encoder_name, **(identity or {})},
        "image_size": image_size,
        "batch_frames": batch_frames,
        "device": str(device),
        "videos_per_shard": videos_per_shard,
        "input": {"videos": shard_identity(data, "videos")},
    }
    encoder = encoder.to(device).eval()
    written = 0
    with tqdm(total=len(ids), desc="features", unit="video", disable=not progress) as bar:

        class Stage(FeatureStage):
            def progress(self, videos: int) -> None:
                bar.update(videos)

        def done(task: TableTask, marker: dict) -> None:
            nonlocal written
            written += marker["written"]

        build_table(
            data,
            "features",
            plan,
            tasks,
            lambda out: Stage(out, data, encoder, encoder_name, image_size, batch_frames, device),
            "topocap features",
            overwrite,
            on_done=done,
        )
    return written

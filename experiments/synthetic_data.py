"""The experiments' clip folders: the generated topologies of :mod:`mobjaverse.synthetic.topologies`, with windows
of real clips beside them, and clips cut into windows.

:func:`add_real_clips` adds the animated real assets of a folder (``../shared/assets``), read with
:func:`mobjaverse.readers.read_file` (ingested as is, not curated), cut into windows of at most
``chunk`` frames, with a deterministic split: every third real topology (by topology hash) is unseen;
for the others the last window of each clip goes to ``val_seen`` when the clip has several.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from mobjaverse.data import Motion
from mobjaverse.records import clip_to_row, row_to_clip
from mobjaverse.shards import ShardReader, ShardWriter
from mobjaverse.synthetic import topologies

log = logging.getLogger(__name__)

#: the real files :func:`add_real_clips` reads
REAL_SUFFIXES = (".bvh", ".glb", ".gltf", ".fbx", ".usda", ".usdc", ".usd")


def write_dataset(root: str | os.PathLike, real_assets: str | os.PathLike | None = None, **generated) -> Path:
    """Write ``root/clips/*.parquet``: the generated topologies (``generated``: keyword arguments of
    :func:`mobjaverse.synthetic.topologies.write_topologies`), plus windows of the real clips under
    ``real_assets``, in one shard; returns ``root``."""
    with ShardWriter(root, "clips", prefix=topologies.PREFIX) as w:
        topologies.write_topologies(w, **generated)
        if real_assets is not None:
            log.info("real clips per split: %s", add_real_clips(w, real_assets))
    return Path(root)


def add_real_clips(
    writer: ShardWriter, assets: str | os.PathLike, fps: float = 30.0, chunk: int = 64, min_frames: int = 16
) -> dict[str, int]:
    """Write windows of the real clips under ``assets`` to ``writer``; returns clips written per split."""
    from mobjaverse.readers import read_file
    from mobjaverse.readers.base import IngestError

    clips = []
    for path in sorted(Path(assets).rglob("*")):
        if not path.is_file() or path.suffix.lower() not in REAL_SUFFIXES:
            continue
        try:
            clips += [c for c in read_file(path, fps=fps).clips if c.motion.num_frames >= min_frames]
        except (IngestError, ValueError) as e:
            log.info("skipping %s: %s", path, e)
    topology_hashes = sorted({c.skeleton.topology_hash for c in clips})
    unseen = set(topology_hashes[2::3])
    counts: dict[str, int] = {}
    for c in clips:
        t = c.motion.num_frames
        starts = list(range(0, max(1, t - min_frames + 1), chunk))
        for k, a in enumerate(starts):
            b = min(t, a + chunk)
            if c.skeleton.topology_hash in unseen:
                split = "val_unseen"
            else:
                split = "val_seen" if len(starts) > 1 and k == len(starts) - 1 else "train"
            writer.write(clip_to_row(_window_of(c, k, a, b, {"split": split})))
            counts[split] = counts.get(split, 0) + 1
    return counts


def _window_of(clip, k: int, a: int, b: int, meta_update: dict | None = None):
    """Frames ``a:b`` of ``clip`` as its ``k``-th window clip ``<clip_id>-w<k>``."""
    m = clip.motion
    return clip.replace(
        clip_id=f"{clip.clip_id}-w{k:03d}",
        motion=Motion(m.fps, m.rotations[a:b], m.offsets[a:b]),
        meta_update=meta_update,
    )


def cut_into_windows(src: str | os.PathLike, dst: str | os.PathLike, frames: int) -> int:
    """Write the clips of ``src`` to ``dst`` cut into clips of ``frames`` frames; returns how many were written.

    Training clips (and clips without a split) give every whole window (``<clip_id>-w000``, ``-w001``, ...,
    the remainder dropped; a shorter clip is kept whole); held-out clips give their first window only, the
    window the evaluation reads, so that a table on ``dst`` is measured on the same motion as one on ``src``.
    Rendering ``dst`` frames every video on its window (``topocap render-videos`` fits the camera to the
    clip), so a creature that travels far in its whole clip is not drawn a few pixels tall.
    """
    if frames < 1:
        raise ValueError(f"frames must be positive, got {frames}")
    reader = ShardReader(src, "clips", cache_dir=None)
    n = 0
    with ShardWriter(dst, "clips", prefix="windows") as w:
        for i in range(len(reader)):
            clip = row_to_clip(reader.row(i))
            t = clip.motion.num_frames
            held_out = clip.meta.get("split") not in (None, "train")
            for k in range(1 if held_out or t <= frames else t // frames):
                w.write(clip_to_row(_window_of(clip, k, k * frames, (k + 1) * frames)))
                n += 1
    return n

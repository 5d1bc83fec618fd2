"""Render the clips of a dataset folder (``mobjaverse render``): one backend opened once, one folder per clip.

A dataset folder is an ingest output or a curated one (``clips/`` and ``assets/``; a curated clip's
asset is matched to its joints by :func:`~mobjaverse.render.posing.match_asset`). Assets may also come
from another folder (``assets_dir``), first; by default a curated folder's ``NN_bind_textures`` stage
folder is used when there is one, so the bound textures are drawn. One clip that fails is logged and
counted, never fatal; a clip whose ``render.json`` exists is skipped unless ``overwrite``, so an
interrupted run resumes.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from mobjaverse_schemas import layout

from .output import clip_folder, write_outputs
from .renderer import Backend, RenderOptions, get_backend, render_clip

log = logging.getLogger(__name__)


@dataclass
class BatchSummary:
    rendered: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    def table(self) -> str:
        lines = [
            f"rendered  {len(self.rendered)}",
            f"skipped   {len(self.skipped)} (already rendered)",
            f"failed    {len(self.failed)}",
        ]
        lines += [f"  {cid}: {msg}" for cid, msg in sorted(self.failed.items())]
        return "\n".join(lines)


class AssetLookup:
    """Assets by id from one or more dataset folders (first folder that has the id wins); None when absent."""

    def __init__(self, folders: Iterable[str | os.PathLike]):
        from ..shards import ShardReader

        self.readers = []
        for f in folders:
            if layout.table_dir(f, layout.ASSETS).is_dir():
                self.readers.append(ShardReader(f, "assets"))

    def get(self, asset_id: str):
        for r in self.readers:
            if asset_id in r.ids:
                return r.asset(asset_id)
        return None


def render_dataset(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    clip_ids: Iterable[str] | None = None,
    options: RenderOptions | None = None,
    backend: str | Backend = "pyrender",
    assets_dir: str | os.PathLike | None = None,
    video: str | None = "mp4",
    frames: bool = True,
    overwrite: bool = False,
    progress: bool = False,
) -> BatchSummary:
    """Render ``clip_ids`` (default every clip) of ``dataset`` into ``out``; see the module docstring."""
    from ..shards import ShardReader

    options = options or RenderOptions()
    clips = ShardReader(dataset, "clips")
    ids = list(clip_ids) if clip_ids is not None else list(clips.ids)
    unknown = [c for c in ids if c not in clips.ids]
    summary = BatchSummary()
    for c in unknown:
        summary.failed[c] = "no such clip in the dataset"
    if assets_dir is None:  # a curated folder: its bind_textures stage's asset table holds the bound textures
        bound = [d for d in layout.stage_dirs(dataset) if layout.stage_key(d) == "bind_textures"]
        assets_dir = bound[-1] if bound else None
    assets = AssetLookup([p for p in (assets_dir, dataset) if p is not None])
    own = isinstance(backend, str)
    b = get_backend(backend) if own else backend
    todo = [c for c in ids if c in clips.ids]
    try:
        from tqdm import tqdm

        for cid in tqdm(todo, desc="render", unit="clip", disable=not progress):
            if not overwrite and (Path(out) / clip_folder(cid) / "render.json").is_file():
                summary.skipped.append(cid)
                continue
            try:
                clip = clips.clip(cid)
                result = render_clip(clip, assets.get(clip.asset_id), options, b)
                write_outputs(result, out, frames=frames, video=video)
                summary.rendered.append(cid)
            except Exception as e:  # one bad clip never stops a batch
                log.warning("render failed for %s: %s", cid, e, exc_info=log.isEnabledFor(logging.DEBUG))
                summary.failed[cid] = f"{type(e).__name__}: {e}"
    finally:
        if own:
            b.close()
    return summary

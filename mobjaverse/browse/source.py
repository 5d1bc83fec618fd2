"""What the dataset browser reads from a dataset folder: the clip table, assets, decisions and previews.

Found by file layout only (the library never imports the pipeline): the final clip table of a curated folder
(:func:`mobjaverse.publish.layout.final_clip_table`) or an ingest folder's ``clips/``; the asset table beside
it, in the folder itself or in the pipeline's input named by ``pipeline.json``; the ``decisions/`` table
of the curated folder; the render stage's previews in ``DATASET/renders/<clip folder>/``.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mobjaverse_schemas import layout

from ..render.output import clip_folder
from ..shards import read_columns, shard_files

log = logging.getLogger(__name__)

LIST_COLUMNS = [
    "clip_id",
    "asset_id",
    "clip_name",
    "num_joints",
    "num_frames",
    "fps",
    "category",
    "split",
    "source_path",
    "source_format",
    "licence",
    "meta_json",
    "joint_names",
]
PREVIEW_FILES = {"sheet": "contact_sheet.png", "gif": "preview.gif", "mp4": "preview.mp4"}
#: Files of a clip's render folder that are read but not published: ``info`` says the sheet's views and frames.
RENDER_FILES = {**PREVIEW_FILES, "info": "render.json"}
MAX_DECISIONS_PER_CLIP = 200


@dataclass
class DatasetSource:
    """The folders of one dataset: ``clips`` holds the clip table; the others may be None."""

    dataset: Path
    clips: Path
    assets: Path | None
    decisions: Path | None
    renders: list[Path] = field(default_factory=list)

    def previews(self, clip_id: str, kinds: tuple[str, ...] = tuple(PREVIEW_FILES)) -> dict[str, Path]:
        """The render stage's files of a clip among ``kinds`` (of :data:`RENDER_FILES`), those that exist."""
        found: dict[str, Path] = {}
        for root in self.renders:
            d = root / clip_folder(clip_id)
            for kind in kinds:
                name = RENDER_FILES[kind]
                if kind not in found and (d / name).is_file():
                    found[kind] = d / name
        return found


def _has(folder: Path | None, table: str) -> bool:
    return folder is not None and layout.table_dir(folder, table).is_dir() and bool(shard_files(folder, table))


def _pipeline_source(dataset: Path) -> Path | None:
    pj = layout.pipeline_file(dataset)
    try:
        src = json.loads(pj.read_text()).get("source") if pj.is_file() else None
    except (OSError, ValueError, AttributeError):
        log.warning("%s: unreadable; looking for assets in %s only", pj, dataset)
        return None
    return Path(src) if isinstance(src, str) and src else None


def resolve(dataset: str | os.PathLike) -> DatasetSource:
    """The tables of ``dataset``; FileNotFoundError naming the folder when it holds no clip table."""
    from ..publish.layout import final_clip_table

    dataset = Path(dataset)
    clips = final_clip_table(dataset)
    assets = next((c for c in (clips, dataset, _pipeline_source(dataset)) if _has(c, layout.ASSETS)), None)
    decisions = next((c for c in (dataset, clips) if _has(c, layout.DECISIONS)), None)
    renders = [d for d in (layout.renders_dir(dataset), layout.renders_dir(clips)) if d.is_dir()]
    return DatasetSource(dataset, clips, assets, decisions, list(dict.fromkeys(renders)))


def clip_rows(src: DatasetSource, limit: int | None = None) -> list[dict[str, Any]]:
    """The listing columns of every clip (the first ``limit``), without the motion arrays."""
    table = read_columns(src.clips, "clips", LIST_COLUMNS)
    if limit is not None:
        table = table.slice(0, limit)
    return table.to_pylist()


def decisions_by_clip(src: DatasetSource, clip_ids: set[str]) -> dict[str, list[dict[str, Any]]]:
    """The decision rows (``item_kind`` clip) of the given clips, in table order."""
    out: dict[str, list[dict[str, Any]]] = {}
    if src.decisions is None:
        return out
    cols = ["item_id", "item_kind", "stage", "kept", "changed", "reason", "message", "metrics"]
    try:
        table = read_columns(src.decisions, "decisions", cols)
    except Exception as e:  # a damaged decisions table costs the decisions, never the site
        log.warning("%s/decisions: unreadable (%s); clip pages show no decisions", src.decisions, e)
        return out
    for row in table.to_pylist():
        cid = row["item_id"]
        if cid in clip_ids and len(out.setdefault(cid, [])) < MAX_DECISIONS_PER_CLIP:
            row["metrics"] = dict(row["metrics"] or [])
            out[cid].append(row)
    return out

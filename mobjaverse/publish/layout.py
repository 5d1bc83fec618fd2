"""What ``mobjaverse publish`` (and every reader of a curated folder) finds in it, by the folder contract only.

A curated folder (``python -m mobjaverse_pipelines run``'s output) holds the final clip table, the ingest's
``assets/`` and ``failures/`` tables, ``pipeline.json`` (the stages and their options) and ``report/``
(``report.json``, ``report.md``, PNG plots, contact sheets where previews were rendered); the names are
:mod:`mobjaverse_schemas.layout`'s, and this module reads the disk with them (no pipeline imports).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from mobjaverse_schemas import layout

from ..shards import shard_files

log = logging.getLogger(__name__)


def has_table(folder: str | os.PathLike, table: str) -> bool:
    """Whether ``folder`` holds ``table`` with at least one shard."""
    return layout.table_dir(folder, table).is_dir() and bool(shard_files(folder, table))


def final_clip_table(curated: str | os.PathLike) -> Path:
    """The folder whose ``clips/`` is the curated clip table: ``CURATED`` itself, else the last stage's folder.

    This is the one place that knows the layout, so a change of where the final table lives is one line here.
    Raises :class:`FileNotFoundError` naming the folder when it holds no clip table.
    """
    curated = Path(curated)
    if not curated.is_dir():
        raise FileNotFoundError(f"{curated}: no such folder")
    if has_table(curated, layout.CLIPS):
        return curated
    with_clips = [d for d in layout.stage_dirs(curated) if has_table(d, layout.CLIPS)]
    if not with_clips:
        raise FileNotFoundError(
            f"{curated} holds no clip table (clips/*.parquet): give a curated folder, the "
            "output of `python -m mobjaverse_pipelines run` or `mobjaverse curate`"
        )
    return with_clips[-1]


def read_json(path: Path) -> Any | None:
    """A JSON file's content, or None (with a warning) when it is absent or unreadable."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        log.warning("%s: unreadable (%s); left out of the dataset card", path, e)
        return None


def pipeline_config(curated: Path) -> dict[str, Any] | None:
    """The stages and options that made the folder (``pipeline.json`` without the machine's input path)."""
    cfg = read_json(layout.pipeline_file(curated))
    if not isinstance(cfg, dict):
        return None
    return {k: v for k, v in cfg.items() if k != "source"}


def report_files(curated: Path) -> dict[str, Any]:
    """``report/``'s JSON, Markdown, plots and contact sheets (PNG files), whatever of them exists."""
    rep = layout.report_dir(curated)
    images = sorted(p for p in rep.glob("*.png")) if rep.is_dir() else []
    previews = layout.previews_dir(curated)
    sheets = [p for p in images if "contact" in p.name.lower()]
    if previews.is_dir():
        sheets += sorted(p for p in previews.glob("*.png") if "contact" in p.name.lower())
    md = rep / layout.REPORT_MD
    return {
        "json": read_json(rep / layout.REPORT_JSON),
        "markdown": md.read_text() if md.is_file() else None,
        "plots": [p for p in images if p not in sheets],
        "contact_sheets": sheets,
    }

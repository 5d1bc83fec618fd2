"""Animated candidates from the Objaverse-XL annotation tables.

The annotations (``objaverse.xl.get_annotations()`` writes them; any Parquet or CSV file or URL with the same
columns works) have one row per file: ``fileIdentifier`` (its URL), ``source`` (``github``, ``thingiverse``,
``sketchfab``, ``smithsonian``), ``license``, ``fileType``, ``sha256`` and ``metadata`` (a JSON object per
row, source-specific). A candidate is a file in a format we read that can hold animation, whose metadata
does not say it is still. The metadata's animation hints, where a source gives any, are read
case-insensitively: counts (``animationCount``, ``animation_count``, ``animations``, ``num_animations``) and
flags (``isAnimated``, ``animated``, ``has_animation``); a positive hint marks the row ``animated = True``,
a zero count or false flag ``False``, none ``None`` (unknown: most FBX and GLB files on GitHub).
"""

from __future__ import annotations

import json
import logging
import os
from collections import Counter
from collections.abc import Iterable
from typing import Any

import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from .. import storage

log = logging.getLogger(__name__)

#: File types that can carry a skeleton and its animation, in the readers' spelling.
ANIMATABLE = ("fbx", "glb", "gltf", "dae", "blend", "bvh", "usd", "usda", "usdc", "usdz")
COUNT_KEYS = ("animationcount", "animation_count", "animations", "num_animations", "animationscount")
FLAG_KEYS = ("isanimated", "animated", "has_animation", "hasanimation")
REQUIRED = ("fileIdentifier", "fileType")


def read_annotations(location: str | os.PathLike) -> pa.Table:
    """An annotation table from a Parquet or CSV file, a local path or a URL."""
    loc = storage.normalise(location)
    name = storage.basename(loc).lower()
    if isinstance(loc, str):
        r = storage.Remote.of(loc)
        with r.fs.open(r.path, "rb") as f:
            data = f.read()
    else:
        data = loc.read_bytes()
    try:
        if name.endswith((".csv", ".csv.gz")):
            table = pcsv.read_csv(pa.BufferReader(data))
        else:
            table = pq.read_table(pa.BufferReader(data))  # Arrow's own buffer: no Python file
    except pa.ArrowInvalid as e:
        raise ValueError(f"{location}: not a readable annotation table ({e})") from None
    missing = [c for c in REQUIRED if c not in table.column_names]
    if missing:
        raise ValueError(f"{location}: annotation table lacks columns {missing}; it has {table.column_names}")
    return table


def animation_hint(metadata: Any) -> bool | None:
    """True / False / None from a row's metadata (a JSON string or a mapping)."""
    if isinstance(metadata, str):
        try:
            metadata = json.loads(metadata) if metadata.strip() else {}
        except ValueError:
            return None
    if not isinstance(metadata, dict):
        return None
    flat = {str(k).lower(): v for k, v in metadata.items()}
    for k in COUNT_KEYS:
        v = flat.get(k)
        if isinstance(v, bool):
            return v
        if isinstance(v, int | float):
            return v > 0
        if isinstance(v, list | dict):
            return len(v) > 0
    for k in FLAG_KEYS:
        v = flat.get(k)
        if isinstance(v, bool):
            return v
        if isinstance(v, str) and v.lower() in ("true", "false"):
            return v.lower() == "true"
    return None


def select(
    table: pa.Table,
    formats: Iterable[str] = ANIMATABLE,
    sources: Iterable[str] | None = None,
    animated_only: bool = False,
    limit: int | None = None,
) -> tuple[list[dict[str, Any]], Counter]:
    """Manifest rows of the candidates in ``table`` and the counts of why the others were left out."""
    formats = {f.lower().lstrip(".") for f in formats}
    sources = None if sources is None else {s.lower() for s in sources}
    why: Counter = Counter()
    rows = []
    cols = table.column_names
    for r in table.to_pylist():
        ftype = str(r.get("fileType") or "").lower().lstrip(".")
        src = str(r.get("source") or "").lower() or None
        if ftype not in formats:
            why["format"] += 1
            continue
        if sources is not None and src not in sources:
            why["source"] += 1
            continue
        meta = r.get("metadata")
        hint = animation_hint(meta)
        if hint is False or (animated_only and hint is not True):
            why["not_animated" if hint is False else "no_animation_hint"] += 1
            continue
        extra = {
            k: r[k] for k in cols if k not in ("fileIdentifier", "sha256", "license", "source", "fileType", "metadata")
        }
        meta_obj = meta if isinstance(meta, dict) else _json_or_text(meta)
        meta_json = json.dumps({"metadata": meta_obj, **extra}, sort_keys=True, default=str)
        rows.append(
            {
                "path": str(r["fileIdentifier"]),
                "sha256": r.get("sha256") or None,
                "licence": r.get("license") or None,
                "source_url": str(r["fileIdentifier"]),
                "source": src,
                "file_type": ftype,
                "animated": hint,
                "metadata_json": meta_json,
            }
        )
        if limit is not None and len(rows) >= limit:
            break
    return rows, why


def _json_or_text(v: Any) -> Any:
    if isinstance(v, str):
        try:
            return json.loads(v)
        except ValueError:
            return v
    return v

"""What the reviewers see: which clips of a dataset enter the queue, in which order, and where they are read.

The queue holds the clips that reached the manual review (stage 4). For a curated folder whose pipeline has
a ``manual_review`` stage, those are the clips of the stage before it (so reviews never depend on the
review's own output); otherwise the folder's ``clips/`` table (any curated or ingest folder).

Selection (``--select``):

* ``all``: every clip.
* ``flagged``: only clips the VLM stage sent to review (``meta.needs_review``: low confidence, unparseable
  answers, judge errors) or whose ``meta.vlm.label`` is not ``dynamic_meaningful``.
* ``sample``: at most ``per_category`` clips of each category, a deterministic pseudo-random choice.

Priority (``--priority``), highest first, ties in dataset order: ``dataset`` (dataset order), ``random``
(seeded), ``vlm`` (flagged first, then the judge's confidence, lowest first), ``joints`` (most joints first),
``frames`` (longest first). A fraction (``double_review``) of the selected clips, chosen by a seeded hash,
needs two reviewers.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mobjaverse.shards import ShardReader, shard_files
from mobjaverse_schemas import layout

log = logging.getLogger(__name__)

SELECTIONS = ("all", "flagged", "sample")
PRIORITIES = ("dataset", "random", "vlm", "joints", "frames")
_LIGHT = ["clip_id", "asset_id", "num_joints", "num_frames", "category", "meta_json"]
_PASSING = {"dynamic_meaningful", "pass", "keep", "accept"}


@dataclass(frozen=True)
class Source:
    """Where the review reads: the clip table, the asset table (may be missing), and the review folder."""

    dataset: Path
    clips: Path
    assets: Path | None
    review_dir: Path


def resolve_source(dataset: str | Path) -> Source:
    """The folders of a dataset to review; ValueError naming the folder when it holds no clip table."""
    dataset = Path(dataset)
    if not dataset.is_dir():
        raise ValueError(f"{dataset}: not a folder (expected a curated or ingest folder with clips/)")
    clips = dataset
    pj = layout.pipeline_file(dataset)
    if pj.exists():
        clips = _manual_review_input(dataset, pj) or dataset
        if not layout.clips_dir(clips).is_dir() and layout.kept_input_dir(clips).is_dir():
            clips = layout.kept_input_dir(clips)  # a finished run keeps the reviewed clips there
    if not shard_files(clips, "clips"):
        raise ValueError(f"{clips}: no clip shards under clips/ (run `mobjaverse ingest` or `make curate` first)")
    assets = None
    for cand in (clips, dataset, _pipeline_source(pj)):
        if cand is not None and layout.table_dir(cand, layout.ASSETS).is_dir() and shard_files(cand, layout.ASSETS):
            assets = cand
            break
    return Source(dataset, clips, assets, layout.review_dir(dataset))


def _pipeline_source(pj: Path) -> Path | None:
    try:
        src = json.loads(pj.read_text()).get("source")
    except (OSError, ValueError):
        return None
    return Path(src) if src else None


def _manual_review_input(dataset: Path, pj: Path) -> Path | None:
    """The stage folder that feeds ``manual_review`` in this curated folder's pipeline, when it has one."""
    try:
        stages = [s[0] for s in json.loads(pj.read_text())["stages"]]
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        log.warning("%s: unreadable pipeline.json; reviewing %s/clips", pj, dataset)
        return None
    if "manual_review" not in stages:
        return None
    from mobjaverse_pipelines.runner import Pipeline  # late: only curated folders need the pipeline's stage list

    k = stages.index("manual_review")
    pipe = Pipeline.from_dict({"stages": stages[:k]}, str(pj)) if k else None
    if pipe is None:
        return _pipeline_source(pj)
    dirs = pipe.stage_dirs(dataset)
    for sc in reversed(pipe.stages):
        if sc.build().streams:
            return dirs[sc.key]
    return _pipeline_source(pj)


def _unit(text: str, seed: int) -> float:
    """A deterministic number in [0, 1) from a string."""
    h = hashlib.blake2b(f"{seed}:{text}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") / 2**64


def vlm_of(meta: dict[str, Any]) -> dict[str, Any] | None:
    """The VLM judge's verdict stored in a clip's metadata (``meta['vlm']``), when there is one."""
    v = meta.get("vlm")
    return v if isinstance(v, dict) else None


def is_flagged(meta: dict[str, Any]) -> bool:
    """True when the VLM stage asked for a person (``needs_review``) or its verdict is not a pass."""
    if meta.get("needs_review") is True:
        return True
    v = vlm_of(meta)
    return v is not None and str(v.get("label", v.get("verdict", ""))).lower() not in _PASSING


def build_queue(
    source: Source,
    select: str = "all",
    priority: str = "dataset",
    per_category: int = 50,
    double_review: float = 0.0,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """The queue entries (clip_id, category, priority, required) in dataset order."""
    if select not in SELECTIONS:
        raise ValueError(f"select must be one of {SELECTIONS}, not {select!r}")
    if priority not in PRIORITIES:
        raise ValueError(f"priority must be one of {PRIORITIES}, not {priority!r}")
    if not 0.0 <= double_review <= 1.0:
        raise ValueError(f"double_review is a fraction in [0, 1], not {double_review}")
    reader = ShardReader(source.clips, "clips")
    rows: list[dict[str, Any]] = []
    for batch in reader.iter_batches(columns=_LIGHT):
        rows.extend(batch.to_pylist())
    for r in rows:
        try:
            r["meta"] = json.loads(r.pop("meta_json") or "{}")
        except ValueError:
            r["meta"] = {}
    if select == "flagged":
        rows = [r for r in rows if is_flagged(r["meta"])]
    elif select == "sample":
        by_cat: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            by_cat.setdefault(r["category"] or "unknown", []).append(r)
        keep = set()
        for members in by_cat.values():
            members = sorted(members, key=lambda r: _unit(r["clip_id"], seed))[:per_category]
            keep.update(r["clip_id"] for r in members)
        rows = [r for r in rows if r["clip_id"] in keep]
    out = []
    for r in rows:
        cid = r["clip_id"]
        if priority == "dataset":
            p = 0.0
        elif priority == "random":
            p = _unit(cid, seed)
        elif priority == "vlm":  # flagged first; among them and among the rest, the judge's least sure first
            conf = (vlm_of(r["meta"]) or {}).get("confidence")
            unsure = 1.0 - min(max(float(conf), 0.0), 1.0) if isinstance(conf, int | float) else 1.0
            p = (2.0 if is_flagged(r["meta"]) else 0.0) + unsure
        elif priority == "joints":
            p = float(r["num_joints"])
        else:
            p = float(r["num_frames"])
        required = 2 if double_review > 0 and _unit("double:" + cid, seed) < double_review else 1
        out.append({"clip_id": cid, "category": r["category"], "priority": p, "required": required})
    return out

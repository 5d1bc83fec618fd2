"""``publish``: a curated folder to a Hugging Face-ready dataset folder (written aside, then moved in place).

Layout written::

    README.md                 dataset card: Hub YAML header (configs, license), statistics, plots, licences,
                              pipeline config and version, how to decode the arrays
    LICENSE.md                the licence of every source (when the clips do not share one)
    data/<split>-NNNNN-of-MMMMM.parquet
    meta/info.json            splits, files, every column's type; dtype and shape formula of each array
    meta/sources.csv          one row per asset: id, source file (relative), format, licence, sha256
    meta/pipeline.json        the curation stages and their options
    images/*.png              the report's plots and contact sheets
    assets/assets-NNNNN-of-MMMMM.parquet   with ``assets``: the rigs (mesh, skin, textures) the clips animate
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import shutil
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

from tqdm.auto import tqdm

from mobjaverse_schemas import layout as folders

from .. import __version__
from ..shards import ShardReader
from . import card, layout, tables

log = logging.getLogger(__name__)


@dataclass
class PublishResult:
    out: Path
    splits: dict[str, dict]
    files: list[str]
    assets: list[str] = dataclasses.field(default_factory=list)


def _licences(clips_root: Path, curated: Path, root: str, out: Path):
    """Licence counts over clips and assets, formats per licence, and ``meta/sources.csv``."""
    clips = ShardReader(clips_root, "clips", columns=["asset_id", "licence", "source_format"])
    lic: Counter = Counter()
    formats: dict = defaultdict(Counter)
    used_assets: dict[str, str | None] = {}
    for b in clips.iter_batches():
        d = b.to_pydict()
        for a, lc, f in zip(d["asset_id"], d["licence"], d["source_format"], strict=True):
            lic[lc] += 1
            formats[lc][f] += 1
            used_assets.setdefault(a, lc)
    assets_by_lic = Counter(used_assets.values())
    if lic.get(None):
        log.warning("%d clips name no licence: the card says so; set one at ingest (--licence) where known", lic[None])
    folders.meta_dir(out).mkdir(parents=True, exist_ok=True)
    with open(folders.meta_dir(out) / folders.SOURCES_FILE, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["asset_id", "source_path", "source_format", "licence", "sha256"])
        if layout.has_table(curated, folders.ASSETS):
            cols = ["asset_id", "source_path", "source_format", "licence", "sha256"]
            for b in ShardReader(curated, "assets", columns=cols).iter_batches():
                for r in b.to_pylist():
                    if r["asset_id"] in used_assets:
                        w.writerow(
                            [
                                r["asset_id"],
                                tables.relative_source(r["source_path"], root),
                                r["source_format"],
                                r["licence"] or "",
                                r["sha256"],
                            ]
                        )
    return lic, assets_by_lic, formats, set(used_assets)


def publish(
    curated: str | os.PathLike,
    out: str | os.PathLike,
    *,
    lists: bool = False,
    splits: list[str] | None = None,
    name: str | None = None,
    repo: str | None = None,
    overwrite: bool = False,
    max_file_bytes: int = 512 << 20,
    assets: bool = False,
    progress: bool = False,
) -> PublishResult:
    """Write the Hub-ready dataset folder ``out`` from the curated folder ``curated``.

    Args:
        curated: the output of the curation pipeline.
        out: folder to create (refused when it exists and is not empty, unless ``overwrite``).
        lists: also write the motion arrays as nested fixed-size lists (``<name>_list`` columns).
        assets: also publish the asset rows (rest mesh, skin, textures) of the published clips, as the
            ``assets`` configuration.
        splits: publish only these splits (default all; an unknown one is a ValueError naming the ones present).
        name: the dataset's display name (default the folder name of ``out``).
        repo: the Hub repository id, used in the card's loading snippet.
        max_file_bytes: split files are cut to about this size.

    Raises:
        FileNotFoundError: ``curated`` is missing or holds no clip table.
        FileExistsError: ``out`` is not empty and ``overwrite`` is false.
    """
    curated, out = Path(curated), Path(out)
    clips_root = layout.final_clip_table(curated)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass --overwrite to replace it)")
    stats, root, _ = tables.scan(clips_root, splits)
    if not stats:
        raise ValueError(f"{clips_root}: the clip table is empty")
    stage = out.with_name(f".{out.name}.partial")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    try:
        total = sum(s.clips for s in stats.values())
        with tqdm(total=total, desc="publish", unit="clip", disable=not progress) as bar:
            schema = tables.write_splits(
                clips_root,
                stage,
                stats,
                root,
                lists=lists,
                max_file_bytes=max_file_bytes,
                progress=bar,
                curated=curated,
            )
        folders.meta_dir(stage).mkdir(exist_ok=True)
        meta = tables.info(stats, schema, lists, __version__)
        (folders.meta_dir(stage) / folders.INFO_FILE).write_text(json.dumps(meta, indent=1) + "\n")
        lic, assets_by_lic, formats, used = _licences(clips_root, curated, root, stage)
        asset_files: list[str] = []
        if assets:
            if not layout.has_table(curated, folders.ASSETS):
                raise FileNotFoundError(f"{curated} has no asset table (assets/*.parquet) to publish")
            asset_files, n_assets = tables.write_assets(curated, stage, used, root, max_file_bytes=max_file_bytes)
            meta["assets"] = {"files": asset_files, "assets": n_assets}
            (folders.meta_dir(stage) / folders.INFO_FILE).write_text(json.dumps(meta, indent=1) + "\n")
        card.write_published_card(
            stage,
            curated,
            name or out.name,
            repo or "",
            stats,
            lic,
            assets_by_lic,
            formats,
            lists,
            schema,
            asset_files,
        )
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(stage, out)
    files = sorted(str(p.relative_to(out).as_posix()) for p in out.rglob("*") if p.is_file())
    log.info("published %d clips in %d splits to %s", total, len(stats), out)
    return PublishResult(out, meta["splits"], files, asset_files)

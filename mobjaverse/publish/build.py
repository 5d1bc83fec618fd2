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

from mobjaverse_schemas import describe

from .. import __version__
from ..shards import ShardReader, shard_files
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
    (out / "meta").mkdir(parents=True, exist_ok=True)
    with open(out / "meta" / "sources.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["asset_id", "source_path", "source_format", "licence", "sha256"])
        if shard_files(curated / "assets", "assets") if (curated / "assets").is_dir() else []:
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


def _write_card(
    out: Path,
    curated: Path,
    name: str,
    repo: str,
    stats,
    lic,
    assets_by_lic,
    formats,
    lists: bool,
    schema,
    asset_files: list[str],
) -> None:
    rep = layout.report_files(curated)
    images = out / "images"
    renamed: dict[str, str] = {}
    for p in rep["plots"] + rep["contact_sheets"]:
        images.mkdir(exist_ok=True)
        shutil.copy2(p, images / p.name)
        renamed[p.name] = f"images/{p.name}"
    clips = sum(s.clips for s in stats.values())
    licence = card.card_licence(lic)
    first = next(iter(stats), "train")
    L = [card.header(name, stats, licence, clips, assets=bool(asset_files)), "", f"# {card.md_text(name)}", ""]
    L += [
        f"Rigged, animated 3D assets curated into one clip table: {clips} clips of "
        f"{len({h for s in stats.values() for h in s.topologies})} skeletal topologies, made with `mobjaverse` "
        f"{__version__}. Each row is one animation of one skeleton: the skeleton (parents, rest pose), the motion "
        "(local rotations and elastic offsets per frame and joint) and where it came from.",
        "",
    ]
    L += ["## Splits", "", "| split | clips | frames | topologies | files |", "|---|---:|---:|---:|---:|"]
    L += [
        f"| {card.md_text(s)} | {st.clips} | {st.frames} | {len(st.topologies)} | {len(st.files)} |"
        for s, st in stats.items()
    ]
    L += [
        "",
        "## How to decode the arrays",
        "",
        "Array columns are raw little-endian float32 bytes in row-major "
        "order; their shapes come from `num_frames` (T) and `num_joints` (J).",
        "",
        card.DECODE_SNIPPET.format(repo=repo or "path/to/this/folder", split=first),
    ]
    if lists:
        L += [card.LISTS_SNIPPET.format(repo=repo or "path/to/this/folder", split=first)]
    L += ["## Conventions", "", card.CONVENTIONS, ""]
    if asset_files:
        L += ["## Assets", "", card.ASSETS_SNIPPET.format(repo=repo or "path/to/this/folder", n=len(asset_files)), ""]
    L += [
        "## Columns",
        "",
        "Array columns give their dtype and shape (T = `num_frames`, J = `num_joints`).",
        "",
        describe(schema).replace("<", "&lt;").replace(">", "&gt;"),
        "",
        "`source_path` is relative to the folder all sources shared when the dataset was built.",
        "",
    ]
    if rep["contact_sheets"]:
        L += ["## Contact sheet", ""] + [f"![{p.stem}](images/{p.name})" for p in rep["contact_sheets"]] + [""]
    L += ["## Statistics", "", card.body_from_report(rep["markdown"], renamed), ""]
    L += [
        "## Licences and sources",
        "",
        card.licence_table(lic, assets_by_lic, formats),
        "",
        "Every asset with its source file (relative to the sources' common folder), format, licence and "
        "SHA-256: [`meta/sources.csv`](meta/sources.csv). Each clip row names its `licence`; use a clip under its "
        "own licence's terms.",
        "",
    ]
    cfg = layout.pipeline_config(curated)
    L += [
        "## How it was made",
        "",
        f"`mobjaverse` {__version__}, clip table schema "
        f"{tables.SCHEMA_VERSION}. Curation stages and their options (`meta/pipeline.json`):",
        "",
    ]
    if cfg is not None:
        (out / "meta" / "pipeline.json").write_text(json.dumps(cfg, indent=1) + "\n")
        stages = cfg.get("stages", [])
        for st in stages:
            nm, opts = (st[0], st[1]) if isinstance(st, list | tuple) and len(st) == 2 else (str(st), {})
            o = ", ".join(f"{k}={v}" for k, v in sorted(opts.items())) if isinstance(opts, dict) else ""
            L.append(f"1. `{nm}`" + (f": {o}" if o else ""))
    else:
        L.append("_No `pipeline.json` in the curated folder._")
    (out / "README.md").write_text("\n".join(L).rstrip() + "\n")
    if licence.get("license") == "other":
        M = [
            "# Licences",
            "",
            "The clips do not share one licence. Each clip row's `licence` column is binding for that clip.",
            "",
            card.licence_table(lic, assets_by_lic, formats),
            "",
        ]
        (out / "LICENSE.md").write_text("\n".join(M))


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
        (stage / "meta").mkdir(exist_ok=True)
        meta = tables.info(stats, schema, lists, __version__)
        (stage / "meta" / "info.json").write_text(json.dumps(meta, indent=1) + "\n")
        lic, assets_by_lic, formats, used = _licences(clips_root, curated, root, stage)
        asset_files: list[str] = []
        if assets:
            if not ((curated / "assets").is_dir() and shard_files(curated / "assets", "assets")):
                raise FileNotFoundError(f"{curated} has no asset table (assets/*.parquet) to publish")
            asset_files, n_assets = tables.write_assets(curated, stage, used, root, max_file_bytes=max_file_bytes)
            meta["assets"] = {"files": asset_files, "assets": n_assets}
            (stage / "meta" / "info.json").write_text(json.dumps(meta, indent=1) + "\n")
        _write_card(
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

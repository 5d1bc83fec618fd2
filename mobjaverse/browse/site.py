"""Write the static dataset browser: index, split and category pages, one page per clip with the 3D player.

Layout of the site (every name made by :func:`.pages.slug`, never taken from the data)::

    index.html                      every clip, filterable by joint count, category and name
    split-<name>.html               the clips of one split
    category-<name>.html            the clips of one category
    clips/<clip>.html               metadata, decisions, previews, the 3D player
    clips/<clip>.glb                the clip's glTF export (with the asset's skinned mesh where it has one)
    clips/<clip>.glb.js             the same bytes in base64, for pages opened from disk (file://)
    clips/<clip>.{thumb.png,sheet.png,gif,mp4}   the render stage's previews, when the dataset has them
    static/                         browse.css, browse.js, player.js (the review app's three.js player)

Browsers refuse ``fetch()`` of a local file from a ``file://`` page, so the clip page loads ``<clip>.glb.js``
(a script, which they do allow) there and hands the player a ``data:`` URL; from a web server it fetches the
``.glb``. Each file is written atomically; a clip whose export fails gets its page without the 3D view.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import pages
from .source import DatasetSource, clip_rows, decisions_by_clip, resolve

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
MARKER = ".mobjaverse-browse"
#: the site's folder of clip pages and their previews (the site's own layout, not a dataset table)
CLIP_PAGES = "clips"
THUMB_WIDTH = 360
#: Side of a clip's poster in the tables (one view at one frame, large enough to tell a dog from a man).
THUMB_SIDE = 160


@dataclass
class SiteResult:
    out: Path
    clips: int = 0
    with_3d: int = 0
    with_previews: int = 0
    failed: dict[str, str] = field(default_factory=dict)


def _write(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _prepare(out: Path) -> None:
    """Refuse to write into a non-empty folder this command did not make (it never deletes a user's files)."""
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).is_file():
        raise FileExistsError(
            f"{out}: a non-empty folder that is not a dataset browser site; give an empty or new folder"
        )
    if (out / MARKER).is_file():  # a rebuild: the pages of clips no longer listed must not linger
        for old in out.iterdir():
            if old.name not in (MARKER, ".renders"):
                shutil.rmtree(old) if old.is_dir() else old.unlink()
    out.mkdir(parents=True, exist_ok=True)
    _write(out / MARKER, "written by mobjaverse browse\n")


def _copy_static(out: Path, three_d: bool) -> None:
    for name in ("browse.css", "browse.js"):
        _write(out / "static" / name, (STATIC / name).read_bytes())
    if three_d:
        from ..viewer import bundle_path

        try:
            bundle = bundle_path()
        except FileNotFoundError as e:
            raise FileNotFoundError(f"{e}; or leave the 3D view out with --no-3d") from None
        _write(out / "static" / "player.js", bundle.read_bytes())
        legal = bundle.with_name(bundle.name + ".LEGAL.txt")
        if legal.is_file():
            _write(out / "static" / legal.name, legal.read_bytes())


def _poster_box(size: tuple[int, int], info: Path | None) -> tuple[int, int, int, int] | None:
    """The contact sheet's tile to show as a clip's poster: the second view (the three-quarter one of the preview
    layout; the only one when there is one) at the middle frame; None when ``render.json`` does not describe
    the sheet."""
    try:
        meta = json.loads(info.read_text()) if info is not None else None
        k, m = len(meta["cameras"]), len(meta["frames"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    from ..render.output import SHEET_PAD

    w, h = size
    pad = SHEET_PAD
    if k < 1 or m < 1 or (w - pad) % m or (h - pad) % k:
        return None
    ts = (w - pad) // m - pad
    if ts < 1 or (h - pad) // k - pad != ts:
        return None
    row, col = (1 if k > 1 else 0), m // 2
    x, y = pad + col * (ts + pad), pad + row * (ts + pad)
    return x, y, x + ts, y + ts


def _thumbnail(sheet: Path, dst: Path, info: Path | None = None) -> bool:
    """A clip's poster (one tile of its contact sheet, :data:`THUMB_SIDE` px, with Pillow from the render extra;
    the whole sheet scaled to :data:`THUMB_WIDTH` when the tile cannot be found); False when none can be made."""
    try:
        from PIL import Image
    except ImportError:
        return False
    try:
        with Image.open(sheet) as im:
            im = im.convert("RGB")
            box = _poster_box(im.size, info)
            if box is not None:
                im = im.crop(box).resize((THUMB_SIDE, THUMB_SIDE), Image.LANCZOS)
            else:
                w, h = im.size
                if w > THUMB_WIDTH:
                    im = im.resize((THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w))), Image.LANCZOS)
            tmp = dst.with_name(f".{dst.name}.tmp{os.getpid()}.png")
            im.save(tmp, format="PNG", optimize=True)
            os.replace(tmp, dst)
        return True
    except (OSError, ValueError) as e:
        log.warning("%s: no thumbnail (%s)", sheet, e)
        return False


def _render_missing(src: DatasetSource, rows: list[dict[str, Any]], out: Path, progress: bool) -> None:
    """``--render``: previews of the clips that have none, by :mod:`mobjaverse.render`, kept in ``SITE/.renders``."""
    try:
        from ..render.batch import render_dataset
        from ..render.renderer import PREVIEW_FRAMING, RenderOptions
    except ImportError as e:
        raise ImportError(f"--render needs the renderer: pip install 'mobjaverse[render]' ({e})") from e
    todo = [r["clip_id"] for r in rows if not src.previews(r["clip_id"])]
    if not todo:
        return
    cache = out / ".renders"
    summary = render_dataset(
        src.clips,
        cache,
        todo,
        RenderOptions(views=3, frames=8, size=256, skeleton=True, **PREVIEW_FRAMING),
        assets_dir=src.assets,
        video="gif",
        frames=False,
        progress=progress,
    )
    for cid, why in summary.failed.items():
        log.warning("clip %s: no preview (%s)", cid, why)
    src.renders.append(cache)


def _glb(reader, assets, clip_id: str, max_bytes: int) -> bytes:
    from ..viewer import clip_glb

    clip = reader.clip(clip_id)
    asset = None
    if assets is not None:
        try:
            asset = assets.asset(clip.asset_id)
        except KeyError:
            asset = None
    data = clip_glb(clip, asset)
    if len(data) > max_bytes:
        raise ValueError(f"its GLB is {len(data) / 1e6:.1f} MB, over the limit of {max_bytes / 1e6:.0f} MB")
    return data


def build_site(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    limit: int | None = None,
    three_d: bool = True,
    render: bool = False,
    max_glb_mb: float = 64.0,
    progress: bool = False,
) -> SiteResult:
    """Write the browser of ``dataset`` into ``out`` (see the module docstring); returns what was written."""
    from ..shards import ShardReader

    src = resolve(dataset)
    out = Path(out)
    _prepare(out)
    rows = clip_rows(src, limit)
    if render:
        _render_missing(src, rows, out, progress)
    _copy_static(out, three_d)
    result = SiteResult(out=out, clips=len(rows))
    for r in rows:
        r["slug"] = pages.slug(r["clip_id"])
        r["page"] = f"clips/{r['slug']}.html"
        try:
            r["meta"] = json.loads(r.get("meta_json") or "{}")
        except ValueError:
            r["meta"] = {}
        if not isinstance(r["meta"], dict):
            r["meta"] = {}

    splits = Counter(r.get("split") or "none" for r in rows)
    cats = Counter(r.get("category") or "unknown" for r in rows)
    groups = {
        "splits": [(s, pages.slug(s, "split-") + ".html", n) for s, n in sorted(splits.items())],
        "categories": [(c, pages.slug(c, "category-") + ".html", n) for c, n in sorted(cats.items())],
    }
    header_top, header_clip = pages.nav("", groups), pages.nav("../", groups)
    decisions = decisions_by_clip(src, {r["clip_id"] for r in rows})
    reader = ShardReader(src.clips, "clips") if three_d else None
    assets = ShardReader(src.assets, "assets") if (three_d and src.assets is not None) else None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is a base dependency; a bare environment still builds the site

        def tqdm(x, **_):
            return x

    for i, r in enumerate(tqdm(rows, desc="browse", unit="clip", disable=not progress)):
        base = out / CLIP_PAGES / r["slug"]
        previews: dict[str, str] = {}
        for kind, path in src.previews(r["clip_id"]).items():
            name = f"{r['slug']}.{'sheet.png' if kind == 'sheet' else kind}"
            _write(out / CLIP_PAGES / name, path.read_bytes())
            previews[kind] = name
        info = src.previews(r["clip_id"], ("info",)).get("info")
        if "sheet" in previews and _thumbnail(
            out / CLIP_PAGES / previews["sheet"], base.with_suffix(".thumb.png"), info
        ):
            r["thumb"] = f"clips/{r['slug']}.thumb.png"
        elif "sheet" in previews or "gif" in previews:
            r["thumb"] = f"clips/{previews.get('sheet') or previews['gif']}"
        result.with_previews += bool(previews)
        player, note = None, None
        if three_d:
            try:
                data = _glb(reader, assets, r["clip_id"], int(max_glb_mb * 1e6))
                _write(base.with_suffix(".glb"), data)
                script = f'window.MOBJAVERSE_GLB = "{base64.b64encode(data).decode("ascii")}";\n'
                _write(base.with_suffix(".glb.js"), script)
                player = {"glb": f"{r['slug']}.glb", "script": f"{r['slug']}.glb.js", "bytes": len(data)}
                result.with_3d += 1
            except Exception as e:  # one clip's export failing costs its 3D view, never the site
                log.warning("clip %s: no 3D view (%s: %s)", r["clip_id"], type(e).__name__, e)
                result.failed[r["clip_id"]] = f"{type(e).__name__}: {e}"
                note = f"No 3D view: the export failed ({type(e).__name__})."
        else:
            note = "3D view left out (--no-3d)."
        prev = f"{rows[i - 1]['slug']}.html" if i > 0 else None
        nxt = f"{rows[i + 1]['slug']}.html" if i + 1 < len(rows) else None
        html = pages.clip_page(r, header_clip, decisions.get(r["clip_id"], []), player, previews, (prev, nxt), note)
        _write(base.with_suffix(".html"), html)

    cat_names = sorted({r.get("category") for r in rows if r.get("category")})
    per_split = ", ".join(f"{pages.e(s)} {n}" for s, n in sorted(splits.items()))
    summary = f"{len(rows)} clips ({per_split}); {result.with_previews} with previews" + (
        f"; the first {limit} of the dataset" if limit is not None else ""
    )
    name = src.dataset.resolve().name or "dataset"
    _write(out / "index.html", pages.listing_page(f"{name}: all clips", summary, rows, header_top, cat_names))
    for label, fname, n in groups["splits"]:
        sub = [r for r in rows if (r.get("split") or "none") == label]
        _write(out / fname, pages.listing_page(f"{name}: split {label}", f"{n} clips", sub, header_top, cat_names))
    for label, fname, n in groups["categories"]:
        sub = [r for r in rows if (r.get("category") or "unknown") == label]
        _write(out / fname, pages.listing_page(f"{name}: {label}", f"{n} clips", sub, header_top, cat_names))
    return result

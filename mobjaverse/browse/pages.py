"""HTML of the dataset browser's pages. Every value from the dataset is escaped here, once, at the point of use.

Clip names, categories, licences and metadata are untrusted: text goes through :func:`html.escape` (quotes
too, so it is safe in attributes), file names are made by :func:`slug` (never taken from the data), and the
pages carry no inline script (a Content-Security-Policy forbids it), so injected markup cannot run.
"""

from __future__ import annotations

import hashlib
import json
import re
from html import escape
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any

CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; media-src 'self'; "
    "connect-src 'self' data: blob:; object-src 'none'; base-uri 'none'; form-action 'none'"
)
MAX_JOINT_NAMES = 512


def e(value: Any) -> str:
    """Escaped text of a value ('' for None)."""
    return "" if value is None else escape(str(value), quote=True)


def slug(text: str, prefix: str = "") -> str:
    """A file-name-safe, collision-free name for an untrusted string: readable part plus a short hash."""
    readable = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_")[:48] or "x"
    return f"{prefix}{readable}-{hashlib.blake2b(text.encode(), digest_size=4).hexdigest()}"


def is_absolute(path: str) -> bool:
    return PurePosixPath(path).is_absolute() or PureWindowsPath(path).is_absolute() or path.startswith("~")


def public_path(path: str | None) -> str | None:
    """A source path as shown: an absolute path (a machine's) becomes its file name."""
    if not path:
        return path
    return PureWindowsPath(path).name if is_absolute(path) else path


def scrub(value: Any) -> Any:
    """Metadata with absolute paths reduced to file names (no machine path reaches the site)."""
    if isinstance(value, dict):
        return {str(k): scrub(v) for k, v in value.items()}
    if isinstance(value, list):
        return [scrub(v) for v in value]
    if isinstance(value, str) and is_absolute(value):
        return public_path(value)
    return value


def page(title: str, body: str, root: str, scripts: tuple[str, ...] = (), body_attrs: str = "") -> str:
    """A whole page; ``root`` is the relative way up to the site's top folder ('' or '../')."""
    tags = "".join(f'<script src="{root}static/{s}"></script>' for s in scripts)
    return (
        f'<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<meta name="referrer" content="no-referrer"><link rel="icon" href="data:,">'
        f'<title>{e(title)}</title><link rel="stylesheet" href="{root}static/browse.css">{tags}</head>\n'
        f"<body{body_attrs}>{body}</body></html>\n"
    )


def nav(root: str, groups: dict[str, list[tuple[str, str, int]]]) -> str:
    """The site's header: a link home and one per split and category (``(label, file, count)``)."""
    parts = [f'<a class="home" href="{root}index.html">Dataset</a>']
    for title, items in groups.items():
        links = " ".join(f'<a href="{root}{f}">{e(label)} <span class="n">{n}</span></a>' for label, f, n in items)
        parts.append(f'<span class="group"><b>{e(title)}:</b> {links}</span>')
    return f'<header class="nav">{" ".join(parts)}</header>'


def filters(categories: list[str], jmin: int, jmax: int) -> str:
    opts = "".join(f'<option value="{e(c)}">{e(c)}</option>' for c in categories)
    return (
        f'<form class="filters" id="filters" autocomplete="off">'
        f'<label>joints <input type="number" id="jmin" min="0" value="{jmin}"></label>'
        f'<label>to <input type="number" id="jmax" min="0" value="{jmax}"></label>'
        f'<label>category <select id="category"><option value="">all</option>{opts}</select></label>'
        f'<label>name <input type="search" id="text" placeholder="clip name or id"></label>'
        f'<button type="reset" id="reset">reset</button>'
        f'<span id="shown" data-testid="shown"></span></form>'
    )


def clip_table(rows: list[dict[str, Any]], root: str) -> str:
    """The listing: one row per clip, with the values the filters read as data attributes."""
    out = [
        '<table class="clips" id="clips"><thead><tr><th>preview</th><th>clip</th><th>joints</th>'
        "<th>frames</th><th>category</th><th>split</th><th>source</th><th>licence</th></tr></thead><tbody>"
    ]
    for r in rows:
        thumb = (
            f'<img loading="lazy" alt="" src="{root}{e(r["thumb"])}">'
            if r.get("thumb")
            else '<span class="none">no preview</span>'
        )
        cat = r.get("category") or ""
        out.append(
            f'<tr data-joints="{int(r["num_joints"])}" data-category="{e(cat)}" '
            f'data-text="{e((r["clip_name"] + " " + r["clip_id"]).lower())}">'
            f'<td class="thumb">{thumb}</td>'
            f'<td><a class="clip" href="{root}{e(r["page"])}">{e(r["clip_name"])}</a>'
            f'<div class="id">{e(r["clip_id"])}</div></td>'
            f'<td class="num">{int(r["num_joints"])}</td>'
            f'<td class="num">{int(r["num_frames"])} <span class="unit">@ {float(r["fps"]):g} fps</span></td>'
            f"<td>{e(cat) or '<i>unknown</i>'}</td><td>{e(r.get('split')) or '<i>none</i>'}</td>"
            f'<td>{e(public_path(r.get("source_path")))} <span class="unit">{e(r.get("source_format"))}</span></td>'
            f"<td>{e(r.get('licence')) or '<i>unknown</i>'}</td></tr>"
        )
    out.append("</tbody></table></div>")
    return "".join(out)


def listing_page(title: str, summary: str, rows: list[dict[str, Any]], header: str, categories: list[str]) -> str:
    joints = [int(r["num_joints"]) for r in rows] or [0]
    body = (
        f'{header}<main><h1>{e(title)}</h1><p class="summary">{summary}</p>'
        f"{filters(categories, min(joints), max(joints))}{clip_table(rows, '')}</main>"
    )
    return page(title, body, "", scripts=("browse.js",))


def _kv(items: list[tuple[str, str]]) -> str:
    return '<dl class="meta">' + "".join(f"<dt>{e(k)}</dt><dd>{v}</dd>" for k, v in items) + "</dl>"


def decisions_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return '<p class="none">No stage dropped or changed this clip.</p>'
    out = [
        '<div class="table-scroll"><table class="decisions"><thead><tr><th>stage</th><th>kept</th><th>changed</th>'
        "<th>reason</th><th>message</th><th>metrics</th></tr></thead><tbody>"
    ]
    for d in rows:
        metrics = "<br>".join(f"{e(k)} = {float(v):.4g}" for k, v in sorted(d["metrics"].items()))
        out.append(
            f"<tr><td>{e(d['stage'])}</td><td>{'yes' if d['kept'] else 'no'}</td>"
            f"<td>{'yes' if d['changed'] else 'no'}</td><td>{e(d['reason'])}</td>"
            f'<td class="message">{e(d["message"])}</td><td class="unit metrics">{metrics}</td></tr>'
        )
    out.append("</tbody></table></div>")
    return "".join(out)


def clip_page(
    r: dict[str, Any],
    header: str,
    decisions: list[dict[str, Any]],
    player: dict[str, Any] | None,
    previews: dict[str, str],
    neighbours: tuple[str | None, str | None],
    note: str | None,
) -> str:
    """One clip: the 3D player, previews, metadata, joint names, decisions, further metadata."""
    meta = scrub(r.get("meta") or {})
    names = [str(n) for n in r.get("joint_names") or []]
    items = [
        ("clip id", e(r["clip_id"])),
        ("asset id", e(r["asset_id"])),
        ("joints", str(int(r["num_joints"]))),
        (
            "frames",
            f"{int(r['num_frames'])} at {float(r['fps']):g} fps "
            f"({int(r['num_frames']) / max(float(r['fps']), 1e-9):.2f} s)",
        ),
        ("category", e(r.get("category")) or "<i>unknown</i>"),
        ("split", e(r.get("split")) or "<i>none</i>"),
        ("source", f"{e(public_path(r.get('source_path')))} ({e(r.get('source_format'))})"),
        ("licence", e(r.get("licence")) or "<i>unknown</i>"),
    ]
    if isinstance(meta.get("vlm"), dict):
        v = meta["vlm"]
        conf = v.get("confidence")
        conf = f" (confidence {conf:.2f})" if isinstance(conf, (int, float)) else ""
        items.append(("VLM verdict", f"<b>{e(v.get('label'))}</b>{conf}<br>{e(v.get('rationale'))}"))
    prev, nxt = neighbours
    links = " ".join(
        x
        for x in (
            f'<a rel="prev" href="{e(prev)}">&larr; previous</a>' if prev else "",
            f'<a rel="next" href="{e(nxt)}">next &rarr;</a>' if nxt else "",
        )
        if x
    )
    view = ""
    if player is not None:
        view = (
            f'<div class="player" id="player" data-testid="player" data-glb="{e(player["glb"])}" '
            f'data-glb-script="{e(player["script"])}" data-fps="{float(r["fps"]):g}"></div>'
            f'<p class="small"><a href="{e(player["glb"])}" download>download the clip as GLB</a> '
            f"({player['bytes'] / 1e6:.2f} MB)</p>"
        )
    elif note:
        view = f'<p class="none">{e(note)}</p>'
    media = []
    if "gif" in previews:
        media.append(f'<img alt="preview" src="{e(previews["gif"])}">')
    if "mp4" in previews:
        media.append(f'<video controls loop muted src="{e(previews["mp4"])}"></video>')
    if "sheet" in previews:
        media.append(f'<img class="sheet" alt="contact sheet" src="{e(previews["sheet"])}">')
    shown_names = "".join(f"<li>{e(n) or '<i>unnamed</i>'}</li>" for n in names[:MAX_JOINT_NAMES])
    more = f"<li>... and {len(names) - MAX_JOINT_NAMES} more</li>" if len(names) > MAX_JOINT_NAMES else ""
    body = (
        f'{header}<main class="clip-page"><p class="pager">{links}</p>'
        f'<h1 data-testid="clip-name">{e(r["clip_name"])}</h1><div class="cols"><section class="view">{view}'
        f'<div class="media">{"".join(media)}</div></section><section class="info">{_kv(items)}'
        f'<details><summary>{len(names)} joint names</summary><ol start="0">{shown_names}{more}</ol></details>'
        f"<details><summary>further metadata</summary><pre>{e(json.dumps(meta, indent=1, sort_keys=True))}"
        f"</pre></details></section></div>"
        # the decisions span the page: six columns of messages and metrics do not fit beside the player
        f'<section class="decisions"><h2>Decisions</h2>{decisions_table(decisions)}</section></main>'
    )
    scripts = ("player.js", "browse.js") if player is not None else ("browse.js",)
    return page(str(r["clip_name"]), body, "../", scripts=scripts)

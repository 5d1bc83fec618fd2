"""The dataset cards (``README.md``) the project writes, and their parts.

A curated folder's card (:func:`write_curated_card`, called by the curation runner) names each table as a
Hugging Face ``datasets`` configuration. A published folder's card (:func:`write_published_card`, called by
:func:`mobjaverse.publish.build.publish`) adds the Hub's YAML header, statistics, plots, licences, the pipeline
config and how to decode the arrays.
"""

from __future__ import annotations

import json
import re
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

from mobjaverse_schemas import SCHEMA_VERSION, describe, layout

from .. import __version__
from ..tasks.atomic import write_bytes_atomic
from . import layout as found

#: Licence spellings found in sources -> the Hub's licence identifiers.
_HUB_LICENCES = {
    "cc0-1.0": "cc0-1.0",
    "cc0": "cc0-1.0",
    "public domain": "cc0-1.0",
    "cc-by-4.0": "cc-by-4.0",
    "cc-by-3.0": "cc-by-3.0",
    "cc-by-sa-4.0": "cc-by-sa-4.0",
    "cc-by-sa-3.0": "cc-by-sa-3.0",
    "cc-by-nc-4.0": "cc-by-nc-4.0",
    "cc-by-nc-sa-4.0": "cc-by-nc-sa-4.0",
    "cc-by-nd-4.0": "cc-by-nd-4.0",
    "cc-by-nc-nd-4.0": "cc-by-nc-nd-4.0",
    "mit": "mit",
    "apache-2.0": "apache-2.0",
    "odc-by": "odc-by",
    "odbl": "odbl",
    "pddl": "pddl",
    "bsd-3-clause": "bsd-3-clause",
    "gpl-3.0": "gpl-3.0",
}


def hub_licence(value: str | None) -> str | None:
    """The Hub identifier of a licence string (``CC-BY 4.0`` -> ``cc-by-4.0``), or None when not recognised."""
    if not value:
        return None
    k = re.sub(r"[\s_]+", "-", value.strip().lower()).replace("cc-by-", "cc-by-").replace("--", "-")
    k = re.sub(r"^cc-?(by|0)", lambda m: "cc-" + m.group(1) if m.group(1) == "by" else "cc0", k)
    k = re.sub(r"-(\d)(?:\.0)?$", lambda m: f"-{m.group(1)}.0", k) if k.startswith("cc") else k
    return _HUB_LICENCES.get(k) or _HUB_LICENCES.get(value.strip().lower())


def card_licence(licences: Counter) -> dict[str, str]:
    """The header's licence fields: one Hub id when every clip shares one, else ``other`` naming the mix."""
    ids = {hub_licence(k) for k in licences}
    if len(ids) == 1 and None not in ids:
        return {"license": ids.pop()}
    if set(licences) == {None}:
        return {"license": "unknown"}
    return {"license": "other", "license_name": "mixed-per-clip", "license_link": "LICENSE.md"}


#: what a string from an asset becomes in the card's Markdown: HTML's specials as entities, Markdown's
#: punctuation backslash-escaped (``|`` included, so a table cell stays one cell)
_MD_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
_MD_PUNCTUATION = set("\\`*_[]|~#")


def md_text(value: object) -> str:
    """``value`` as literal text for a Markdown table cell or line (strings from assets are data, not markup).

    Line breaks and other whitespace runs become one space (a newline would end the table row); HTML's
    special characters become entities; the Markdown punctuation that can open markup inside a line
    (emphasis, code, links and images, strike-through, cells) is backslash-escaped. The text never starts a
    line of the card (it follows ``| `` or ``# ``), so no heading, list or ``---`` rule can come from it.
    """
    text = " ".join(str(value).split())
    out = []
    for ch in text:
        if ch in _MD_ESCAPES:
            out.append(_MD_ESCAPES[ch])
        elif ch in _MD_PUNCTUATION:
            out.append("\\" + ch)
        elif ord(ch) < 32 or 0x7F <= ord(ch) < 0xA0:
            out.append(" ")  # control characters have no place in a card
        else:
            out.append(ch)
    return "".join(out)


def _yaml_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=True)  # a JSON string (ASCII, every control escaped) is a valid YAML scalar


def header(name: str, splits: dict[str, Any], licence: dict[str, str], clips: int, assets: bool = False) -> str:
    size = (
        "n<1K"
        if clips < 1_000
        else "1K<n<10K"
        if clips < 10_000
        else "10K<n<100K"
        if clips < 100_000
        else "100K<n<1M"
        if clips < 1_000_000
        else "n>1M"
    )
    lines = ["---", f"pretty_name: {_yaml_str(name)}"]
    lines += [f"{k}: {_yaml_str(v)}" for k, v in licence.items()]
    lines += [
        "tags:",
        "- motion",
        "- animation",
        "- skeleton",
        "- 3d",
        "- rigging",
        f"size_categories:\n- {size}",
        "configs:",
        "- config_name: default",
        "  data_files:",
    ]
    for s in splits:
        lines += [f"  - split: {s}", f"    path: data/{s}-*.parquet"]
    if assets:
        lines += ["- config_name: assets", "  data_files: assets/*.parquet"]
    lines.append("---")
    return "\n".join(lines)


DECODE_SNIPPET = """```python
import numpy as np
from datasets import load_dataset

ds = load_dataset("{repo}", split="{split}")          # or load_dataset("parquet", data_files=...)
row = ds[0]
T, J = row["num_frames"], row["num_joints"]
rotations = np.frombuffer(row["rotations"], "<f4").reshape(T, J, 4)      # local rotations, (w, x, y, z)
offsets = np.frombuffer(row["offsets"], "<f4").reshape(T, J, 3)          # elastic offsets, metres
rest_rotations = np.frombuffer(row["rest_rotations"], "<f4").reshape(J, 4)
rest_positions = np.frombuffer(row["rest_positions"], "<f4").reshape(J, 3)
parents = np.asarray(row["parents"])                                     # -1 for the root (joint 0)
```

The same with any Parquet reader, no Python needed to see the metadata:

```sql
-- duckdb
SELECT split, count(*) AS clips, sum(num_frames) AS frames FROM 'data/*.parquet' GROUP BY split;
```

Every array column's dtype and shape formula is in `meta/info.json` (`columns.<name>.shape_formula`).
"""

LISTS_SNIPPET = """Every motion array also has a typed nested-list column in its own shape (`rotations_list`:
frames x joints x 4), which `datasets`, SQL and dataframe tools read directly:

```python
ds = load_dataset("{repo}", split="{split}").with_format("numpy")
rotations = ds[0]["rotations_list"]                                      # float32, (T, J, 4)
```

```sql
SELECT clip_id, rotations_list[1][1] AS first_frame_first_joint FROM 'data/train-*.parquet' LIMIT 3;
```
"""

ASSETS_SNIPPET = """The `assets` configuration ({n} file(s) under `assets/`) holds the rig each clip animates
(`asset_id` is the key): the rest mesh (`vertices` N×3, `faces` F×3, `uvs` N×2), the skin (`skin_joints` and
`skin_weights`, N×K) and the textures, in the ingested skeleton's joint order and units. A curated clip may
have fewer joints (removed by curation) and be standardised; its `meta_json` keeps `source_joints` and
`standardise`, so `mobjaverse.rig.asset_for_clip(asset, clip)` maps the asset onto the clip (and
`mobjaverse export` writes the pair as an animated glTF character).

```python
assets = load_dataset("{repo}", "assets", split="train")
```
"""

CONVENTIONS = """Metres, Y up, right-handed; quaternions are unit and scalar first (w, x, y, z).
Skeletons are topologically sorted with one root at index 0 (`parents[0] == -1`). `rest_rotations` `m` and
`rest_positions` `p` are the rest pose's global joint frames. The motion is, per frame `t` and joint `i`, a
local rotation `r[t,i]` relative to the rest frame and an elastic offset `o[t,i]` in it. Posed globals follow
by forward kinematics (for the root take `m_f = m*_f = I`, `p_f = p*_f = 0`):

    m*[t,i] = m*[t,f] · m_f⁻¹ · m_i · r[t,i]
    p*[t,i] = p*[t,f] + (m*[t,f] · m_f⁻¹) · ((p_i − p_f) + m_i · o[t,i])

where `f = parents[i]`; with the `mobjaverse` package, `ShardReader(...).clip(i).world()` does this."""


def licence_table(licences: Counter, assets_by_licence: Counter, formats: dict[str | None, Counter]) -> str:
    rows = ["| licence | clips | assets | source formats |", "|---|---:|---:|---|"]
    for lic, n in sorted(licences.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        f = ", ".join(f"{md_text(k)}: {v}" for k, v in sorted(formats[lic].items(), key=lambda kv: str(kv[0])))
        rows.append(f"| {md_text(lic or 'unknown')} | {n} | {assets_by_licence[lic]} | {f} |")
    return "\n".join(rows)


def body_from_report(markdown: str | None, image_names: dict[str, str]) -> str:
    """The report's Markdown under the card's own headings (one level down), with image links rewritten."""
    if not markdown:
        return "_The curated folder has no report (`report/report.md`); run the stats stage to add one._"
    out = []
    for line in markdown.splitlines():
        if line.startswith("# "):
            continue
        if line.startswith("#"):
            line = "#" + line
        for old, new in image_names.items():
            line = line.replace(f"]({old})", f"]({new})")
        out.append(line)
    return "\n".join(out).strip()


def write_published_card(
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
    """Write the published folder ``out``'s card (``README.md``), ``LICENSE.md`` when the clips do not share one
    licence, ``meta/pipeline.json`` and ``images/`` (the report's plots and contact sheets of ``curated``)."""
    rep = found.report_files(curated)
    images = layout.images_dir(out)
    renamed: dict[str, str] = {}
    for p in rep["plots"] + rep["contact_sheets"]:
        images.mkdir(exist_ok=True)
        shutil.copy2(p, images / p.name)
        renamed[p.name] = f"images/{p.name}"
    clips = sum(s.clips for s in stats.values())
    licence = card_licence(lic)
    first = next(iter(stats), "train")
    L = [header(name, stats, licence, clips, assets=bool(asset_files)), "", f"# {md_text(name)}", ""]
    L += [
        f"Rigged, animated 3D assets curated into one clip table: {clips} clips of "
        f"{len({h for s in stats.values() for h in s.topologies})} skeletal topologies, made with `mobjaverse` "
        f"{__version__}. Each row is one animation of one skeleton: the skeleton (parents, rest pose), the motion "
        "(local rotations and elastic offsets per frame and joint) and where it came from.",
        "",
    ]
    L += ["## Splits", "", "| split | clips | frames | topologies | files |", "|---|---:|---:|---:|---:|"]
    L += [
        f"| {md_text(s)} | {st.clips} | {st.frames} | {len(st.topologies)} | {len(st.files)} |"
        for s, st in stats.items()
    ]
    L += [
        "",
        "## How to decode the arrays",
        "",
        "Array columns are raw little-endian float32 bytes in row-major "
        "order; their shapes come from `num_frames` (T) and `num_joints` (J).",
        "",
        DECODE_SNIPPET.format(repo=repo or "path/to/this/folder", split=first),
    ]
    if lists:
        L += [LISTS_SNIPPET.format(repo=repo or "path/to/this/folder", split=first)]
    L += ["## Conventions", "", CONVENTIONS, ""]
    if asset_files:
        L += ["## Assets", "", ASSETS_SNIPPET.format(repo=repo or "path/to/this/folder", n=len(asset_files)), ""]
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
    L += ["## Statistics", "", body_from_report(rep["markdown"], renamed), ""]
    L += [
        "## Licences and sources",
        "",
        licence_table(lic, assets_by_lic, formats),
        "",
        "Every asset with its source file (relative to the sources' common folder), format, licence and "
        "SHA-256: [`meta/sources.csv`](meta/sources.csv). Each clip row names its `licence`; use a clip under its "
        "own licence's terms.",
        "",
    ]
    cfg = found.pipeline_config(curated)
    L += [
        "## How it was made",
        "",
        f"`mobjaverse` {__version__}, clip table schema "
        f"{SCHEMA_VERSION}. Curation stages and their options (`meta/pipeline.json`):",
        "",
    ]
    if cfg is not None:
        (layout.meta_dir(out) / layout.PIPELINE_FILE).write_text(json.dumps(cfg, indent=1) + "\n")
        stages = cfg.get("stages", [])
        for st in stages:
            nm, opts = (st[0], st[1]) if isinstance(st, list | tuple) and len(st) == 2 else (str(st), {})
            o = ", ".join(f"{k}={v}" for k, v in sorted(opts.items())) if isinstance(opts, dict) else ""
            L.append(f"1. `{nm}`" + (f": {o}" if o else ""))
    else:
        L.append("_No `pipeline.json` in the curated folder._")
    layout.card_file(out).write_text("\n".join(L).rstrip() + "\n")
    if licence.get("license") == "other":
        M = [
            "# Licences",
            "",
            "The clips do not share one licence. Each clip row's `licence` column is binding for that clip.",
            "",
            licence_table(lic, assets_by_lic, formats),
            "",
        ]
        (out / layout.LICENCE_FILE).write_text("\n".join(M))


def curated_card(folder: str | Path) -> str:
    """The card of a curated folder: one ``datasets`` configuration per table present (``clips`` the default)."""
    lines = ["---", "configs:"]
    for t in layout.CURATED_TABLES:
        if layout.table_dir(folder, t).is_dir():
            lines += [f"- config_name: {t}", f'  data_files: "{t}/*.parquet"']
            lines += ["  default: true"] if t == layout.CLIPS else []
    lines += [
        "---",
        "",
        "# Curated Mobjaverse clips",
        "",
        "Tables (Parquet): `clips/` (the curated clip table), `decisions/` (every clip a stage dropped or "
        "changed), `failures/` (files the ingest could not read), `assets/` (meshes and skins). "
        f"The report is in `{layout.REPORT_DIR}/{layout.REPORT_MD}`.",
        "",
    ]
    return "\n".join(lines)


def write_curated_card(folder: str | Path) -> None:
    """Write :func:`curated_card` as the folder's ``README.md`` (atomically; untouched when already the same)."""
    text = curated_card(folder)
    card = layout.card_file(folder)
    if not card.exists() or card.read_text() != text:
        write_bytes_atomic(card, text.encode())

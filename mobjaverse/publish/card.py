"""The dataset card (``README.md``): the Hub's YAML header, statistics, plots, licences, config, decoding."""

from __future__ import annotations

import json
import re
from collections import Counter
from typing import Any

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

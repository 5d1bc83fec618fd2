"""The dataset report: counts per stage and reason, topologies, frames, joints, categories, splits.

:func:`collect` reads a curated folder (the stages' ``_stage.json`` summaries, the curated clip table's
light columns, the ingest's failures) into one JSON-able dict; :func:`write_report` writes
``report/report.json``, ``report/report.md`` and PNG plots (matplotlib with the Agg backend), among them
the paper's label distribution figure (``categories.png``). Nothing here loads motion arrays, and nothing holds
a whole table: the light columns are read a batch at a time into counts (distinct values as Arrow arrays).
"""

from __future__ import annotations

import logging
import os
from collections import Counter, defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from mobjaverse.shards import shard_files, system_memory_pool
from mobjaverse_schemas import CATEGORIES, layout

from .tasks import read_json, write_json_atomic

log = logging.getLogger(__name__)

LIGHT_COLUMNS = [
    "clip_id",
    "asset_id",
    "num_joints",
    "num_frames",
    "fps",
    "topology_hash",
    "category",
    "category_inferred",
    "split",
    "source_format",
]
JOINT_BINS = [2, 4, 8, 16, 24, 32, 48, 64, 96, 128, 100000]


#: rows per batch the report reads at a time (it never holds a whole table)
BATCH_ROWS = 8192


def _table_batches(folder: Path, table: str, columns: list[str]) -> Iterator[list[dict[str, Any]]]:
    """The rows of a table's ``columns``, a batch at a time in table order (not memory-mapped: a long scan's pages
    would otherwise stay in this process's resident memory)."""
    for f in shard_files(folder, table) if (folder / table).is_dir() else []:
        pf = pq.ParquetFile(f, memory_map=False)
        for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=columns, use_threads=False):
            yield batch.to_pylist()


class _Distinct:
    """How many distinct values a stream of Arrow arrays holds, kept as Arrow arrays (tens of bytes a value)."""

    def __init__(self):
        self.parts: list[pa.Array] = []
        self.size = 0
        self.compact = 0

    def add(self, values: list) -> None:
        arr = pc.unique(pa.array(values, pa.string()))
        self.parts.append(arr)
        self.size += len(arr)
        if self.size > 2 * self.compact + 65536:
            self._merge()

    def _merge(self) -> None:
        if len(self.parts) > 1:
            self.parts = [pc.unique(pa.concat_arrays(self.parts))]
        self.size = self.compact = sum(len(p) for p in self.parts)

    def __len__(self) -> int:
        self._merge()
        return self.size


def final_clips_dir(run_dir: Path) -> Path:
    """Where the curated clips are: ``clips/`` once published, else the last stage that wrote clips."""
    if layout.clips_dir(run_dir).is_dir():
        return run_dir
    with_clips = [d for d in layout.stage_dirs(run_dir) if layout.clips_dir(d).is_dir()]
    if not with_clips:
        raise FileNotFoundError(f"{run_dir} holds no curated clips: run `python -m mobjaverse_pipelines run` first")
    return with_clips[-1]


def collect(run_dir: str | os.PathLike, clips_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Everything the report shows, as a JSON-able dict."""
    with system_memory_pool():  # what the scans free is reused, not kept in proportion to the tables
        return _collect(run_dir, clips_dir)


def _collect(run_dir: str | os.PathLike, clips_dir: str | os.PathLike | None) -> dict[str, Any]:
    run_dir = Path(run_dir)
    clips_dir = Path(clips_dir) if clips_dir is not None else final_clips_dir(run_dir)
    stages = []
    for d in layout.stage_dirs(run_dir):
        if not layout.stage_file(d).exists():
            continue
        s = read_json(layout.stage_file(d))
        if "counts" not in s:
            continue
        c = s["counts"]
        stages.append(
            {
                "stage": s["stage"],
                "in": s["rows_in"],
                "out": s["rows_out"],
                "tasks": s["tasks"],
                "dropped": {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("dropped:")},
                "changed": {k.split(":", 1)[1]: v for k, v in c.items() if k.startswith("changed:")},
                "task_seconds": s["task_seconds"],
                "wall_seconds": s["wall_seconds"],
                "warm_up_seconds": s.get("warm_up_seconds", 0),
                "clips_per_second": round(s["rows_in"] / s["task_seconds"], 1) if s["task_seconds"] > 0 else None,
            }
        )
    # what a stage's plan found worth saying (a split left empty, ...): shown, never only logged
    warnings = []
    for d in layout.stage_dirs(run_dir):
        if layout.stage_file(d).exists() and layout.warnings_path(d).exists():
            warnings += [{"stage": layout.stage_key(d), "message": w} for w in read_json(layout.warnings_path(d))]
    failures = Counter(r["reason"] for rows in _table_batches(run_dir, "failures", ["reason"]) for r in rows)
    # one pass over the light columns, in table order, keeping counts only: memory is flat in the clips
    n, seconds, joint_sum = 0, 0, 0
    frames_of: Counter[int] = Counter()
    joints_of: Counter[int] = Counter()
    hist = np.zeros(len(JOINT_BINS) - 1, dtype=np.int64)
    topologies, assets = _Distinct(), _Distinct()
    cats: dict[str, dict[str, int]] = {c: {"metadata": 0, "inferred": 0} for c in CATEGORIES}
    # a rig (asset and skeleton) per category and label source, so the labels can be counted per rig, as the
    # paper's figure counts characters
    cat_rigs: dict[tuple[str, str], _Distinct] = defaultdict(_Distinct)
    all_rigs = _Distinct()
    splits: dict[str, dict[str, Any]] = defaultdict(lambda: {"clips": 0, "frames": 0, "topologies": _Distinct()})
    by_cat: dict[str, Counter] = defaultdict(Counter)
    formats: Counter = Counter()
    for rows in _table_batches(clips_dir, "clips", LIGHT_COLUMNS):
        n += len(rows)
        joints = np.array([r["num_joints"] for r in rows], dtype=np.int64)
        hist += np.histogram(joints, bins=JOINT_BINS)[0]
        joint_sum += int(joints.sum())
        joints_of.update(joints.tolist())
        topologies.add([r["topology_hash"] for r in rows])
        assets.add([r["asset_id"] for r in rows])
        batch_topos: dict[str, list] = defaultdict(list)
        batch_rigs: dict[tuple[str, str], list] = defaultdict(list)
        for r in rows:
            frames_of[r["num_frames"]] += 1
            seconds += r["num_frames"] / r["fps"]
            c = r["category"] or "unlabelled"
            kind = "inferred" if r["category_inferred"] else "metadata"
            cats.setdefault(c, {"metadata": 0, "inferred": 0})[kind] += 1
            batch_rigs[c, kind].append(f"{r['asset_id']}\t{r['topology_hash']}")
            sp = r["split"] or "unsplit"
            splits[sp]["clips"] += 1
            splits[sp]["frames"] += r["num_frames"]
            batch_topos[sp].append(r["topology_hash"])
            by_cat[sp][r["category"] or "unlabelled"] += 1
            formats[r["source_format"]] += 1
        for sp, topos in batch_topos.items():
            splits[sp]["topologies"].add(topos)
        for key, rigs in batch_rigs.items():
            cat_rigs[key].add(rigs)
            all_rigs.add(rigs)
    return {
        "clips": n,
        "frames": sum(t * k for t, k in frames_of.items()),
        "seconds_of_motion": round(float(seconds), 2),
        "unique_topologies": len(topologies),
        "assets": len(assets),
        "joints": {
            "min": min(joints_of, default=0),
            "max": max(joints_of, default=0),
            "mean": round(joint_sum / n, 2) if n else 0.0,
            "histogram": {
                f"{a}-{b - 1}" if b < 100000 else f">={a}": int(h)
                for a, b, h in zip(JOINT_BINS[:-1], JOINT_BINS[1:], hist, strict=True)
            },
        },
        "frames_per_clip": {
            "min": min(frames_of, default=0),
            "max": max(frames_of, default=0),
            "median": _median(frames_of, n),
        },
        "categories": cats,
        "categories_by_rig": _rigs_by_category(cats, cat_rigs, all_rigs),
        "splits": {
            k: {"clips": v["clips"], "frames": v["frames"], "topologies": len(v["topologies"])}
            for k, v in sorted(splits.items())
        },
        "split_by_category": {k: dict(sorted(v.items())) for k, v in sorted(by_cat.items())},
        "formats": dict(sorted(formats.items())),
        "stages": stages,
        # loading (or, with no cache yet, compiling) the compiled kernels in the workers, kept out of every stage
        "warm_up_seconds": round(sum(s["warm_up_seconds"] for s in stages), 3),
        "warnings": warnings,
        "ingest_failures": dict(sorted(failures.items())),
        "stages_left_out": _left_out(run_dir),
        **render_summary(run_dir, clips_dir),
    }


def _left_out(run_dir: Path) -> dict[str, str]:
    """The config's stages the run left out (``pipeline.json``: an optional module they need is missing)."""
    f = layout.pipeline_file(run_dir)
    try:
        return dict(read_json(f).get("left_out") or {}) if f.is_file() else {}
    except (OSError, ValueError, AttributeError):
        return {}


def _rigs_by_category(cats, cat_rigs, all_rigs) -> dict[str, Any]:
    """``category -> {rigs, clips, rigs_metadata, rigs_inferred}``, and ``rigs`` and ``rigs_with_several_labels``
    (rigs counted under more than one category or label source: zero when the stage labels per rig)."""
    out: dict[str, Any] = {}
    listed = 0
    for c, v in cats.items():
        meta, inf = len(cat_rigs.get((c, "metadata"), ())), len(cat_rigs.get((c, "inferred"), ()))
        listed += meta + inf
        out[c] = {
            "rigs": meta + inf,
            "clips": v["metadata"] + v["inferred"],
            "rigs_metadata": meta,
            "rigs_inferred": inf,
        }
    total = len(all_rigs)
    return {"per_category": out, "rigs": total, "rigs_with_several_labels": listed - total}


def _median(counts: Counter, n: int) -> float:
    """The median of ``n`` values given as ``value -> how many`` (numpy's: the mean of the middle two)."""
    if not n:
        return 0.0
    middle, seen, below = [], 0, None
    for v in sorted(counts):
        seen += counts[v]
        if below is None and seen > (n - 1) // 2:
            below = v
        if seen > n // 2:
            middle = [below, v]
            break
    return float(middle[0]) if n % 2 else float(np.mean(np.array(middle, dtype=np.int64)))


def preload_plotting():
    """``matplotlib.pyplot`` with the Agg backend (about 1 CPU s to import: :meth:`Stats.preload` does it early)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plots(data: dict[str, Any], out: Path) -> list[str]:
    plt = preload_plotting()

    made = []
    by_rig = data["categories_by_rig"]["per_category"]
    cats = [c for c, v in by_rig.items() if c in CATEGORIES or v["rigs"]]
    meta = [by_rig[c]["rigs_metadata"] for c in cats]
    inf = [by_rig[c]["rigs_inferred"] for c in cats]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(cats, meta, label="from metadata", color="#3b6ea5")
    ax.bar(cats, inf, bottom=meta, label="inferred from skeleton", color="#e49b3a")
    ax.set_ylabel("rigs (one label per rig)")
    ax.set_title("Label distribution")
    ax.legend(frameon=False)
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(out / "categories.png", dpi=110)
    plt.close(fig)
    made.append("categories.png")

    h = data["joints"]["histogram"]
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.bar(list(h), list(h.values()), color="#5a9e6f")
    ax.set_xlabel("joints per clip")
    ax.set_ylabel("clips")
    ax.set_title("Joint-count histogram")
    fig.tight_layout()
    fig.savefig(out / "joints.png", dpi=110)
    plt.close(fig)
    made.append("joints.png")

    stages = data["stages"]
    if stages:
        fig, ax = plt.subplots(figsize=(7, 0.5 + 0.45 * len(stages)))
        names = [s["stage"] for s in stages][::-1]
        left = np.zeros(len(names))
        reasons = sorted({r for s in stages for r in s["dropped"]})
        for r in reasons:
            vals = np.array([s["dropped"].get(r, 0) for s in stages][::-1], dtype=float)
            ax.barh(names, vals, left=left, label=r)
            left += vals
        ax.set_xlabel("clips dropped")
        ax.set_title("Drops per stage and reason")
        if reasons:
            ax.legend(frameon=False, fontsize=7, loc="lower right")
        fig.tight_layout()
        fig.savefig(out / "drops.png", dpi=110)
        plt.close(fig)
        made.append("drops.png")
    return made


def to_markdown(data: dict[str, Any], plots: list[str] = ()) -> str:
    """The report as Markdown."""
    L = ["# Curated dataset report", ""]
    L += [
        f"- clips: **{data['clips']}** from {data['assets']} assets; frames: **{data['frames']}** "
        f"({data['seconds_of_motion']} s of motion)",
        f"- unique skeletal topologies: **{data['unique_topologies']}**",
        f"- joints per clip: {data['joints']['min']} to {data['joints']['max']} (mean {data['joints']['mean']})",
        f"- frames per clip: {data['frames_per_clip']['min']} to {data['frames_per_clip']['max']} "
        f"(median {data['frames_per_clip']['median']})",
        "",
    ]
    L += [
        "## Stages",
        "",
        "| stage | in | out | dropped (reason: clips) | changed (reason: clips) | clips/s |",
        "|---|---:|---:|---|---|---:|",
    ]
    for s in data["stages"]:
        d = ", ".join(f"{k}: {v}" for k, v in sorted(s["dropped"].items())) or "-"
        c = ", ".join(f"{k}: {v}" for k, v in sorted(s["changed"].items())) or "-"
        L.append(f"| {s['stage']} | {s['in']} | {s['out']} | {d} | {c} | {s['clips_per_second'] or '-'} |")
    for stage, why in data.get("stages_left_out", {}).items():
        L += ["", f"**Stage {stage} was left out** of this run: it {why}."]
    if data.get("warm_up_seconds"):
        L += [
            "",
            f"Loading the compiled kernels in the workers (numba; compiling them where no cache held them yet) "
            f"took {data['warm_up_seconds']} s before their first tasks, counted in no stage's clips/s.",
        ]
    if data.get("warnings"):
        L += ["", "## Warnings", ""] + [f"- {w['stage']}: {w['message']}" for w in data["warnings"]]
    if data["ingest_failures"]:
        L += [
            "",
            "Files that failed at ingest (reason: files): "
            + ", ".join(f"{k}: {v}" for k, v in data["ingest_failures"].items()),
        ]
    L += ["", "## Splits", "", "| split | clips | frames | topologies |", "|---|---:|---:|---:|"]
    for k, v in data["splits"].items():
        L.append(f"| {k} | {v['clips']} | {v['frames']} | {v['topologies']} |")
    by_rig = data["categories_by_rig"]
    L += ["", "## Categories", "", f"One label per rig (an asset and its skeleton): {by_rig['rigs']} rigs."]
    if by_rig["rigs_with_several_labels"]:
        L.append(f"Rigs whose clips carry more than one label: {by_rig['rigs_with_several_labels']}.")
    L += ["", "| category | rigs | clips | clips from metadata | clips inferred |", "|---|---:|---:|---:|---:|"]
    for k, v in data["categories"].items():
        r = by_rig["per_category"][k]
        L.append(f"| {k} | {r['rigs']} | {r['clips']} | {v['metadata']} | {v['inferred']} |")
    L += ["", "## Joint-count histogram", "", "| joints | clips |", "|---|---:|"]
    L += [f"| {k} | {v} |" for k, v in data["joints"]["histogram"].items()]
    L += ["", "Source formats: " + (", ".join(f"{k}: {v}" for k, v in data["formats"].items()) or "-")]
    L += render_markdown(data)
    if plots:
        L += ["", "## Plots", ""] + [f"![{p[:-4]}]({p})" for p in plots]
    return "\n".join(L) + "\n"


def write_report(run_dir: str | os.PathLike, clips_dir: str | os.PathLike | None = None, plots: bool = True) -> Path:
    """Write ``run_dir/report/`` (``report.json``, ``report.md``, PNGs); returns the Markdown file."""
    run_dir = Path(run_dir)
    out = layout.report_dir(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = collect(run_dir, clips_dir)
    made: list[str] = []
    if plots:
        try:
            made = _plots(data, out)
        except ImportError as e:  # matplotlib is optional: the report is still written, without its plots
            log.warning(
                "report without plots: %s is not installed (pip install 'mobjaverse[pipeline]')",
                getattr(e, "name", None) or e,
            )
    try:
        data["category_sheets"] = category_sheets(run_dir, data, out)
    except ImportError as e:  # Pillow is optional (the render extra): the report is still written
        log.warning("report without contact sheets: %s is not installed (pip install 'mobjaverse[render]')", e.name)
        data["category_sheets"] = {}
    write_json_atomic(out / layout.REPORT_JSON, data)
    md = out / layout.REPORT_MD
    tmp = out / ".report.md.tmp"
    tmp.write_text(to_markdown(data, made))
    os.replace(tmp, md)
    return md


# -- renders: VLM verdict counts and one contact sheet per category --------------------------------------
SHEET_CLIPS = 6


def render_summary(run_dir: Path, clips_dir: Path) -> dict[str, Any]:
    """``vlm``: verdict counts per judge and label (the verdict table), and per label among the curated clips;
    ``previews``: category -> the preview folders of its curated clips (from ``meta["preview"]``)."""
    import json

    from .vlm.store import read_verdicts

    by_judge: dict[str, Counter] = defaultdict(Counter)
    for v in read_verdicts(layout.verdicts_dir(run_dir)):
        by_judge[f"{v.judge} ({v.model})"][v.label] += 1
    curated: Counter = Counter()
    review = 0
    previews: dict[str, list[str]] = defaultdict(list)
    for r in (r for rows in _table_batches(clips_dir, "clips", ["category", "meta_json"]) for r in rows):
        meta = json.loads(r["meta_json"]) if r.get("meta_json") else {}
        if "vlm" in meta:
            curated[meta["vlm"].get("label", "?")] += 1
        review += bool(meta.get("needs_review"))
        if meta.get("preview"):
            previews[r["category"] or "unlabelled"].append(meta["preview"])
    return {
        "vlm": {
            "verdicts": {k: dict(sorted(v.items())) for k, v in sorted(by_judge.items())},
            "curated_clips": dict(sorted(curated.items())),
            "needs_review": review,
        },
        "previews": {k: sorted(v) for k, v in sorted(previews.items())},
        # what each preview folder really holds, so the report links files that exist (a GIF or an MP4, as
        # the render stage's `video` option chose, or the contact sheet alone)
        "preview_files": {
            rel: _preview_file(run_dir / rel) for folders in previews.values() for rel in sorted(folders)
        },
    }


#: the file a report links for a clip's previews, in order of preference
PREVIEW_FILES = ("preview.mp4", "preview.gif", "contact_sheet.png")


def _preview_file(folder: Path) -> str | None:
    return next((name for name in PREVIEW_FILES if (folder / name).is_file()), None)


def category_sheets(run_dir: Path, data: dict[str, Any], out: Path, per_category: int = SHEET_CLIPS) -> dict[str, str]:
    """``report/sheets/<category>.png``: the first view's strip of up to ``per_category`` clips per category."""
    from PIL import Image, ImageDraw

    made = {}
    (out / layout.SHEETS_DIR).mkdir(parents=True, exist_ok=True)
    for cat, folders in data.get("previews", {}).items():
        strips = []
        for rel in folders[:per_category]:
            f = run_dir / rel / "contact_sheet.png"
            info = run_dir / rel / "render.json"
            if not f.is_file() or not info.is_file():
                continue
            with Image.open(f) as im:
                sheet = im.convert("RGB")
            views = max(1, len(read_json(info)["cameras"]))
            row = sheet.crop((0, 0, sheet.width, sheet.height // views))  # the first view, every frame
            row = row.resize((960, max(1, round(row.height * 960 / row.width))))
            d = ImageDraw.Draw(row)
            d.text((6, 4), Path(rel).name.replace("__", "/"), fill=(40, 40, 40))
            strips.append(row)
        if not strips:
            continue
        canvas = Image.new("RGB", (960, sum(s.height for s in strips)), (255, 255, 255))
        y = 0
        for st in strips:
            canvas.paste(st, (0, y))
            y += st.height
        name = f"sheets/{cat}.png"
        tmp = out / f"sheets/.{cat}.png.tmp"
        canvas.save(tmp, format="PNG")
        os.replace(tmp, out / name)
        made[cat] = name
    return made


def render_markdown(data: dict[str, Any]) -> list[str]:
    L = []
    vlm = data.get("vlm") or {}
    if vlm.get("verdicts"):
        L += ["", "## VLM verdicts", "", "| judge | label | clips |", "|---|---|---:|"]
        for judge, counts in vlm["verdicts"].items():
            L += [f"| {judge} | {label} | {n} |" for label, n in counts.items()]
        L += [
            "",
            "Curated clips by verdict: "
            + (", ".join(f"{k}: {v}" for k, v in vlm["curated_clips"].items()) or "-")
            + f"; sent to review: {vlm['needs_review']}",
        ]
    if data.get("previews"):
        L += ["", "## Contact sheets per category", ""]
        files = data.get("preview_files") or {}
        sheets = data.get("category_sheets") or {}
        for cat, folders in data["previews"].items():
            links = [
                f"[{Path(p).name}](../{p}/{files[p]})" if files.get(p) else Path(p).name for p in folders[:SHEET_CLIPS]
            ]
            L.append(f"- **{cat}** ({len(folders)} clips): " + ", ".join(links))
            if cat in sheets:
                L.append(f"  ![{cat}]({sheets[cat]})")
    return L

"""How right the categories are, as users see them: one label per rig, measured on rigs from outside the rule.

The labelled set has three parts:

- ``labelled``: the hand-labelled table ``pipelines/data/category_labels.csv`` (source, expected category,
  why): every rig of the shared assets (``shared:<path under the assets folder>``) and the one-clip creatures
  of :mod:`mobjaverse.synthetic.creatures` (``generated:<name>``);
- ``tuning``: generated rigs of many clips (:data:`mobjaverse.synthetic.creatures.RIG_FAMILIES`, seeds
  :data:`TUNING_SEEDS`): humanoid robots with helper bones, mocap-like skeletons in cm, crouching, tailed and
  multi-armed humanoids, long-necked quadrupeds, six-legged robots, upright birds, in motions from walking to
  lying down. The rule was tuned on these;
- ``held_out``: rigs of the same families drawn from :data:`HELD_OUT_SEED` (:func:`held_out_rigs`), which
  tuning never read: the measure of how the rule does on rigs it was not written on.

Each clip goes through the default pipeline's per-clip stages before ``categories`` (validation, pruning,
collapse, static-frame merging, standardisation), exactly as in a curation run; then the ``categories``
stage decides each rig from all its clips and its rest pose and labels every clip (its plan and its
``apply``, as in a run). Reported per part: per-rig accuracy (one label per rig), label consistency (the
share of rigs whose clips all carry one label), the confusion matrix (one count per rig), and how often a
clip's own label (what the clip alone would have said) agrees with its rig's.

``python -m mobjaverse_pipelines.category_eval [--ingest DIR]`` prints it; ``--write-corpus DIR`` writes the
generated rigs as an ingest folder, for a curation run (``python -m mobjaverse_pipelines run``).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mobjaverse import records
from mobjaverse.data import Clip
from mobjaverse.synthetic.creatures import CREATURES, RIG_FAMILIES, make_creature, make_rig
from mobjaverse_schemas import CATEGORIES

from . import DEFAULT_CONFIG
from .base import DatasetStage
from .runner import Pipeline
from .stages.categories import Categories, _clip_row, rig_groups

LABELS = Path(__file__).parent / "data" / "category_labels.csv"
#: seeds of the generated rigs the rule was tuned on (every family of RIG_FAMILIES)
TUNING_SEEDS = tuple(range(4))
#: the seed the held-out rigs' seeds are drawn from; tuning never read these rigs
HELD_OUT_SEED = 90210
HELD_OUT_PER_FAMILY = 4
PARTS = ("labelled", "tuning", "held_out")


@dataclass
class RigResult:
    """The verdict on one labelled rig."""

    source: str
    expected: str
    why: str
    part: str
    label: str = ""  # the rig's decision
    clip_labels: list[str] = field(default_factory=list)  # the label every clip came out with
    own_labels: list[str] = field(default_factory=list)  # what each clip alone would have said
    dropped: list[str] = field(default_factory=list)  # reason codes of clips an earlier stage dropped
    decision: dict = field(default_factory=dict)  # the rig's row of the plan (rule, votes, deciding clip)
    features: dict[str, float] = field(default_factory=dict)  # of the rest pose

    @property
    def reached(self) -> bool:
        """Whether any clip of the rig survived the stages before ``categories``."""
        return bool(self.clip_labels) and len(self.dropped) < len(self.clip_labels)

    @property
    def right(self) -> bool:
        return self.label == self.expected

    @property
    def consistent(self) -> bool:
        return len(set(self.clip_labels)) == 1


def read_labels(path: str | Path = LABELS) -> list[tuple[str, str, str]]:
    """``(source, expected, why)`` rows of a labels table, checked against the eight categories."""
    with open(path, newline="") as f:
        rows = [(r["source"], r["expected"], r["why"]) for r in csv.DictReader(f)]
    bad = [s for s, e, _ in rows if e not in CATEGORIES]
    if bad:
        raise ValueError(f"{path}: labels outside the eight categories for {bad}")
    return rows


#: stages before ``categories`` that the evaluation leaves out: the VLM judge renders each clip and may ask a
#: service (the heuristic is what is measured here, as in a run whose judge names no category)
SKIPPED = ("vlm_filter",)


def prefix_stages(config: str | Path = DEFAULT_CONFIG) -> tuple[list, Categories]:
    """The configured per-clip stages that run before ``categories``, and the configured category stage."""
    stages, cat = [], None
    for sc in Pipeline.from_yaml(config).stages:
        if sc.key == "categories":
            cat = sc.build()
            break
        if sc.key in SKIPPED:
            continue
        stage = sc.build()
        if stage.streams and not isinstance(stage, DatasetStage):
            stages.append(stage)
    return stages, cat or Categories()


def curate_clip(clip: Clip, stages: Iterable) -> tuple[Clip, str | None]:
    """``clip`` after ``stages`` (as a curation task runs them: row in, row out), and the first drop reason.

    A stage that drops the clip (a static rest pose, say) is stepped over, so that every labelled rig is
    judged; the reason is returned so the report can tell those rigs apart.
    """
    row, dropped = records.clip_to_row(clip), None
    for stage in stages:
        out = stage.process_row(row)
        decisions = stage.take_decisions()
        if out is None:
            dropped = dropped or (decisions[-1]["reason"] if decisions else stage.name)
        else:
            row = out
    return records.row_to_clip(records.decode(row)), dropped


def held_out_rigs() -> list[tuple[str, int]]:
    """``(family, seed)`` of the held-out rigs: :data:`HELD_OUT_PER_FAMILY` seeds per family, drawn from
    :data:`HELD_OUT_SEED`, far from the tuning seeds."""
    rng = np.random.default_rng(HELD_OUT_SEED)
    return [(fam, int(s)) for fam in RIG_FAMILIES for s in rng.integers(10_000, 99_999, size=HELD_OUT_PER_FAMILY)]


def generated_rigs(part: str) -> list[tuple[str, str, str, list[Clip]]]:
    """``(source, expected, why, clips)`` of the generated rigs of ``part`` (``tuning`` or ``held_out``)."""
    pairs = [(f, s) for f in RIG_FAMILIES for s in TUNING_SEEDS] if part == "tuning" else held_out_rigs()
    return [(f"rig:{f}:{s}", RIG_FAMILIES[f][1], RIG_FAMILIES[f][2], make_rig(f, s)) for f, s in pairs]


def _shared_rigs(ingest_dir: str | Path, labels: dict[str, tuple[str, str]]) -> Iterator[tuple[str, str, str, list]]:
    """The labelled rigs of an ingest of the shared assets, one per rig (an asset and its skeleton)."""
    from mobjaverse.shards import ShardReader

    reader = ShardReader(ingest_dir)
    if len(reader) == 0:
        return
    names, codes = rig_groups(reader.read_column("asset_id"), reader.read_column("topology_hash"))
    paths = reader.read_column("source_path").to_pylist()
    per_file = Counter(paths[int(np.flatnonzero(codes == k)[0])] for k in range(len(names)))
    for k in range(len(names)):
        clips = [reader.clip(int(i)) for i in np.flatnonzero(codes == k)]
        path = clips[0].provenance.source_path
        rel = path.replace("\\", "/")
        key = "shared:" + (rel.split("assets/", 1)[1] if "assets/" in rel else rel)
        if key in labels:
            yield key + ("" if per_file[path] == 1 else f" [{names[k]}]"), *labels[key], clips


def judge_rig(cat: Categories, stages: list, source: str, expected: str, why: str, part: str, clips) -> RigResult:
    """One rig through the per-clip stages and the category stage's plan and ``apply``, as in a run."""
    res = RigResult(source, expected, why, part)
    curated, drops = [], []
    for clip in clips:
        clip = clip.replace(meta={k: v for k, v in clip.meta.items() if k != "category"})
        out, dropped = curate_clip(clip, stages)
        curated.append(out)
        drops.append(dropped)
    res.dropped = [d for d in drops if d is not None]
    # the clips a run would label; a rig whose clips curation drops all is judged on them all, and listed
    kept = [c for c, d in zip(curated, drops, strict=True) if d is None] or curated
    evs = [cat.evidence(c) for c in kept]
    rest = cat.rest_evidence(kept[0])
    res.decision = cat.decide(source, evs, rest)
    plan = {"rigs": [res.decision], "clips": {}}
    for e in evs:
        plan["clips"][e["clip_id"]] = _clip_row(0, e, res.decision)
    cat.prepare(plan)
    try:
        for c, e in zip(kept, evs, strict=True):
            out = cat.apply(c)
            out = out[0] if isinstance(out, tuple) else out
            res.clip_labels.append(out.meta["category"])
            res.own_labels.append(e.get("label") or "")
    finally:
        cat.prepare({"rigs": None, "clips": {}})
    res.label = res.decision["label"]
    res.features = rest["features"]
    return res


def evaluate(
    ingest_dir: str | Path | None = None,
    labels: str | Path = LABELS,
    config: str | Path = DEFAULT_CONFIG,
    parts: Iterable[str] = ("labelled", "tuning"),
) -> list[RigResult]:
    """Judge every rig of ``parts`` (shared rigs only where ``ingest_dir``, an ingest of the assets, is given)."""
    stages, cat = prefix_stages(config)
    table = {s: (e, w) for s, e, w in read_labels(labels)}
    rigs: list[tuple[str, str, str, str, list]] = []
    parts = tuple(parts)
    if "labelled" in parts:
        for s, (e, w) in table.items():
            if s.startswith("generated:"):
                rigs.append((s, e, w, "labelled", [make_creature(s.split(":", 1)[1])]))
        if ingest_dir is not None:
            rigs += [(s, e, w, "labelled", c) for s, e, w, c in _shared_rigs(ingest_dir, table)]
    for part in ("tuning", "held_out"):
        if part in parts:
            rigs += [(s, e, w, part, c) for s, e, w, c in generated_rigs(part)]
    return [judge_rig(cat, stages, s, e, w, p, c) for s, e, w, p, c in rigs]


def confusion(results: list[RigResult]) -> dict[str, Counter]:
    """expected -> Counter of predicted labels, one count per rig."""
    m: dict[str, Counter] = {c: Counter() for c in CATEGORIES}
    for r in results:
        m[r.expected][r.label] += 1
    return m


def accuracy(results: list[RigResult]) -> tuple[int, int]:
    """Rigs right, and rigs judged."""
    return sum(r.right for r in results), len(results)


def consistency(results: list[RigResult]) -> tuple[int, int]:
    """Rigs whose clips all carry one label, and rigs judged."""
    return sum(r.consistent for r in results), len(results)


def summary(results: list[RigResult]) -> dict[str, float]:
    """Per-rig accuracy, consistency and clip agreement of some rigs, as numbers."""
    right, n = accuracy(results)
    same, _ = consistency(results)
    clips = sum(len(r.clip_labels) for r in results)
    agree = sum(o == r.label for r in results for o in r.own_labels)
    return {
        "rigs": n,
        "clips": clips,
        "rigs_right": right,
        "accuracy": right / max(n, 1),
        "consistent_rigs": same,
        "consistency": same / max(n, 1),
        "clips_own_label_agrees": agree / max(clips, 1),
    }


def format_report(results: list[RigResult]) -> str:
    """Markdown: per part, per-rig accuracy and consistency, the confusion matrix and the misses."""
    lines = [
        "| part | rigs | clips | rigs right (one label per rig) | label consistency | clips whose own label "
        "agrees with the rig's |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    parts = [p for p in PARTS if any(r.part == p for r in results)]
    for p in parts:
        s = summary([r for r in results if r.part == p])
        lines.append(
            f"| {p} | {s['rigs']} | {s['clips']} | {s['rigs_right']}/{s['rigs']} ({100 * s['accuracy']:.1f}%) | "
            f"{s['consistent_rigs']}/{s['rigs']} ({100 * s['consistency']:.1f}%) | "
            f"{100 * s['clips_own_label_agrees']:.1f}% |"
        )
    for p in parts:
        rs = [r for r in results if r.part == p]
        lines += ["", f"{p} (rows expected, columns predicted, one count per rig):", ""]
        lines.append("| expected \\ predicted | " + " | ".join(CATEGORIES) + " |")
        lines.append("|---" * (len(CATEGORIES) + 1) + "|")
        for exp, row in confusion(rs).items():
            if sum(row.values()):
                lines.append(f"| {exp} | " + " | ".join(str(row[c]) if row[c] else "." for c in CATEGORIES) + " |")
        misses = [r for r in rs if not r.right]
        if misses:
            lines += ["", "Wrong:"]
            for r in misses:
                d = r.decision
                lines.append(
                    f"- {r.source}: expected {r.expected}, got {r.label} ({d.get('rule')}; votes {d.get('votes')}; "
                    f"decided by {d.get('decided_by')})"
                )
        dropped = [r for r in rs if r.dropped and len(r.dropped) == len(r.clip_labels)]
        if dropped:
            listed = ", ".join(f"{r.source} ({r.dropped[0]})" for r in dropped)
            lines += ["", f"Judged on clips that curation drops: {listed}"]
    return "\n".join(lines)


def write_corpus(
    folder: str | Path, parts: Iterable[str] = ("tuning",), per_family: int | None = None, extra: Iterable = ()
) -> dict[str, str]:
    """Write the generated rigs of ``parts`` (and the one-clip creatures) as an ingest folder (clips only).

    Args:
        folder: the ingest folder to write (``clips/``).
        parts: ``tuning`` and/or ``held_out``.
        per_family: at most this many rigs of each family per part (None: all).
        extra: further ``(clips, expected)`` rigs to write.

    Returns ``asset_id -> expected category``."""
    from mobjaverse.shards import ShardWriter

    expected: dict[str, str] = {}
    rigs = []
    for part in parts:
        taken: Counter[str] = Counter()
        for source, label, _, clips in generated_rigs(part):
            family = source.split(":")[1]
            if per_family is None or taken[family] < per_family:
                taken[family] += 1
                rigs.append((clips, label))
    writer = ShardWriter(Path(folder), "clips", prefix="part")
    try:
        for name, (_, label, _) in CREATURES.items():
            clip = make_creature(name)
            writer.write(records.clip_to_row(clip.replace(meta={})))
            expected[clip.asset_id] = label
        for clips, label in [*rigs, *extra]:
            for clip in clips:
                writer.write(records.clip_to_row(clip.replace(meta={})))
            expected[clips[0].asset_id] = label
    finally:
        writer.close()
    return expected


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mobjaverse_pipelines.category_eval", description=__doc__)
    ap.add_argument("--ingest", default=None, help="an ingest folder of the shared assets (else generated rigs only)")
    ap.add_argument("--labels", default=str(LABELS))
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    ap.add_argument("--parts", default="labelled,tuning,held_out", help="comma-separated: " + ", ".join(PARTS))
    ap.add_argument("--features", action="store_true", help="also print every rig's decision and rest features")
    ap.add_argument("--write-corpus", default=None, metavar="DIR", help="write the generated rigs as an ingest folder")
    a = ap.parse_args(argv)
    parts = [p for p in a.parts.split(",") if p]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"unknown part(s) {unknown}; known: {list(PARTS)}")
    if a.write_corpus:
        n = len(write_corpus(a.write_corpus, [p for p in parts if p != "labelled"]))
        sys.stdout.write(f"wrote {n} generated rigs to {a.write_corpus}\n")
        return 0
    results = evaluate(a.ingest, a.labels, a.config, parts)
    sys.stdout.write(format_report(results) + "\n")
    if a.features:
        for r in results:
            f = {k: round(v, 3) for k, v in r.features.items()}
            sys.stdout.write(f"{r.source:<55} {r.expected:<10} {r.label:<10} {r.decision} rest {f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

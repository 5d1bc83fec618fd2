"""How right the inferred categories are: a hand-labelled set of rigs and the confusion matrix on it.

The labelled set (``pipelines/data/category_labels.csv``: source, expected category, why) holds every rig of
the shared assets (``shared:<path under the assets folder>``) and the generated creatures of
:mod:`mobjaverse.creatures` (``generated:<name>``). Each clip goes through the default pipeline's per-clip
stages before ``categories`` (validation, pruning, collapse, static-frame merging, standardisation), exactly
as in a curation run, then through the category heuristic. A rig counts as right when most of its clips
get its label. ``python -m mobjaverse_pipelines.category_eval [--ingest DIR]`` prints the matrix.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mobjaverse import records
from mobjaverse.creatures import make_creature
from mobjaverse.data import Clip
from mobjaverse_schemas import CATEGORIES

from . import DEFAULT_CONFIG
from .base import DatasetStage
from .runner import Pipeline
from .stages.categories import Categories

LABELS = Path(__file__).parent / "data" / "category_labels.csv"


@dataclass
class RigResult:
    """The verdicts on one labelled rig."""

    source: str
    expected: str
    why: str
    predicted: list[str] = field(default_factory=list)  # one per clip that reached the category stage
    dropped: list[str] = field(default_factory=list)  # reason codes of clips an earlier stage dropped
    predicted_dropped: list[str] = field(default_factory=list)  # labels of those clips, had they gone on
    features: dict[str, float] = field(default_factory=dict)  # of the first clip

    @property
    def label(self) -> str:
        """The majority label over the rig's clips that reached the stage (else over all of them)."""
        return Counter(self.predicted or self.predicted_dropped).most_common(1)[0][0]

    @property
    def reached(self) -> bool:
        """Whether any clip of the rig survived the stages before ``categories``."""
        return bool(self.predicted)

    @property
    def right(self) -> bool:
        return self.label == self.expected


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


def prefix_stages(config: str | Path = DEFAULT_CONFIG) -> list:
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


def _shared_clips(ingest_dir: str | Path) -> Iterator[tuple[str, Clip]]:
    from mobjaverse.shards import ShardReader

    reader = ShardReader(ingest_dir)
    for i in range(len(reader)):
        clip = reader.clip(i)
        path = clip.provenance.source_path.replace("\\", "/")
        key = path.split("assets/", 1)[1] if "assets/" in path else path
        yield f"shared:{key}", clip


def evaluate(
    ingest_dir: str | Path | None = None, labels: str | Path = LABELS, config: str | Path = DEFAULT_CONFIG
) -> list[RigResult]:
    """Run the heuristic on every labelled rig found (generated ones always; shared ones in ``ingest_dir``)."""
    results = {s: RigResult(s, e, w) for s, e, w in read_labels(labels)}
    stages, cat = prefix_stages(config)
    generated = [s for s in results if s.startswith("generated:")]
    clips: list[tuple[str, Clip]] = [(s, make_creature(s.split(":", 1)[1])) for s in generated]
    if ingest_dir is not None:
        clips += [(s, c) for s, c in _shared_clips(ingest_dir) if s in results]
    for source, clip in clips:
        res = results[source]
        clip = clip.replace(meta={k: v for k, v in clip.meta.items() if k != "category"})
        out, dropped = curate_clip(clip, stages)
        label, feats = cat.infer(out)
        if dropped is None:
            res.predicted.append(label)
            res.features = res.features or feats
        else:
            res.dropped.append(dropped)
            res.predicted_dropped.append(label)
            res.features = res.features or feats
    return [r for r in results.values() if r.predicted or r.dropped]


def confusion(results: list[RigResult]) -> dict[str, Counter]:
    """expected -> Counter of predicted labels, one count per rig."""
    m: dict[str, Counter] = {c: Counter() for c in CATEGORIES}
    for r in results:
        m[r.expected][r.label] += 1
    return m


def accuracy(results: list[RigResult]) -> tuple[int, int]:
    """Rigs right, and rigs judged."""
    return sum(r.right for r in results), len(results)


def format_report(results: list[RigResult]) -> str:
    """Markdown: accuracy, the confusion matrix (rows expected, columns predicted), and the misses."""
    right, n = accuracy(results)
    reached = [r for r in results if r.reached]
    r_right, r_n = accuracy(reached)
    humans = [r for r in results if r.expected == "biped"]
    lines = [
        f"distinct rigs right: {right}/{n} ({100 * right / max(1, n):.1f}%); of those that reach the category "
        f"stage in a curation run: {r_right}/{r_n} ({100 * r_right / max(1, r_n):.1f}%); bipeds labelled "
        f"biped: {sum(r.right for r in humans)}/{len(humans)}",
        "",
    ]
    lines.append("| expected \\ predicted | " + " | ".join(CATEGORIES) + " |")
    lines.append("|---" * (len(CATEGORIES) + 1) + "|")
    for exp, row in confusion(results).items():
        lines.append(f"| {exp} | " + " | ".join(str(row[c]) if row[c] else "." for c in CATEGORIES) + " |")
    misses = [r for r in results if not r.right]
    if misses:
        lines += ["", "Wrong:"]
        for r in misses:
            f = r.features
            lines.append(
                f"- {r.source}: expected {r.expected}, got {r.label} ({int(f.get('legs', 0))} legs, "
                f"arm ratio {f.get('arm_ratio', 0):.2f}, upright {f.get('upright', 0):.2f})"
            )
    dropped = [r for r in results if not r.reached]
    if dropped:
        listed = ", ".join(f"{r.source} ({r.dropped[0]})" for r in dropped)
        lines += ["", f"Judged on a clip that curation drops: {listed}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mobjaverse_pipelines.category_eval", description=__doc__)
    ap.add_argument("--ingest", default=None, help="an ingest folder of the shared assets (else generated rigs only)")
    ap.add_argument("--labels", default=str(LABELS))
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    ap.add_argument("--features", action="store_true", help="also print every rig's features")
    a = ap.parse_args(argv)
    results = evaluate(a.ingest, a.labels, a.config)
    sys.stdout.write(format_report(results) + "\n")
    if a.features:
        for r in results:
            f = {k: round(v, 3) for k, v in r.features.items()}
            sys.stdout.write(f"{r.source:<55} {r.expected:<10} {r.label!s:<10} {f}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

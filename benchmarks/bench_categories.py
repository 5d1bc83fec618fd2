"""Category inference benchmark: one label per rig, on the labelled, tuning and held-out rigs, against a baseline.

Data: the three parts of :mod:`mobjaverse_pipelines.category_eval` (the hand-labelled table: generated creatures and
every rig of the shared assets when ``--assets`` (default ``../shared/assets``) exists, ingested once under
``--out``; the generated rigs of many clips the rule was tuned on; the held-out ones it never read). Prints per
part the per-rig accuracy and label consistency, the confusion matrices, the accuracy against always answering
the most common label (the baseline any classifier must beat), and the time per clip of the category stage's
evidence against the standardise stage on the same clips, in the same run.

Run: ``python -m benchmarks.bench_categories [--assets DIR] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from pathlib import Path

from mobjaverse.synthetic.creatures import CREATURES, make_creature
from mobjaverse_pipelines.category_eval import accuracy, curate_clip, evaluate, format_report, prefix_stages

log = logging.getLogger("bench_categories")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_categories", description=__doc__)
    ap.add_argument("--assets", default="../shared/assets")
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--repeat", type=int, default=5, help="passes over the generated clips for the timing")
    a, _ = ap.parse_known_args(argv)
    ingest_dir = None
    if Path(a.assets).is_dir():
        from mobjaverse.ingest import ingest

        ingest_dir = Path(a.out) / "categories_ingest"
        ingest([a.assets], ingest_dir, workers=1, progress=False)
    else:
        log.warning("%s absent: generated creatures only", a.assets)
    results = evaluate(ingest_dir, parts=("labelled", "tuning", "held_out"))
    log.info("%s", format_report(results))
    for part in ("labelled", "tuning", "held_out"):
        rs = [r for r in results if r.part == part]
        right, n = accuracy(rs)
        majority = Counter(r.expected for r in rs).most_common(1)[0]
        log.info(
            "%s: per-rig accuracy over %d rigs: %.1f%%; majority-class baseline (always %r): %.1f%%; ratio %.2fx",
            part,
            n,
            100 * right / n,
            majority[0],
            100 * majority[1] / n,
            right / majority[1],
        )

    stages, cat = prefix_stages()
    std = next(s for s in stages if s.name == "standardise")
    clips = [curate_clip(make_creature(name), stages)[0] for name in CREATURES]
    t_cat = t_std = 0.0
    for _ in range(a.repeat):
        for c in clips:
            t0 = time.perf_counter()
            cat.evidence(c)
            t1 = time.perf_counter()
            std.process(c)
            t_std += time.perf_counter() - t1
            t_cat += t1 - t0
    k = a.repeat * len(clips)
    log.info(
        "per clip: categories %.2f ms, standardise %.2f ms (categories / standardise = %.2fx)",
        1e3 * t_cat / k,
        1e3 * t_std / k,
        t_cat / max(t_std, 1e-12),
    )
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    raise SystemExit(main())

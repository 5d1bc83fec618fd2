"""Review queue throughput: reviewers taking and deciding clips against the SQLite database, in-process.

Each of R threads (one connection each) loops ``next_clip`` then ``decide`` until the queue of N clips is
empty. Reported: clips per second and per-call p50/p95 in milliseconds, with ``synchronous=FULL`` (what the
app ships: a decision survives a power cut) against ``synchronous=NORMAL`` (survives a killed process only)
as the baseline measured in the same run. The HTTP path is measured by tests/pipelines/review/test_load.py.

    python -m benchmarks.bench_review [--clips 2000] [--reviewers 1 8]
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from mobjaverse_pipelines.review.db import ReviewDB

log = logging.getLogger("benchmarks")


def run(folder: Path, clips: int, reviewers: int, synchronous: str) -> dict[str, float]:
    db = ReviewDB(folder / f"{synchronous}-{reviewers}.sqlite", synchronous=synchronous)
    db.sync_clips([{"clip_id": f"asset{i:06d}/0000"} for i in range(clips)])
    times: list[list[float]] = [[] for _ in range(reviewers)]

    def work(k: int) -> None:
        me = f"reviewer{k}"
        while True:
            t0 = time.perf_counter()
            lease = db.next_clip(me)
            if lease is None:
                return
            db.decide(me, lease.num, "accept")
            times[k].append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    threads = [threading.Thread(target=work, args=(k,)) for k in range(reviewers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    assert db.progress()["pending"] == 0 and len(db.decisions()) == clips
    ms = 1e3 * np.concatenate([np.asarray(t) for t in times])
    p50, p95 = (float(x) for x in np.percentile(ms, [50, 95]))
    return {"clips_per_s": clips / wall, "p50_ms": p50, "p95_ms": p95}


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_review", description=__doc__)
    ap.add_argument("--clips", type=int, default=2000)
    ap.add_argument("--reviewers", type=int, nargs="+", default=[1, 8])
    args, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-review-") as d:
        log.info("%-10s %9s %12s %10s %10s %8s", "sync", "reviewers", "clips/s", "p50 ms", "p95 ms", "ratio")
        for r in args.reviewers:
            base = run(Path(d), args.clips, r, "NORMAL")
            full = run(Path(d), args.clips, r, "FULL")
            for name, res in (("NORMAL", base), ("FULL", full)):
                ratio = res["clips_per_s"] / base["clips_per_s"]
                log.info(
                    "%-10s %9d %12.0f %10.2f %10.2f %8.2f",
                    name,
                    r,
                    res["clips_per_s"],
                    res["p50_ms"],
                    res["p95_ms"],
                    ratio,
                )
                out[f"{name.lower()}_{r}_clips_per_s"] = res["clips_per_s"]
    return out


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main()

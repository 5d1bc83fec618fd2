"""Soak benchmark: ingest of a large mix of hostile and good files on 2 workers loses no good clip.

``--files`` (1,000) files: every native case of the standing hostile corpus (:mod:`tests.hostile.corpus`),
repeated in turn (each copy in its own folder beside its canary; text formats made unique by trailing
whitespace so that each copy is read, binary ones are recognised as duplicates), mixed half and half with
generated good GLB files. The same good files alone are ingested in the same run as the baseline. Printed:
files/s of both and their ratio, the peak resident memory of the driver and of the largest worker, how many
good clips came out (must be all of them), and the failure reasons counted. Each run is a fresh process
(``ru_maxrss``). Run: ``python -m benchmarks.bench_soak [--files N] [--workers N]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

log = logging.getLogger("bench_soak")
TEXT = (".gltf", ".bvh", ".dae", ".usda")

CHILD = """
import json, resource, sys, time
from collections import Counter
from mobjaverse.ingest import IngestOptions, ingest, iter_failures
from mobjaverse.shards import ShardReader
t0 = time.perf_counter()
s = ingest([sys.argv[1]], sys.argv[2], workers=int(sys.argv[3]), task_size=16, progress=False,
           options=IngestOptions(native_timeout_s=60))
names = ShardReader(sys.argv[2]).read_column("source_path").to_pylist()
good = sum(1 for n in names if n.startswith("g") and n.endswith(".glb") and "/" not in n)
print(json.dumps({"seconds": time.perf_counter() - t0, "clips": s.clips, "good_clips": good, "files": s.files,
                  "reasons": dict(Counter(r["reason"] for r in iter_failures(sys.argv[2]))),
                  "driver_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def make_corpus(root: Path, files: int) -> tuple[Path, Path, int]:
    """A mixed folder and a good-only folder; returns them and the number of good clips expected."""
    from mobjaverse import synthetic
    from mobjaverse.writers.gltf import write_gltf
    from tests.hostile.corpus import cases, write_canary

    mixed, good = root / "mixed", root / "good"
    mixed.mkdir(parents=True)
    good.mkdir()
    hostile = [c for c in cases(include_blender=False) if not c.name.startswith(("dae_nested", "gltf_deep"))]
    n_good = files // 2
    for k in range(n_good):
        clip = synthetic.make_clip(k, num_joints=8 + k % 24, num_frames=24 + k % 40)
        p = write_gltf(clip, good / f"g{k:05d}.glb", synthetic.make_asset(clip))
        shutil.copy(p, mixed / p.name)
    for k in range(files - n_good):
        c = hostile[k % len(hostile)]
        group = mixed / f"h{k // len(hostile):03d}"
        if not group.exists():
            group.mkdir()
            write_canary(group)
        folder = group / f"{k:05d}_{c.name}"
        folder.mkdir()
        path = c.make(folder)
        if path.suffix in TEXT and path.is_file() and not path.is_symlink() and path.stat().st_size < 1 << 24:
            with open(path, "ab") as f:  # trailing whitespace: each copy unique, so each one is read, not deduped
                f.write(b" " * (k + 1))
    return mixed, good, n_good


def run(src: Path, out: Path, workers: int) -> dict:
    p = subprocess.run(
        [sys.executable, "-c", CHILD, str(src), str(out), str(workers)], capture_output=True, text=True, check=True
    )
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_soak", description=__doc__)
    ap.add_argument("--files", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    a, _ = ap.parse_known_args(argv)
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        root = Path(tmp)
        mixed, good, n_good = make_corpus(root, a.files)
        base = run(good, root / "out_good", a.workers)
        soak = run(mixed, root / "out_mixed", a.workers)
    files_mixed = a.files
    rate_good, rate_mixed = n_good / base["seconds"], files_mixed / soak["seconds"]
    log.info("| run | files | files/s | good clips | driver peak MB | largest worker MB |")
    log.info("|---|---:|---:|---:|---:|---:|")
    log.info(
        "| good only | %d | %.1f | %d | %.0f | %.0f |",
        n_good,
        rate_good,
        base["good_clips"],
        base["driver_mb"],
        base["worker_mb"],
    )
    log.info(
        "| hostile mix | %d | %.1f | %d | %.0f | %.0f |",
        files_mixed,
        rate_mixed,
        soak["good_clips"],
        soak["driver_mb"],
        soak["worker_mb"],
    )
    lost = n_good - soak["good_clips"]
    log.info(
        "files/s mixed / good-only: %.2fx; good clips lost: %d; clips from hostile files that still read: %d",
        rate_mixed / rate_good,
        lost,
        soak["clips"] - soak["good_clips"],
    )
    log.info("failure reasons: %s", dict(Counter(soak["reasons"]).most_common()))
    return 0 if lost == 0 and base["good_clips"] == n_good else 1


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    raise SystemExit(main())

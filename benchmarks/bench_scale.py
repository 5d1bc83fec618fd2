"""Scale benchmark: peak memory of ingest and curation is flat in the number of files and clips.

1. **Ingest** of ``--files`` (1,000) generated GLB files on ``--workers`` (2) pool workers, against a tenth
   of them: files/s, and the peak resident memory of the driver and of the largest worker.
2. **Curation** of ``--clips`` (100,000) generated clips (every defect kind mixed in) with the default
   pipeline on the local pool, against a tenth of them: clips/s and the same peak memories (``--without``,
   by default ``vlm_filter,render,bind_textures``, leaves the rendering and texture stages out, which at
   100k clips would be hours of CPU).

Each run is a fresh process, so ``ru_maxrss`` is that run's own peak (``RUSAGE_CHILDREN`` gives the largest
worker). Ratios are large run / small run of the same kind, in the same invocation: about 1.0 means memory
does not grow with the data. Run: ``python -m benchmarks.bench_scale [--files N] [--clips N] [--workers N]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

log = logging.getLogger("bench_scale")

INGEST_CHILD = """
import json, resource, sys, time
from mobjaverse.ingest import ingest
t0 = time.perf_counter()
s = ingest([sys.argv[1]], sys.argv[2], workers=int(sys.argv[3]), task_size=16, progress=False)
print(json.dumps({"seconds": time.perf_counter() - t0, "clips": s.clips,
                  "driver_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""

CURATE_CHILD = """
import json, resource, sys, time
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline
p = Pipeline.from_yaml(DEFAULT_CONFIG)
p.stages[-1].params["plots"] = False
p.stages = [s for s in p.stages if s.key not in sys.argv[4].split(",")]
t0 = time.perf_counter()
with LocalExecutor(int(sys.argv[3])) as ex:
    s = p.run(sys.argv[1], sys.argv[2], ex, progress=False)
print(json.dumps({"seconds": time.perf_counter() - t0, "clips": s["validate_tree"]["rows_in"],
                  "driver_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def _child(code: str, *args: str) -> dict:
    r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-3000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def make_glbs(root: Path, n: int) -> Path:
    from mobjaverse import synthetic
    from mobjaverse.writers.gltf import write_gltf

    d = root / f"glb_{n}"
    if not (d / "_complete").exists():
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        for i in range(n):
            clip = synthetic.make_clip(i, num_joints=12, num_frames=30)
            write_gltf(clip, d / f"a{i:05d}.glb", synthetic.make_asset(clip))
        (d / "_complete").write_text("ok")
    return d


def make_clips(root: Path, n: int) -> Path:
    from mobjaverse.synthetic.defects import make_dataset

    d = root / f"clips_{n}"
    if not (d / "_complete").exists():
        shutil.rmtree(d, ignore_errors=True)
        make_dataset(d, n, 8, 16, seed=0, clips_per_shard=5000, row_group_rows=64)
        (d / "_complete").write_text("ok")
    return d


def _row(kind: str, n: int, r: dict) -> dict:
    return {
        "kind": kind,
        "n": n,
        "seconds": round(r["seconds"], 1),
        "per_s": round(n / r["seconds"], 1),
        "driver_mb": round(r["driver_mb"], 1),
        "worker_mb": round(r["worker_mb"], 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--files", type=int, default=1000, help="GLB files of the large ingest run (0 skips it)")
    ap.add_argument("--clips", type=int, default=100_000, help="clips of the large curation run (0 skips it)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument(
        "--without",
        default="vlm_filter,render,bind_textures",
        help="comma-separated stages left out of the curation run ('' for none): rendering every one of "
        "100k clips is hours of CPU, and says nothing about memory",
    )
    args, _ = ap.parse_known_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_scale-"))
    rows = []
    if args.files:
        for n in (max(1, args.files // 10), args.files):
            src = make_glbs(out, n)
            run = out / f"ingest_{n}"
            shutil.rmtree(run, ignore_errors=True)
            rows.append(_row("ingest (files)", n, _child(INGEST_CHILD, str(src), str(run), str(args.workers))))
            log.info("%s", rows[-1])  # as it comes: the large runs take long
            shutil.rmtree(run, ignore_errors=True)
    if args.clips:
        for n in (max(1, args.clips // 10), args.clips):
            src = make_clips(out, n)
            run = out / f"curate_{n}"
            shutil.rmtree(run, ignore_errors=True)
            rows.append(
                _row("curation (clips)", n, _child(CURATE_CHILD, str(src), str(run), str(args.workers), args.without))
            )
            log.info("%s", rows[-1])
            shutil.rmtree(run, ignore_errors=True)
    print(f"\n{args.workers} workers" + (f"; curation without {args.without}" if args.without else "") + "\n")
    print("| run | n | seconds | per s | driver peak MB | largest worker peak MB |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['kind']} | {r['n']} | {r['seconds']} | {r['per_s']} | {r['driver_mb']} | {r['worker_mb']} |")
    for kind in ("ingest (files)", "curation (clips)"):
        pair = [r for r in rows if r["kind"] == kind]
        if len(pair) == 2:
            print(
                f"{kind}: 10x the data -> driver peak x{pair[1]['driver_mb'] / pair[0]['driver_mb']:.2f}, "
                f"worker peak x{pair[1]['worker_mb'] / pair[0]['worker_mb']:.2f}"
            )
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    raise SystemExit(main())

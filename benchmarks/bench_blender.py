"""Blender path benchmark: assets per second per core through Blender against the native glTF reader.

The same glTF/GLB files from ``../shared/assets`` (``gltf/*`` and ``blend/*.gltf``) are read, ``--repeat``
times over, by

* the native reader (``mobjaverse.readers.gltf.read_gltf``) in this process, one core;
* a :class:`BlenderPool` with one worker (one core): the worker's start-up (starting Python and importing
  ``bpy``), its first asset, and the steady state after it;
* a fresh Blender process per asset (``read_blender``), what a pool-less pipeline pays.

Printed: assets/s per core for each and the native/Blender ratio (mean seconds per asset over the same
files, the Blender pool's first asset excluded), the same per file (medians of the passes); the per-asset
cost of a pool for batches of 1, 10, 100 and 1000 assets, ``(start-up + first + (n - 1) * steady) / n``,
against the fresh-process cost. Times are wall-clock seconds on a machine that may be shared; the ratio is
measured in one run.

Run: ``python -m benchmarks.bench_blender [--repeat N] [--assets DIR]``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time
from pathlib import Path

log = logging.getLogger("bench_blender")

DEFAULT_ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"


def _files(root: Path) -> list[Path]:
    return sorted([*root.glob("gltf/*.glb"), *root.glob("gltf/*.gltf"), *root.glob("blend/*.gltf")])


def _native(files: list[Path], repeat: int, fps: float) -> tuple[float, list[float]]:
    """Mean seconds per asset over all files, and per file (the median of its ``repeat`` reads)."""
    from mobjaverse.readers.gltf import read_gltf

    for f in files:  # warm the imports and the page cache
        read_gltf(f, fps=fps)
    per_file: list[list[float]] = [[] for _ in files]
    for _ in range(repeat):
        for k, f in enumerate(files):
            t0 = time.perf_counter()
            read_gltf(f, fps=fps)
            per_file[k].append(time.perf_counter() - t0)
    return statistics.mean(t for ts in per_file for t in ts), [statistics.median(ts) for ts in per_file]


def _pool(files: list[Path], repeat: int, fps: float) -> dict:
    from mobjaverse.readers.blender import BlenderPool

    t0 = time.perf_counter()
    with BlenderPool(workers=1) as pool:
        failures = [p for p, r in pool.imap(files * repeat, fps=fps) if isinstance(r, Exception)]
        wall = time.perf_counter() - t0
        startup, times = pool.startup_times[0], list(pool.asset_times)
    per_file = None
    if not failures and len(times) == len(files) * repeat:  # one worker: times in submission order
        per_file = []
        for k in range(len(files)):
            ts = [times[k + len(files) * r] for r in range(repeat)]
            per_file.append(statistics.median(ts[1:] if k == 0 and repeat > 1 else ts))  # the very first is warm-up
    return {"startup_s": startup, "first_s": times[0], "steady_s": statistics.mean(times[1:]) if len(times) > 1
            else times[0], "wall_s": wall, "n": len(times), "failures": failures, "per_file": per_file}  # fmt: skip


def _fresh(files: list[Path], fps: float, n: int) -> float:
    from mobjaverse.readers.blender import read_blender

    picks = files[:n]
    t0 = time.perf_counter()
    for f in picks:
        read_blender(f, fps=fps)
    return (time.perf_counter() - t0) / len(picks)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", type=Path, default=DEFAULT_ASSETS)
    ap.add_argument("--repeat", type=int, default=5, help="passes over the files")
    ap.add_argument("--fresh", type=int, default=3, help="files read with a fresh Blender process each")
    ap.add_argument("--fps", type=float, default=30.0)
    args, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    from mobjaverse.readers.blender import blender_python

    if blender_python() is None:
        log.warning("bench_blender skipped: no Blender environment (make install-blender)")
        return 0
    files = _files(args.assets)
    if not files:
        log.warning("bench_blender skipped: no glTF files under %s", args.assets)
        return 0
    log.info("%d glTF/GLB files x %d passes, %g fps, one core each", len(files), args.repeat, args.fps)
    native, native_files = _native(files, args.repeat, args.fps)
    pool = _pool(files, args.repeat, args.fps)
    fresh = _fresh(files, args.fps, args.fresh)
    if pool["failures"]:
        log.warning("Blender failed on %s", sorted({p.name for p in pool["failures"]}))
    steady = pool["steady_s"]
    log.info("%-34s %12s %14s", "reader", "s / asset", "assets/s/core")
    for name, s in [("native glTF", native), ("Blender pool, steady state", steady),
                    ("Blender, fresh process per asset", fresh)]:  # fmt: skip
        log.info("%-34s %12.4f %14.1f", name, s, 1.0 / s)
    log.info("native / Blender (steady) speed ratio: %.1fx; native / fresh process: %.1fx", steady / native,
             fresh / native)  # fmt: skip
    if pool["per_file"] is not None:
        log.info("%-30s %10s %12s %12s %8s", "file", "size kB", "native ms", "Blender ms", "ratio")
        for f, n, b in zip(files, native_files, pool["per_file"], strict=True):
            log.info("%-30s %10.0f %12.2f %12.1f %7.1fx", f.name, f.stat().st_size / 1e3, n * 1e3, b * 1e3, b / n)
    log.info("Blender worker start-up %.2f s, first asset %.3f s, steady %.3f s per asset (%d assets)",
             pool["startup_s"], pool["first_s"], steady, pool["n"])  # fmt: skip
    log.info("%-10s %16s %18s", "batch n", "pool s / asset", "vs fresh process")
    for n in (1, 10, 100, 1000):
        per = (pool["startup_s"] + pool["first_s"] + (n - 1) * steady) / n
        log.info("%-10d %16.4f %17.1fx", n, per, fresh / per)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    raise SystemExit(main())

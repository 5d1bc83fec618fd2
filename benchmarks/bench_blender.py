"""Blender path benchmark: assets per second per core through Blender against the native glTF reader.

The same glTF/GLB files from ``../shared/assets`` (``gltf/*`` and ``blend/*.gltf``) are read, ``--repeat``
times over, by

* the native reader (``mobjaverse.readers.gltf.read_gltf``) in this process, one core, and
* a :class:`BlenderPool` with one worker (one core): the worker's start-up (starting Python and importing
  ``bpy``), its first asset, and the steady state after it, alternately file by file (so both see the same
  load on a shared machine);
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


def _paired(files: list[Path], repeat: int, fps: float) -> dict:
    """Each file read natively and then through a one-worker Blender pool, alternately, ``repeat`` passes.

    Alternating keeps the two readers under the same load on a shared machine, so their ratio is fair even
    when the machine's speed changes during the run. Blender's time per asset is the pool's own (sending the
    job to reading the result), the first asset (warm-up) excluded from the steady state.
    """
    from mobjaverse.readers.blender import BlenderPool
    from mobjaverse.readers.gltf import read_gltf

    for f in files:  # warm the imports and the page cache
        read_gltf(f, fps=fps)
    native: list[list[float]] = [[] for _ in files]
    blender: list[list[float]] = [[] for _ in files]
    failures = []
    t0 = time.perf_counter()
    with BlenderPool(workers=1) as pool:
        for _ in range(repeat):
            for k, f in enumerate(files):
                t = time.perf_counter()
                read_gltf(f, fps=fps)
                native[k].append(time.perf_counter() - t)
                ((_, res),) = list(pool.imap([f], fps=fps))
                if isinstance(res, Exception):
                    failures.append(f)
                else:
                    blender[k].append(pool.asset_times[-1])
        wall = time.perf_counter() - t0
        startup, times = pool.startup_times[0], list(pool.asset_times)
    if blender[0]:
        blender[0] = blender[0][1:] or blender[0]  # the very first asset is the worker's warm-up
    steady = [t for ts in blender for t in ts]
    return {
        "native_s": statistics.mean(t for ts in native for t in ts),
        "native_files": [statistics.median(ts) for ts in native],
        "startup_s": startup,
        "first_s": times[0],
        "steady_s": statistics.mean(steady),
        "wall_s": wall,
        "n": len(times),
        "failures": failures,
        "per_file": [statistics.median(ts) if ts else float("nan") for ts in blender],
    }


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
    pool = _paired(files, args.repeat, args.fps)
    native, native_files = pool["native_s"], pool["native_files"]
    fresh = _fresh(files, args.fps, args.fresh)
    if pool["failures"]:
        log.warning("Blender failed on %s", sorted({p.name for p in pool["failures"]}))
    steady = pool["steady_s"]
    log.info("%-34s %12s %14s", "reader", "s / asset", "assets/s/core")
    for name, s in [
        ("native glTF", native),
        ("Blender pool, steady state", steady),
        ("Blender, fresh process per asset", fresh),
    ]:
        log.info("%-34s %12.4f %14.1f", name, s, 1.0 / s)
    log.info(
        "native / Blender (steady) speed ratio: %.1fx; native / fresh process: %.1fx", steady / native, fresh / native
    )
    if pool["per_file"]:
        log.info("%-30s %10s %12s %12s %8s", "file", "size kB", "native ms", "Blender ms", "ratio")
        for f, n, b in zip(files, native_files, pool["per_file"], strict=True):
            log.info("%-30s %10.0f %12.2f %12.1f %7.1fx", f.name, f.stat().st_size / 1e3, n * 1e3, b * 1e3, b / n)
    log.info(
        "Blender worker start-up %.2f s, first asset %.3f s, steady %.3f s per asset (%d assets)",
        pool["startup_s"],
        pool["first_s"],
        steady,
        pool["n"],
    )
    log.info("%-10s %16s %18s", "batch n", "pool s / asset", "vs fresh process")
    for n in (1, 10, 100, 1000):
        per = (pool["startup_s"] + pool["first_s"] + (n - 1) * steady) / n
        log.info("%-10d %16.4f %17.1fx", n, per, fresh / per)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    raise SystemExit(main())

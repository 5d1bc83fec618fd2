"""Per-file limits: what the time and memory watchdog and the ``.blend`` container check cost (docs/security.md).

Printed, each against a baseline measured in the same run:

* reading ``--files`` small generated GLB files with the per-file limits off and on (the defaults: 300 s, a
  4096 MB resident allowance): files/s and their ratio;
* how soon a limit stops a reader in a plain thread (a busy loop under 0.5 s; a reader allocating 8 MB at a
  time under 256 MB and 1024 MB): the time taken, and the growth when stopped against the allowance;
* the ``.blend`` container check (:func:`mobjaverse.readers.blend_file.check_libraries`) against hashing the
  same file, which the Blender path does for every file anyway (the shared assets' ``.blend`` files when
  present, and a generated one with 20,000 blocks, plain and gzip'd);
* why resident memory and not an address-space cap: VmSize, VmData and VmRSS of a fresh process as it
  imports numpy, pyarrow, s3fs and torch and reads a Parquet file with threads (skipped steps: not installed).

Run: ``python -m benchmarks.bench_limits [--files N]``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import logging
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

log = logging.getLogger("bench_limits")

VM_CHILD = r"""
import json, sys
def vm():
    d = {}
    for line in open("/proc/self/status"):
        k, _, v = line.partition(":")
        if k in ("VmSize", "VmData", "VmRSS"):
            d[k] = int(v.split()[0]) // 1024
    return d
rows = [("start", vm())]
import numpy as np, pyarrow as pa, pyarrow.parquet as pq
rows.append(("numpy + pyarrow", vm()))
try:
    import s3fs
    rows.append(("+ s3fs", vm()))
except ImportError:
    pass
try:
    import torch
    torch.set_num_threads(2)
    rows.append(("+ torch", vm()))
except ImportError:
    torch = None
path = sys.argv[1]
pq.write_table(pa.table({"x": np.random.rand(2_000_000), "y": np.arange(2_000_000)}), path)
for _ in range(3):
    pq.read_table(path, use_threads=True)
rows.append(("+ 3 threaded Parquet reads", vm()))
print(json.dumps(rows))
"""


def _read_files(paths, options) -> float:
    from mobjaverse.ingest import _read_one

    t0 = time.perf_counter()
    for p in paths:
        out = _read_one(p, options)
        assert not isinstance(out, BaseException), out
    return len(paths) / (time.perf_counter() - t0)


def bench_guard(root: Path, files: int) -> None:
    from mobjaverse import synthetic
    from mobjaverse.ingest import IngestOptions
    from mobjaverse.writers.gltf import write_gltf

    paths = []
    for k in range(files):
        clip = synthetic.make_clip(k, num_joints=8 + k % 16, num_frames=24)
        paths.append(write_gltf(clip, root / f"g{k:04d}.glb", synthetic.make_asset(clip)))
    off = IngestOptions(native_timeout_s=0, native_memory_mb=0)
    on = IngestOptions()
    _read_files(paths[:10], off)  # warm imports
    rates = {"off": _read_files(paths, off), "on": _read_files(paths, on)}
    log.info("%-34s %10s %8s", "per-file limits", "files/s", "ratio")
    for k, v in rates.items():
        log.info("%-34s %10.1f %8.3f", k, v, v / rates["off"])


def _in_thread(fn):
    out = {}

    def run():
        try:
            fn(out)
        except BaseException as e:  # noqa: BLE001  what the watchdog raised
            out["error"] = type(e).__name__

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out


def bench_stopping() -> None:
    import numpy as np

    from mobjaverse.tasks import watchdog

    def loop(out):
        out["t0"] = time.monotonic()
        try:
            with watchdog.guard(0.5):
                while True:
                    pass
        finally:
            out["s"] = time.monotonic() - out["t0"]

    times = [_in_thread(loop)["s"] for _ in range(3)]
    log.info(
        "time limit 0.5 s in a thread: stopped after %s s (ratio to the limit %.3f)",
        ", ".join(f"{t:.3f}" for t in times),
        max(times) / 0.5,
    )
    for mb in (256, 1024):

        def grow(out, mb=mb):
            start, held = watchdog._rss(), []
            try:
                with watchdog.guard(memory_mb=mb):
                    while True:
                        held.append(np.ones(1 << 20))
            finally:
                out["grown"] = (watchdog._rss() - start) >> 20
                held.clear()

        out = _in_thread(grow)
        log.info(
            "allowance %4d MB in a thread: %s with %d MB grown (ratio to the allowance %.3f)",
            mb,
            out.get("error"),
            out["grown"],
            out["grown"] / mb,
        )


def bench_blend(root: Path) -> None:
    from mobjaverse.readers.base import sha256_file
    from mobjaverse.readers.blend_file import check_libraries
    from tests.conftest import ASSETS
    from tests.hostile.blend_fixtures import classic_blend

    big = root / "many_blocks.blend"
    big.write_bytes(classic_blend(["//lib.blend"], extra_blocks=20_000, filler_bytes=256))
    gz = root / "many_blocks_gz.blend"
    gz.write_bytes(gzip.compress(big.read_bytes()))
    paths = sorted((ASSETS / "blend").glob("*.blend")) if (ASSETS / "blend").is_dir() else []
    log.info("%-42s %9s %9s %10s %8s", ".blend container check", "MB", "blocks", "check ms", "vs hash")
    for p in [*paths, big, gz]:
        reps = 5
        t0 = time.perf_counter()
        for _ in range(reps):
            info = check_libraries(p).info
        check = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            sha256_file(p)
        digest = (time.perf_counter() - t0) / reps
        log.info(
            "%-42s %9.2f %9d %10.2f %8.2f", p.name, p.stat().st_size / 1e6, info.blocks, check * 1e3, check / digest
        )


def bench_virtual_memory(root: Path) -> None:
    p = subprocess.run(
        [sys.executable, "-c", VM_CHILD, str(root / "vm.parquet")], capture_output=True, text=True, timeout=300
    )
    if p.returncode != 0:
        log.warning("virtual memory probe failed: %s", p.stderr[-500:])
        return
    log.info("%-30s %9s %9s %9s %10s", "one process, after", "VmSize MB", "VmData MB", "VmRSS MB", "Data/RSS")
    for name, v in json.loads(p.stdout):
        log.info("%-30s %9d %9d %9d %10.2f", name, v["VmSize"], v["VmData"], v["VmRSS"], v["VmData"] / v["VmRSS"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_limits")
    ap.add_argument("--files", type=int, default=300)
    ap.add_argument("--clips", type=int, default=None, help=argparse.SUPPRESS)  # run_all's quick-pass option
    args, _ = ap.parse_known_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-limits-") as tmp:
        root = Path(tmp)
        bench_guard(root, args.files)
        bench_stopping()
        bench_blend(root)
        bench_virtual_memory(root)
    return 0


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    raise SystemExit(main())

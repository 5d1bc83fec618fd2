"""Publish benchmark: the published folder with arrays as blobs (the default) against ``--lists``.

The clips are :func:`benchmarks.bench_shards.generate_rows` (J log-uniform in [2, 128], T in [16, 256]),
written as a clip table with splits, then published twice in the same run: blobs only, and blobs plus
nested fixed-size lists. Measured: publish time and folder size, and a full scan of the rotations by the
third-party readers a user of the Hub would use: pyarrow (the blob bytes, or the list values), duckdb
(sum of the first quaternion component over all frames and joints: ``unnest`` of the list column, or
nothing possible in SQL on a blob beyond its length) and polars (reading the column). Ratios are lists
over blobs, within the run.

Run: ``python -m benchmarks.bench_publish [--clips N]``.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from mobjaverse.publish import publish
from mobjaverse.shards import ShardWriter

from .bench_shards import generate_rows
from .timing import best_time

log = logging.getLogger("bench_publish")


def _size(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*.parquet"))


def _time(fn) -> float:
    return best_time(fn, 3, warmup=False)


def _arrow_scan(out: Path, col: str, lists: bool) -> float:
    """Sum of every rotation value, read with pyarrow (blobs: one view of the column's data buffer)."""
    total = 0.0
    for f in sorted((out / "data").glob("*.parquet")):
        c = pq.read_table(f, columns=[col]).column(col).combine_chunks()
        if lists:
            total += float(np.asarray(c.flatten().flatten().flatten()).sum())
        else:
            offs = np.frombuffer(c.buffers()[1], np.int32, count=len(c) + 1, offset=c.offset * 4)
            total += float(np.frombuffer(c.buffers()[2], "<f4", count=(offs[-1] - offs[0]) // 4, offset=offs[0]).sum())
    return total


def _duckdb_scan(duckdb, files: str, col: str, lists: bool) -> None:
    if lists:  # SQL reaches the values: the sum of every quaternion's w (frames, then joints, unnested)
        frames = f"SELECT unnest({col}) AS f FROM read_parquet('{files}')"
        duckdb.sql(f"SELECT sum(q[1]) FROM (SELECT unnest(f) AS q FROM ({frames}))").fetchall()
    else:  # a blob is opaque to SQL: its length is all a query can use
        duckdb.sql(f"SELECT sum(octet_length({col})) FROM read_parquet('{files}')").fetchall()


def _datasets_load(out: Path, cache: Path) -> float:
    """``load_dataset`` of the folder into a fresh cache, then every row's rotations as numpy (blobs: decoded)."""
    import datasets

    t0 = time.perf_counter()
    ds = datasets.load_dataset(str(out), split="train", cache_dir=str(cache)).with_format("numpy")
    if "rotations_list" in ds.column_names:
        for r in ds.iter(batch_size=64):
            _ = r["rotations_list"]
    else:
        for r in ds.iter(batch_size=64):
            _ = [np.frombuffer(b, "<f4") for b in r["rotations"]]
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("bench_out") / "publish")
    args, _ = ap.parse_known_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    import duckdb
    import polars as pl

    shutil.rmtree(args.out, ignore_errors=True)
    rows = generate_rows(args.clips, args.seed)
    splits = np.random.default_rng(args.seed).choice(
        ["train", "val_seen", "val_unseen"], len(rows), p=[0.9, 0.05, 0.05]
    )
    with ShardWriter(args.out / "curated", "clips") as w:
        for r, s in zip(rows, splits, strict=True):
            w.write({**r, "split": str(s)})
    payload = sum(len(r["rotations"]) for r in rows) / 1e6
    res: dict[str, dict[str, float]] = {}
    for lists in (False, True):
        name = "lists" if lists else "blobs"
        out = args.out / name
        t0 = time.perf_counter()
        publish(args.out / "curated", out, lists=lists)
        pub_s = time.perf_counter() - t0
        files = str(out / "data" / "*.parquet")
        col = "rotations_list" if lists else "rotations"

        arrow_s = _time(lambda o=out, c=col, li=lists: _arrow_scan(o, c, li))
        duck_s = _time(lambda f=files, c=col, li=lists: _duckdb_scan(duckdb, f, c, li))
        polars_s = _time(lambda f=files, c=col: pl.read_parquet(f, columns=[c]))
        datasets_s = _datasets_load(out, args.out / f"hf-cache-{name}")
        res[name] = {
            "publish_s": pub_s,
            "mb": _size(out) / 1e6,
            "arrow_s": arrow_s,
            "duckdb_s": duck_s,
            "polars_s": polars_s,
            "datasets_s": datasets_s,
        }
    b, li = res["blobs"], res["lists"]
    log.info("%d clips, %.0f MB of rotations (float32)", len(rows), payload)
    log.info("| measure | blobs (default) | --lists | lists / blobs |")
    log.info("|---|---:|---:|---:|")
    for k, label in (
        ("publish_s", "publish s"),
        ("mb", "data MB"),
        ("arrow_s", "pyarrow full scan s"),
        ("duckdb_s", "duckdb scan s (lists: sum over every quaternion)"),
        ("polars_s", "polars read of the column s"),
        ("datasets_s", "datasets load_dataset + numpy read of every rotations array s"),
    ):
        log.info("| %s | %.3f | %.3f | %.1fx |", label, b[k], li[k], li[k] / b[k] if b[k] else float("nan"))
    log.info("pyarrow scan MB/s of rotations: blobs %.0f, lists %.0f", payload / b["arrow_s"], payload / li["arrow_s"])
    return {f"{n}_{k}": v for n, d in res.items() for k, v in d.items()}


if __name__ == "__main__":
    main()

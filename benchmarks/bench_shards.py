"""Shard IO benchmark: write and full-scan throughput, random clip access, against one npz file per clip.

The data (``--clips``, default 10,000) are generated once per seed and size into ``bench_out/shards/``: J log-
uniform in [2, 128] and T log-uniform in [16, 256] (a pool of skeletons and base motions, each clip a
perturbed slice, so that nothing repeats byte for byte). The same clips are written

* as our Parquet shards (LZ4, the default), plus zstd and a ``list<float32>`` encoding for the record,
* as one ``raw_data.npz`` per clip under ``npz/<id>/`` (the public release's layout; it holds only the
  clip's arrays here, so the baseline files are smaller than the release's, which favours the baseline).

Measured: shard write MB/s; full scan MB/s (every array byte touched); random clip access in one process
(each access returns owned numpy arrays) and through a DataLoader with 2 workers (windows of 64 frames,
batches of 64, the training path), for our reader and for the npz baseline in the same run. MB are 10^6
bytes of array payload (rotations, offsets, rest pose, skin weights).

Run: ``python -m benchmarks.bench_shards [--clips N]``.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mobjaverse import records, synthetic
from mobjaverse.shards import ShardReader, ShardWriter, shard_files
from mobjaverse.torch_data import ITEM_COLUMNS, ClipWindowDataset, collate
from mobjaverse_schemas import CATEGORIES, CLIP_SCHEMA

log = logging.getLogger("bench_shards")

ARRAYS = ("rest_positions", "rest_rotations", "rotations", "offsets", "joint_skin_weight")


def _log_uniform_int(rng: np.random.Generator, lo: int, hi: int, size: int) -> np.ndarray:
    return np.floor(np.exp(rng.uniform(np.log(lo), np.log(hi + 1), size))).astype(np.int64).clip(lo, hi)


def generate_rows(n: int, seed: int = 0, pool: int = 128) -> list[dict]:
    """``n`` clip-table rows: J in [2, 128] and T in [16, 256], both log-uniform, both extremes present."""
    rng = np.random.default_rng(seed)
    js = _log_uniform_int(rng, 2, 128, pool)
    js[:2] = 2, 128
    templates, motions = [], []
    for k, j in enumerate(js):
        clip = synthetic.make_clip(
            k, num_joints=int(j), num_frames=256, seed=seed, skinned=False, category=CATEGORIES[k % 8]
        )
        templates.append(records.clip_to_row(clip))
        motions.append((clip.motion.rotations, clip.motion.offsets))
    ts = _log_uniform_int(rng, 16, 256, n)
    ts[0], ts[-1] = 16, 256
    ks = rng.integers(0, pool, n)
    rows = []
    for i in range(n):
        k, t = int(ks[i]), int(ts[i])
        rot, off = motions[k]
        s = int(rng.integers(0, 256 - t + 1))
        r = rot[s : s + t] + rng.normal(0, 1e-3, (t, rot.shape[1], 4)).astype(np.float32)
        r /= np.linalg.norm(r, axis=-1, keepdims=True)
        o = off[s : s + t].copy()  # like real rigs: only the root translates
        o[:, 0] += rng.normal(0, 1e-4, (t, 3)).astype(np.float32)
        aid = f"bench{seed:04d}{i:08d}"
        row = dict(templates[k])
        row.update(
            clip_id=f"{aid}/0000",
            asset_id=aid,
            clip_name=f"bench_{i}",
            source_path=f"synthetic://{seed}/{i}",
            num_frames=t,
            rotations=r.astype("<f4").tobytes(),
            offsets=o.astype("<f4").tobytes(),
            split="train" if i % 20 else "val_seen",
        )
        rows.append(row)
    return rows


def payload_bytes(rows: list[dict]) -> int:
    return sum(len(r[c]) for r in rows for c in ARRAYS)


# --------------------------------------------------------------------------------------------------- writers


def write_shards(root: Path, rows: list[dict], **kw) -> float:
    shutil.rmtree(root, ignore_errors=True)
    t0 = time.perf_counter()
    with ShardWriter(root, "clips", **kw) as w:
        w.write_many(rows)
    return time.perf_counter() - t0


LIST_SCHEMA = pa.schema(
    [pa.field(f.name, pa.list_(pa.float32()), f.nullable, f.metadata) if f.name in ARRAYS else f for f in CLIP_SCHEMA],
    metadata=CLIP_SCHEMA.metadata,
)


def _list_table(rows: list[dict]) -> pa.Table:
    cols = {}
    for f in LIST_SCHEMA:
        vals = [r.get(f.name) for r in rows]
        if f.name in ARRAYS:
            flat = [np.frombuffer(v, "<f4") for v in vals]
            offsets = np.concatenate([[0], np.cumsum([len(a) for a in flat])]).astype(np.int32)
            cols[f.name] = pa.ListArray.from_arrays(pa.array(offsets), pa.array(np.concatenate(flat)))
        else:
            cols[f.name] = pa.array(vals, type=f.type)
    return pa.Table.from_pydict(cols, schema=LIST_SCHEMA)


def write_list_shards(root: Path, rows: list[dict], group: int = 64) -> float:
    """The same clips with ``list<float32>`` array columns (the alternative encoding)."""
    shutil.rmtree(root, ignore_errors=True)
    (root / "clips").mkdir(parents=True)
    t0 = time.perf_counter()
    with pq.ParquetWriter(root / "clips" / "part-00000.parquet", LIST_SCHEMA, compression="lz4") as w:
        for s in range(0, len(rows), group):
            w.write_table(_list_table(rows[s : s + group]), row_group_size=group)
    return time.perf_counter() - t0


def npz_path(root: Path, i: int) -> Path:
    return root / f"{i:06d}" / "raw_data.npz"


def write_npz(root: Path, rows: list[dict]) -> float:
    """One ``raw_data.npz`` per clip (uncompressed ``np.savez``, as the release)."""
    t0 = time.perf_counter()
    for i, row in enumerate(rows):
        d = records.decode(row)
        p = npz_path(root, i)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez(p, parents=np.asarray(d["parents"], np.int32), fps=np.float32(d["fps"]), **{c: d[c] for c in ARRAYS})
    (root / ".complete").write_text(str(len(rows)))
    return time.perf_counter() - t0


def load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# --------------------------------------------------------------------------------------------------- readers


def _touch(batch: pa.RecordBatch) -> int:
    """Read every page of every buffer of a batch (memory-mapped data is otherwise never read)."""
    total = 0
    for col in batch.columns:
        for buf in col.buffers():
            if buf is not None and buf.size:
                total += int(np.frombuffer(buf, np.uint8)[::1024].sum(dtype=np.int64))
    return total


def scan_shards(reader: ShardReader) -> float:
    t0 = time.perf_counter()
    for b in reader.iter_batches(columns=list(ITEM_COLUMNS)):
        _touch(b)
    return time.perf_counter() - t0


def scan_list(root: Path) -> float:
    t0 = time.perf_counter()
    for f in shard_files(root, "clips"):
        pf = pq.ParquetFile(f, memory_map=True)
        for g in range(pf.metadata.num_row_groups):
            t = pf.read_row_group(g, columns=list(ITEM_COLUMNS), use_threads=False)
            for b in t.to_batches():
                _touch(b)
    return time.perf_counter() - t0


def scan_npz(root: Path, n: int) -> float:
    t0 = time.perf_counter()
    for i in range(n):
        load_npz(npz_path(root, i))
    return time.perf_counter() - t0


def random_shards(reader: ShardReader, idx: np.ndarray) -> float:
    """Seconds per access: the row, decoded, its arrays copied out (as owned arrays, like np.load gives)."""
    t0 = time.perf_counter()
    for i in idx:
        row = reader.row(int(i))
        {c: np.array(row[c]) for c in ARRAYS}
    return (time.perf_counter() - t0) / len(idx)


def random_npz(root: Path, idx: np.ndarray) -> float:
    t0 = time.perf_counter()
    for i in idx:
        load_npz(npz_path(root, int(i)))
    return (time.perf_counter() - t0) / len(idx)


class NpzWindowDataset(ClipWindowDataset):
    """The same windows and collate, each clip loaded from its own npz file (the baseline)."""

    def __init__(self, root: Path, npz_root: Path, **kw):
        super().__init__(root, cache_dir=None, **kw)
        self.npz_root = npz_root

    def _load_row(self, position: int) -> dict:
        d = load_npz(npz_path(self.npz_root, position))
        j, t = d["rotations"].shape[1], d["rotations"].shape[0]
        return {
            **d,
            "num_frames": t,
            "num_joints": j,
            "fps": float(d["fps"]),
            "clip_id": str(position),
            "topology_hash": "",
        }


def loader_rate(ds: ClipWindowDataset, batches: int, workers: int = 2, batch_size: int = 64) -> float:
    """Clips per second through a shuffling DataLoader, after the first batch (worker start-up excluded)."""
    import torch
    from torch.utils.data import DataLoader, RandomSampler

    sampler = RandomSampler(
        ds, replacement=True, num_samples=batches * batch_size, generator=torch.Generator().manual_seed(0)
    )
    loader = DataLoader(ds, batch_size=batch_size, sampler=sampler, num_workers=workers, collate_fn=collate)
    it = iter(loader)
    next(it)
    t0 = time.perf_counter()
    n = sum(len(b["clip_id"]) for b in it)
    return n / (time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=10_000, help="number of generated clips (>= 10,000 for the report)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("bench_out") / "shards")
    ap.add_argument("--random", type=int, default=3000, help="random accesses per reader")
    ap.add_argument("--batches", type=int, default=40, help="DataLoader batches (of 64) per backing")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--pool", type=int, default=128, help="distinct skeletons (and base motions) to draw from")
    args, _ = ap.parse_known_args(argv)  # run_all passes its extra arguments to every benchmark
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    base = args.out / f"n{args.clips}-s{args.seed}-p{args.pool}"
    base.mkdir(parents=True, exist_ok=True)
    n = args.clips

    t0 = time.perf_counter()
    rows = generate_rows(n, args.seed, args.pool)
    mb = payload_bytes(rows) / 1e6
    log.info("generated %d clips, %.0f MB of arrays, in %.1f s", n, mb, time.perf_counter() - t0)

    res: dict[str, float] = {"clips": n, "payload_mb": mb}
    res["write_lz4_s"] = write_shards(base / "lz4", rows)
    res["write_zstd_s"] = write_shards(base / "zstd", rows, compression="zstd", compression_level=1)
    res["write_list_s"] = write_list_shards(base / "list", rows)
    npz = base / "npz"
    if (npz / ".complete").is_file() and (npz / ".complete").read_text() == str(n):
        res["write_npz_s"] = float("nan")
    else:
        shutil.rmtree(npz, ignore_errors=True)
        res["write_npz_s"] = write_npz(npz, rows)
    del rows
    size = {k: sum(f.stat().st_size for f in shard_files(base / k)) / 1e6 for k in ("lz4", "zstd", "list")}
    size["npz"] = sum(npz_path(npz, i).stat().st_size for i in range(n)) / 1e6

    plain = ShardReader(base / "lz4", columns=list(ITEM_COLUMNS))
    t1 = time.perf_counter()
    cache_dir = base / "lz4" / ".cache"
    shutil.rmtree(cache_dir, ignore_errors=True)
    cached = ShardReader(base / "lz4", columns=list(ITEM_COLUMNS), cache_dir=cache_dir)
    res["materialize_s"] = time.perf_counter() - t1
    res["scan_lz4_s"] = scan_shards(plain)
    res["scan_zstd_s"] = scan_shards(ShardReader(base / "zstd"))
    res["scan_list_s"] = scan_list(base / "list")
    res["scan_cache_s"] = scan_shards(cached)
    res["scan_npz_s"] = scan_npz(npz, n)

    rng = np.random.default_rng(1)
    idx = rng.integers(0, n, args.random)
    random_shards(cached, idx[:200])  # warm the views and the page cache
    random_npz(npz, idx[:200])
    res["random_cache_s"] = random_shards(cached, idx)
    res["random_npz_s"] = random_npz(npz, idx)
    res["random_parquet_s"] = random_shards(plain, idx[: max(20, args.random // 20)])

    ds_ours = ClipWindowDataset(base / "lz4", window=64, cache_dir=cache_dir)
    ds_npz = NpzWindowDataset(base / "lz4", npz, window=64)
    res["loader_ours"] = loader_rate(ds_ours, args.batches, args.workers)
    res["loader_npz"] = loader_rate(ds_npz, args.batches, args.workers)
    res["loader_ours_1proc"] = loader_rate(ds_ours, max(5, args.batches // 4), 0)
    res["loader_npz_1proc"] = loader_rate(ds_npz, max(5, args.batches // 4), 0)
    print_report(res, size)
    return res


def _fmt(x: float) -> str:
    return "-" if x != x else (f"{x:,.0f}" if abs(x) >= 100 else f"{x:.2f}")


def print_report(res: dict[str, float], size: dict[str, float]) -> None:
    mb, n = res["payload_mb"], res["clips"]
    rate = {k: mb / res[k] for k in res if k.endswith("_s") and k.startswith(("write", "scan"))}
    lines = [
        f"\nShard IO benchmark: {n:,} clips, {mb:,.0f} MB of float32 arrays (MB = 1e6 bytes)",
        "",
        "| measure | ours (Parquet LZ4 + IPC cache) | npz per clip (baseline) | ratio | target |",
        "|---|---|---|---|---|",
    ]

    def line(name, ours, base, target=""):
        ratio = ours / base if base == base and base else float("nan")
        lines.append(f"| {name} | {_fmt(ours)} | {_fmt(base)} | {_fmt(ratio)}x | {target} |")

    line("write MB/s", rate["write_lz4_s"], rate.get("write_npz_s", float("nan")))
    line("full scan MB/s (Parquet)", rate["scan_lz4_s"], rate["scan_npz_s"], ">= 1,000")
    line("full scan MB/s (IPC cache)", rate["scan_cache_s"], rate["scan_npz_s"])
    line("random clips/s, one process", 1 / res["random_cache_s"], 1 / res["random_npz_s"], ">= 3x")
    line("random clips/s, DataLoader 2 workers", res["loader_ours"], res["loader_npz"], ">= 3x")
    line("random clips/s, DataLoader in-process", res["loader_ours_1proc"], res["loader_npz_1proc"])
    line("random clips/s, Parquet without cache", 1 / res["random_parquet_s"], 1 / res["random_npz_s"])
    lines += [
        "",
        f"IPC cache built once in {res['materialize_s']:.1f} s.",
        "",
        "| encoding | file MB | write MB/s | full scan MB/s |",
        "|---|---|---|---|",
    ]
    for key, name in (
        ("lz4", "binary blobs, LZ4 (chosen)"),
        ("zstd", "binary blobs, zstd 1"),
        ("list", "list<float32>, LZ4"),
    ):
        lines.append(
            f"| {name} | {size[key]:,.0f} | {_fmt(rate['write_' + key + '_s'])} | {_fmt(rate['scan_' + key + '_s'])} |"
        )
    lines.append(
        f"| npz per clip | {size['npz']:,.0f} | {_fmt(rate.get('write_npz_s', float('nan')))} | "
        f"{_fmt(rate['scan_npz_s'])} |"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Shard IO: atomic, size-rotating writes with the explicit schema; indexed, zero-copy reads; the IPC cache."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mobjaverse import records, synthetic
from mobjaverse.shards import ShardReader, ShardWriter, materialize, shard_files, write_table
from mobjaverse_schemas import CATEGORIES, CLIP_SCHEMA, DECISIONS_SCHEMA, FAILURES_SCHEMA


def _clips(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        c = synthetic.make_clip(
            i,
            num_joints=int(rng.integers(2, 24)),
            num_frames=int(rng.integers(3, 40)),
            seed=seed,
            skinned=i % 2 == 0,
            category=CATEGORIES[i % 8],
        )
        out.append(c.replace(meta_update={"split": "train" if i % 3 else "val_seen", "note": i}))
    return out


@pytest.fixture(scope="module")
def clips():
    return _clips(30)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, clips):
    root = tmp_path_factory.mktemp("shards")
    # tiny files and groups, so that the reader has to index several files and groups
    files = write_table(
        root, "clips", (records.clip_to_row(c) for c in clips), max_file_bytes=20_000, max_row_group_rows=4
    )
    return root, files


def _same_schema(a: pa.Schema, b: pa.Schema) -> bool:
    """Equal types, nullability, and table and column metadata (Parquet renames list items to ``element``)."""
    same_fields = all(x.metadata == y.metadata for x, y in zip(a, b, strict=True))
    return a.equals(b) and a.metadata == b.metadata and same_fields


def _assert_same_clip(a, b):
    assert a.clip_id == b.clip_id and a.asset_id == b.asset_id and a.clip_name == b.clip_name
    np.testing.assert_array_equal(a.skeleton.parents, b.skeleton.parents)
    for name in ("rest_rotations", "rest_positions"):
        np.testing.assert_array_equal(getattr(a.skeleton, name), getattr(b.skeleton, name))
    np.testing.assert_array_equal(a.motion.rotations, b.motion.rotations)
    np.testing.assert_array_equal(a.motion.offsets, b.motion.offsets)
    np.testing.assert_array_equal(a.joint_skin_weight, b.joint_skin_weight)
    assert a.motion.fps == b.motion.fps
    assert a.provenance == b.provenance
    assert a.meta == b.meta
    assert a.skeleton.topology_hash == b.skeleton.topology_hash


def test_rotates_files_and_round_trips(dataset, clips):
    root, files = dataset
    assert len(files) > 2, "max_file_bytes should have rotated the output"
    assert files == shard_files(root, "clips")
    assert [f.name for f in files] == [f"part-{k:05d}.parquet" for k in range(len(files))]
    r = ShardReader(root)
    assert len(r) == len(clips)
    for i, c in enumerate(clips):
        _assert_same_clip(r.clip(i), c)
        _assert_same_clip(r.clip(c.clip_id), c)


def test_files_use_the_explicit_schema_compressed_small_groups(dataset):
    _, files = dataset
    for f in files:
        pf = pq.ParquetFile(f)
        assert _same_schema(pf.schema_arrow, CLIP_SCHEMA)
        md = pf.metadata
        assert all(md.row_group(g).num_rows <= 4 for g in range(md.num_row_groups))
        assert md.row_group(0).column(0).compression.upper() in ("LZ4", "LZ4_RAW")


def test_index_by_position_and_id(dataset, clips):
    root, _ = dataset
    r = ShardReader(root)
    assert r.ids[clips[17].clip_id] == 17
    assert r.row(-1)["clip_id"] == clips[-1].clip_id
    assert r.get(clips[5].clip_id)["clip_id"] == clips[5].clip_id
    with pytest.raises(IndexError):
        r.row(len(clips))
    with pytest.raises(KeyError, match="nope"):
        r.get("nope")
    # the position index spans files: row i comes from the file holding it
    counts = [pq.ParquetFile(f).metadata.num_rows for f in r.files]
    first_of_second = counts[0]
    assert r.row(first_of_second)["clip_id"] == clips[first_of_second].clip_id


def test_rows_are_zero_copy_views(dataset):
    root, _ = dataset
    for cache in (None, root / "cachez"):
        r = ShardReader(root, cache_dir=cache)
        a, b = r.row(7), r.row(7)
        for col in ("rotations", "offsets", "rest_positions", "rest_rotations", "joint_skin_weight"):
            assert not a[col].flags.owndata and not a[col].flags.writeable
            # the same bytes of one Arrow buffer, not two copies
            assert np.shares_memory(a[col], b[col]), (cache, col)
        assert isinstance(a["parents"], np.ndarray) and np.shares_memory(a["parents"], b["parents"])


def test_memory_mapped_cache_matches_parquet_and_is_reused(tmp_path, clips):
    root = tmp_path / "ds"
    write_table(root, "clips", (records.clip_to_row(c) for c in clips[:12]), max_row_group_rows=5)
    plain = ShardReader(root)
    cached = ShardReader(root, cache_dir="auto")
    assert cached.memory_mapped and not plain.memory_mapped
    assert len(cached) == len(plain) == 12
    for i in range(12):
        x, y = plain.row(i), cached.row(i)
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], np.ndarray):
                np.testing.assert_array_equal(x[k], y[k])
            else:
                assert x[k] == y[k], k
    cache_file = cached.cache_files[0]
    assert cache_file.parent == root / ".cache" / "clips"
    stamp = cache_file.stat().st_mtime_ns
    again = ShardReader(root, cache_dir="auto")
    assert again.cache_files == cached.cache_files and cache_file.stat().st_mtime_ns == stamp
    # a rewritten shard gets a fresh cache file and the stale one goes
    write_table(root, "clips", (records.clip_to_row(c) for c in clips[12:15]))
    fresh = ShardReader(root, cache_dir="auto")
    assert len(fresh) == 3 and fresh.row(0)["clip_id"] == clips[12].clip_id
    assert not cache_file.exists()
    name = fresh.cache_files[0].name
    assert sorted(p.name for p in (root / ".cache" / "clips").iterdir()) == [name, name + ".source.json"]
    # the cache folder never looks like shards
    assert shard_files(root, "clips") == [root / "clips" / "part-00000.parquet"]


def test_materialize_merges_row_groups(tmp_path, clips):
    root = tmp_path / "ds"
    write_table(root, "clips", (records.clip_to_row(c) for c in clips), max_row_group_rows=2)
    (path,) = materialize(root, "clips", tmp_path / "c")
    ipc = pa.ipc.open_file(pa.memory_map(str(path)))
    assert ipc.num_record_batches == 1 and ipc.get_batch(0).num_rows == len(clips)
    assert _same_schema(ipc.schema, CLIP_SCHEMA)


def test_reader_never_sees_the_temporary_file(tmp_path, clips):
    root = tmp_path / "ds"
    w = ShardWriter(root, "clips", max_row_group_rows=2)
    w.write_many(records.clip_to_row(c) for c in clips[:5])  # two groups flushed, one row buffered
    [tmp] = sorted(p.name for p in (root / "clips").iterdir())  # hidden, and unique to this attempt
    assert tmp.startswith(".part-00000.parquet.") and tmp.endswith(".tmp")
    assert shard_files(root) == [] and len(ShardReader(root)) == 0
    w.close()
    assert sorted(p.name for p in (root / "clips").iterdir()) == ["part-00000.parquet"]
    assert len(ShardReader(root)) == 5


def test_exception_inside_with_leaves_no_partial_file(tmp_path, clips):
    root = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="boom"):
        with ShardWriter(root, "clips", max_row_group_rows=2) as w:
            w.write_many(records.clip_to_row(c) for c in clips[:5])
            raise RuntimeError("boom")
    assert list((root / "clips").iterdir()) == []
    # with rotation, the finished files stay (each is whole) and only the open one is dropped
    with pytest.raises(RuntimeError):
        with ShardWriter(root, "clips", max_row_group_rows=2, max_file_bytes=1) as w:
            w.write_many(records.clip_to_row(c) for c in clips[:5])
            raise RuntimeError("boom")
    names = sorted(p.name for p in (root / "clips").iterdir())
    assert names == ["part-00000.parquet", "part-00001.parquet"]
    assert len(ShardReader(root)) == 4


def test_writer_rejects_rows_off_schema(tmp_path, clips):
    row = records.clip_to_row(clips[0])
    with ShardWriter(tmp_path, "clips") as w:
        with pytest.raises(ValueError, match="not in the 'clips' schema"):
            w.write({**row, "colour": "red"})
        with pytest.raises(ValueError, match="non-nullable.*num_frames"):
            w.write({**row, "num_frames": None})
    with pytest.raises(ValueError, match="unknown table"):
        ShardWriter(tmp_path, "nonsense")


def test_pickles_without_open_files(dataset, clips):
    root, _ = dataset
    for cache in (None, "auto"):
        r = ShardReader(root, cache_dir=cache)
        before = r.row(3)["clip_id"]
        blob = pickle.dumps(r)
        assert len(blob) < 100_000
        r2 = pickle.loads(blob)
        assert r2._pf == {} and r2._ipc == {} and not r2._lru and not r2._views
        assert r2.row(3)["clip_id"] == before and len(r2) == len(clips)


def test_iteration_columns_and_other_tables(tmp_path, dataset, clips):
    root, _ = dataset
    r = ShardReader(root, columns=["clip_id", "num_frames", "num_joints", "rotations"])
    rows = list(r)
    assert [x["clip_id"] for x in rows] == [c.clip_id for c in clips]
    assert rows[4]["rotations"].shape == clips[4].motion.rotations.shape and "offsets" not in rows[4]
    assert sum(b.num_rows for b in r.iter_batches()) == len(clips)
    assert r.read_column("num_frames").to_pylist() == [c.motion.num_frames for c in clips]
    with pytest.raises(ValueError, match="unknown columns"):
        ShardReader(root, columns=["nope"])
    # assets
    assets = [synthetic.make_asset(c) for c in clips[:3]]
    write_table(tmp_path, "assets", (records.asset_to_row(a) for a in assets))
    ra = ShardReader(tmp_path, "assets")
    back = ra.asset(assets[1].asset_id)
    np.testing.assert_array_equal(back.mesh.faces, assets[1].mesh.faces)
    np.testing.assert_array_equal(back.skin.weights, assets[1].skin.weights)
    # decisions (a map column) and failures
    write_table(
        tmp_path,
        "decisions",
        [
            {
                "item_id": "a/0",
                "item_kind": "clip",
                "stage": "s",
                "kept": False,
                "changed": False,
                "reason": "static_motion",
                "message": "m",
                "metrics": [("energy", 0.5)],
            }
        ],
    )
    d = ShardReader(tmp_path, "decisions").get("a/0")
    assert d["kept"] is False and d["metrics"] == [("energy", 0.5)]
    write_table(
        tmp_path,
        "failures",
        [
            {
                "source_path": "x.glb",
                "source_format": "glb",
                "reason": "truncated",
                "message": "cut",
                "sha256": None,
                "log_path": None,
            }
        ],
    )
    f = pq.read_table(shard_files(tmp_path, "failures")[0])
    assert _same_schema(f.schema, FAILURES_SCHEMA) and f.column("reason").to_pylist() == ["truncated"]
    assert DECISIONS_SCHEMA.field("metrics").type == ShardReader(tmp_path, "decisions").read_column("metrics").type


def test_parallel_prefixes_do_not_collide(tmp_path, clips):
    for task in range(3):
        write_table(
            tmp_path,
            "clips",
            (records.clip_to_row(c) for c in clips[task * 4 : task * 4 + 4]),
            prefix=f"task-{task:05d}",
        )
    r = ShardReader(tmp_path)
    assert [x["clip_id"] for x in r] == [c.clip_id for c in clips[:12]]
    assert not any(p.name.startswith(".") for p in (tmp_path / "clips").iterdir())
    assert os.listdir(tmp_path / "clips") and len(r.files) == 3


def test_benchmark_runs_and_reports(tmp_path, capsys):
    from benchmarks import bench_shards

    res = bench_shards.main(
        ["--clips", "50", "--random", "50", "--batches", "2", "--workers", "0", "--pool", "4", "--out", str(tmp_path)]
    )
    out = capsys.readouterr().out
    assert "| random clips/s, one process |" in out and "list<float32>" in out
    assert res["clips"] == 50 and res["payload_mb"] > 0
    assert all(res[k] > 0 for k in ("write_lz4_s", "scan_lz4_s", "random_cache_s", "random_npz_s", "loader_ours"))
    assert len(ShardReader(tmp_path / "n50-s0-p4" / "lz4")) == 50


def test_unmapped_reader_with_few_open_files_reads_the_same_rows(dataset, clips):
    """``memory_map=False`` and ``open_files``: the same clips, in any order, with at most that many shards open."""
    import pyarrow as pa

    from mobjaverse.shards import system_memory_pool

    root, files = dataset
    assert len(files) > 2
    r = ShardReader(root, memory_map=False, open_files=2)
    order = np.random.default_rng(0).permutation(len(clips))
    before = pa.default_memory_pool().backend_name
    with system_memory_pool():
        assert pa.default_memory_pool().backend_name == "system"
        for i in order:
            _assert_same_clip(r.clip(int(i)), clips[i])
            assert len(r._pf) <= 2
    assert pa.default_memory_pool().backend_name == before  # restored after the block

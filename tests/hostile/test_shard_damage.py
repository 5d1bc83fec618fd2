"""Damaged shards are never silently read: page checksums, errors that name the file, ``mobjaverse verify``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import synthetic
from mobjaverse.cli import main as mobjaverse_main
from mobjaverse.ingest import ingest
from mobjaverse.shards import ShardError, ShardReader, shard_files
from mobjaverse.verify import verify_dataset
from mobjaverse.writers.gltf import write_gltf


@pytest.fixture
def dataset(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for k in range(3):
        clip = synthetic.make_clip(k, num_joints=12, num_frames=48)
        write_gltf(clip, src / f"c{k}.glb", synthetic.make_asset(clip))
    ingest([src], tmp_path / "ds", workers=1, progress=False)
    return tmp_path / "ds"


def _biggest_page_region(path):
    """An offset inside the column data (not the footer) of a shard."""
    size = path.stat().st_size
    return size // 3


def _damage(path, how: str):
    raw = bytearray(path.read_bytes())
    if how == "flip":
        at = _biggest_page_region(path)
        raw[at : at + 64] = bytes(b ^ 0xFF for b in raw[at : at + 64])
    elif how == "truncate":
        raw = raw[: len(raw) // 2]
    elif how == "zero":
        raw = bytearray(len(raw))
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("how", ["flip", "truncate", "zero"])
def test_damaged_shard_raises_naming_the_file(dataset, how):
    shard = shard_files(dataset, "clips")[0]
    before = [ShardReader(dataset).clip(i).motion.rotations.copy() for i in range(len(ShardReader(dataset)))]
    assert verify_dataset(dataset).ok
    _damage(shard, how)
    with pytest.raises(ShardError) as e:
        reader = ShardReader(dataset)
        rows = [reader.clip(i) for i in range(len(reader))]
        # a flip that decoded anyway would have to give the same numbers: never wrong values
        for r, b in zip(rows, before, strict=True):
            np.testing.assert_array_equal(r.motion.rotations, b)
    assert str(shard) in str(e.value)
    report = verify_dataset(dataset)
    assert not report.ok and [d[0] for d in report.damaged] == [shard.relative_to(dataset).as_posix()]


def test_verify_command(dataset, capsys):
    assert mobjaverse_main(["verify", str(dataset)]) == 0
    assert capsys.readouterr().out.strip().endswith("ok")
    shard = shard_files(dataset, "clips")[0]
    # rewrite the shard with other but valid content: page checksums pass, the manifest does not
    other = dataset.parent / "other"
    src = dataset.parent / "src2"
    src.mkdir()
    clip = synthetic.make_clip(9, num_joints=5, num_frames=8)
    write_gltf(clip, src / "x.glb", synthetic.make_asset(clip))
    ingest([src], other, workers=1, progress=False)
    os.replace(shard_files(other, "clips")[0], shard)
    assert mobjaverse_main(["verify", str(dataset), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert not out["ok"] and "recorded at commit time" in out["damaged"][0][1]
    assert mobjaverse_main(["verify", str(dataset.parent / "nope")]) == 2


def test_read_only_dataset_caches_in_a_private_folder(dataset, tmp_path, monkeypatch):
    import tempfile

    from mobjaverse import shard_cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home-cache"))
    real_access = os.access
    monkeypatch.setattr(shard_cache.os, "access", lambda p, m: False if m == os.W_OK else real_access(p, m))
    d = shard_cache.default_cache_dir(dataset)
    assert Path(tempfile.gettempdir()) not in d.parents or (tmp_path / "home-cache") in d.parents
    for folder in (d, d.parent):
        st = folder.stat()
        assert (st.st_mode & 0o077) == 0 and st.st_uid == os.getuid(), folder
    assert shard_cache.default_cache_dir(dataset) == d  # stable, so the cache is reused


def test_planted_cache_file_is_not_served(dataset, tmp_path):
    cache = tmp_path / "cache"
    honest = ShardReader(dataset, cache_dir=cache)
    ids = sorted(honest.ids)
    files = sorted((cache / "clips").glob("*.arrow"))
    assert files
    # replace a cache file by one made from another dataset (fewer, different rows) under the same name
    other_src = tmp_path / "osrc"
    other_src.mkdir()
    clip = synthetic.make_clip(7, num_joints=4, num_frames=6)
    write_gltf(clip, other_src / "o.glb", synthetic.make_asset(clip))
    ingest([other_src], tmp_path / "other", workers=1, progress=False)
    ShardReader(tmp_path / "other", cache_dir=tmp_path / "ocache")
    os.replace(sorted((tmp_path / "ocache" / "clips").glob("*.arrow"))[0], files[0])
    again = ShardReader(dataset, cache_dir=cache)
    assert sorted(again.ids) == ids and all(again.get(k)["clip_id"] == k for k in ids)


@pytest.mark.parametrize("how", ["flip", "truncate", "zero"])
@pytest.mark.parametrize("surface", ["ShardReader", "ClipWindowDataset"])
def test_damaged_shard_through_the_default_cache_names_the_file(dataset, how, surface):
    """The memory-mapped cache (``cache_dir="auto"``, the default of ClipWindowDataset) converts each shard
    once; a damaged one raises :class:`ShardError` naming it there too, not a bare Arrow error."""
    shard = shard_files(dataset, "clips")[0]
    _damage(shard, how)
    with pytest.raises(ShardError) as e:
        if surface == "ShardReader":
            reader = ShardReader(dataset, cache_dir="auto")
            [reader.clip(i) for i in range(len(reader))]
        else:
            pytest.importorskip("torch")
            from mobjaverse.torch_data import ClipWindowDataset

            ds = ClipWindowDataset(dataset)
            [ds[i] for i in range(len(ds))]
    assert str(shard) in str(e.value)

"""What an input folder may hold besides assets: every odd entry costs a failure row, never the run or silence;
names that are not UTF-8 are stored losslessly; links never lead outside the input."""

from __future__ import annotations

import os

import pyarrow.parquet as pq
import pytest

from mobjaverse import synthetic
from mobjaverse.ingest import ingest, iter_failures
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse.writers.gltf import write_gltf

from .corpus import CANARY_VALUES


def _good(folder, name="good.glb", k=0):
    clip = synthetic.make_clip(k, num_joints=6, num_frames=12)
    return write_gltf(clip, folder / name, synthetic.make_asset(clip))


@pytest.fixture
def odd_inputs(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    _good(src)
    outside = tmp_path / "outside"
    outside.mkdir()
    secret = _good(outside, "secret.glb", k=5)
    (tmp_path / "canary.bin").write_bytes(CANARY_VALUES.tobytes())
    (src / "folder.glb").mkdir()  # a folder named like a file
    os.mkfifo(src / "pipe.bvh")  # reading it would block forever
    (src / "zero.glb").symlink_to("/dev/zero")  # reading it never ends
    (src / "loop.gltf").symlink_to(src / "loop.gltf")  # a link to itself
    (src / "escape.glb").symlink_to(secret)  # a valid asset, but outside the input
    (src / "canary.bvh").symlink_to(tmp_path / "canary.bin")
    (src / "outside_dir").symlink_to(outside, target_is_directory=True)  # not walked
    bad = os.fsdecode(b"caf\xe9-\xff.glb")  # Latin-1 bytes: not UTF-8
    _good(src, bad, k=2)
    return src, tmp_path


def test_every_odd_entry_is_one_failure_row(odd_inputs):
    src, tmp = odd_inputs
    out = tmp / "out"
    summary = ingest([src], out, workers=1, progress=False)
    reasons = {r["source_path"]: r["reason"] for r in iter_failures(out)}
    assert reasons == {
        "folder.glb": "not_a_file",
        "pipe.bvh": "not_a_file",
        "zero.glb": "not_a_file",
        "loop.gltf": "symlink_loop",
        "escape.glb": "symlink_escape",
        "canary.bvh": "symlink_escape",
    }, reasons
    clips = ShardReader(out)
    names = sorted(clips.read_column("source_path").to_pylist())
    assert names == ["caf\\xe9-\\xff.glb", "good.glb"]  # the secret behind a link was never read
    assert summary.clips == 2
    # the original bytes of the odd name are recoverable
    raw = names[0].encode().decode("unicode_escape").encode("latin-1")
    assert raw == b"caf\xe9-\xff.glb"
    # the escaping links were refused before being opened: not even hashed
    shas = {r["source_path"]: r["sha256"] for r in iter_failures(out)}
    assert shas["escape.glb"] is None and shas["canary.bvh"] is None and shas["pipe.bvh"] is None
    # nothing of the canary reached any table
    for f in shard_files(out, "clips") + shard_files(out, "assets") + shard_files(out, "failures"):
        table = pq.read_table(f)
        for col in table.column_names:
            if str(table.schema.field(col).type) == "binary":
                for v in table.column(col).to_pylist():
                    assert v is None or CANARY_VALUES.tobytes()[:64] not in v


def test_rerun_is_identical_and_resumes(odd_inputs):
    src, tmp = odd_inputs
    a = ingest([src], tmp / "a", workers=1, progress=False)
    again = ingest([src], tmp / "a", workers=1, progress=False)
    assert again.tasks_skipped >= 1 and again.clips == a.clips
    fails = sorted((r["source_path"], r["reason"]) for r in iter_failures(tmp / "a"))
    assert len(fails) == 6


def test_identical_bytes_at_two_paths_are_ingested_once(tmp_path):
    src = tmp_path / "in"
    (src / "a").mkdir(parents=True)
    (src / "b").mkdir()
    first = _good(src / "a", "walk.glb")
    (src / "b" / "copy.glb").write_bytes(first.read_bytes())
    _good(src / "b", "other.glb", k=3)
    out = tmp_path / "out"
    ingest([src], out, workers=1, progress=False)
    clips = ShardReader(out)
    ids = clips.read_column("clip_id").to_pylist()
    assert len(ids) == len(set(ids)) == 2
    assert sorted(clips.read_column("source_path").to_pylist()) == ["a/walk.glb", "b/other.glb"]
    dup = [(r["source_path"], r["reason"], r["message"]) for r in iter_failures(out)]
    assert dup == [("b/copy.glb", "duplicate_file", "the same bytes as a/walk.glb, ingested under that name")]


def test_output_folder_with_foreign_tables_is_refused(tmp_path, capsys):
    from mobjaverse.cli import main

    src = tmp_path / "in"
    src.mkdir()
    _good(src)
    other = tmp_path / "other_in"
    other.mkdir()
    for k in range(3):
        _good(other, f"o{k}.glb", k=10 + k)
    ingest([other], tmp_path / "other", workers=1, progress=False)
    out = tmp_path / "out"
    (out / "clips").mkdir(parents=True)
    planted = out / "clips" / "part-00000.parquet"
    planted.write_bytes(shard_files(tmp_path / "other", "clips")[0].read_bytes())  # same schema, other rows
    with pytest.raises(ValueError, match="did not write .*clips/part-00000.parquet"):
        ingest([src], out, workers=1, progress=False)
    assert main(["ingest", str(src), "--out", str(out), "-q"]) == 2
    assert "did not write" in capsys.readouterr().err
    # asked to append, the rows join; a normal rerun of a finished run is not refused
    summary = ingest([src], out, workers=1, progress=False, append=True)
    assert summary.clips == 4
    planted.unlink()
    assert ingest([src], out, workers=1, progress=False).clips == 1


@pytest.mark.parametrize("code", ["ENOSPC", "EROFS"])
def test_full_disk_or_read_only_output_is_one_line(tmp_path, monkeypatch, capsys, code):
    import errno

    from mobjaverse import ingest as ingest_mod
    from mobjaverse.cli import main

    src = tmp_path / "in"
    src.mkdir()
    _good(src)

    def no_space(*a, **k):
        raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)), str(tmp_path / "out" / "clips"))

    monkeypatch.setattr(ingest_mod, "run_stage", no_space)
    assert main(["ingest", str(src), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and os.strerror(getattr(errno, code)) in err[0] and "Traceback" not in err[0]

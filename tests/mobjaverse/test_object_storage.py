"""Object storage: ingest from and to s3:// (a real S3 protocol server, moto, on 127.0.0.1), resume after a
kill, the reader and the torch Dataset on URLs, memory:// and file:// URLs, unknown schemes refused."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mobjaverse import synthetic
from mobjaverse.cli import main
from mobjaverse.ingest import ingest
from mobjaverse.shards import ShardReader
from mobjaverse.storage import UnsupportedURL, local_path, normalise
from mobjaverse.writers.gltf import write_gltf
from mobjaverse_schemas import layout
from tests import s3_server
from tests.kill_storm import REPO, data_files

s3 = s3_server.s3  # fixtures: a moto S3 server on 127.0.0.1, private caches
private_cache = s3_server.private_cache


def _glbs(root: Path, n: int) -> None:
    root.mkdir(parents=True)
    for i in range(n):
        clip = synthetic.make_clip(i, num_joints=8, num_frames=16)
        write_gltf(clip, root / f"a{i:02d}.glb", synthetic.make_asset(clip))
    (root / "bad.glb").write_bytes(b"glTF truncated")


def _rows(root, table="clips"):
    drop = {"source_path", "log_path"}
    return sorted((tuple((k, v) for k, v in r.items() if k not in drop) for r in _raw(root, table)), key=str)


def _raw(root, table):
    from mobjaverse.shards import read_columns
    from mobjaverse_schemas import SCHEMAS

    return read_columns(root, table, SCHEMAS[table].names).to_pylist()


def test_ingest_s3_to_s3_matches_local(tmp_path, s3, private_cache):
    src = tmp_path / "in"
    _glbs(src, 6)
    s3.put(str(src) + "/", "mjv-in/a/", recursive=True)
    ingest([src], tmp_path / "local", workers=0, task_size=2, progress=False)
    s = ingest(["s3://mjv-in/a"], "s3://mjv-out/a", workers=2, task_size=2, progress=False)
    assert s.clips == 6 and sum(s.failures.values()) == 1 and s.files == 7
    for t in ("clips", "assets", "failures"):
        assert _rows("s3://mjv-out/a", t) == _rows(tmp_path / "local", t)
    paths = {r["source_path"] for r in _raw("s3://mjv-out/a", "clips")}
    assert paths == {f"s3://mjv-in/a/a{i:02d}.glb" for i in range(6)}
    assert [r["source_path"] for r in _raw("s3://mjv-out/a", "failures")] == ["s3://mjv-in/a/bad.glb"]
    # the reader and the torch Dataset on the URL (served from a private local cache)
    r = ShardReader("s3://mjv-out/a")
    assert len(r) == 6 and r.memory_mapped and str(r.cache_dir).startswith(str(tmp_path / "cache"))
    from mobjaverse.torch_data import ClipWindowDataset

    ds = ClipWindowDataset("s3://mjv-out/a", window=8)
    assert len(ds) == 6 and ds[0]["rotations"].shape[0] == 8
    # a rerun resumes: every task is complete
    again = ingest(["s3://mjv-in/a"], "s3://mjv-out/a", workers=0, task_size=2, progress=False)
    assert again.tasks_skipped == 4 and again.clips == 6


def test_ingest_to_s3_resumes_after_kill(tmp_path, s3, private_cache):
    src = tmp_path / "in"
    _glbs(src, 12)
    s3.put(str(src) + "/", "mjv-in/k/", recursive=True)
    ingest(["s3://mjv-in/k"], "s3://mjv-out/ref", workers=0, task_size=1, progress=False)
    env = {**os.environ, "PYTHONPATH": str(REPO), "XDG_CACHE_HOME": str(tmp_path / "cache2")}
    args = [
        sys.executable,
        "-m",
        "mobjaverse.cli",
        "ingest",
        "s3://mjv-in/k",
        "--out",
        "s3://mjv-out/k",
        "--workers",
        "2",
        "--task-size",
        "1",
        "-q",
    ]
    proc = subprocess.Popen(args, cwd=REPO, env=env, start_new_session=True, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and proc.poll() is None:
        s3.invalidate_cache()
        if len(s3.glob(f"mjv-out/k/{layout.INGEST_STAGE_DIR}/{layout.DONE_DIR}/*.json")) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)  # the main process only: its workers must die with it
    proc.wait()
    s3.invalidate_cache()
    assert 3 <= len(s3.glob(f"mjv-out/k/{layout.INGEST_STAGE_DIR}/{layout.DONE_DIR}/*.json")) < 13
    proc = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "resumed" in proc.stdout
    s3.invalidate_cache()
    for t in ("clips", "assets", "failures"):
        assert _rows("s3://mjv-out/k", t) == _rows("s3://mjv-out/ref", t)
    names = {run: sorted(p.rsplit("/", 1)[1] for p in s3.find(f"mjv-out/{run}")) for run in ("k", "ref")}
    assert names["k"] == names["ref"]  # no stray objects from the killed attempt


def test_memory_and_file_urls(tmp_path, private_cache):
    fsspec = pytest.importorskip("fsspec")
    src = tmp_path / "in"
    _glbs(src, 3)
    mem = fsspec.filesystem("memory")
    mem.put(str(src) + "/", "/mv/in/", recursive=True)
    s = ingest(["memory://mv/in"], "memory://mv/out", workers=0, task_size=2, progress=False)
    assert s.clips == 3 and len(ShardReader("memory://mv/out")) == 3
    out = tmp_path / "viafile"
    s = ingest([f"file://{src}"], f"file://{out}", workers=0, task_size=2, progress=False)
    assert s.clips == 3 and len(ShardReader(out)) == 3 and not (Path.cwd() / "file:").exists()
    local = ingest([src], tmp_path / "plain", workers=0, task_size=2, progress=False)
    assert data_files(out) == data_files(tmp_path / "plain") and local.clips == 3


def test_unknown_scheme_is_an_error_not_a_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.bvh").write_text("HIERARCHY\n")
    assert main(["ingest", str(tmp_path / "in"), "--out", "foo://bucket/x", "-q"]) == 2
    assert "foo://bucket/x: unknown URL scheme 'foo'" in capsys.readouterr().err
    assert main(["ingest", "bar://x/y", "--out", str(tmp_path / "o"), "-q"]) == 2
    assert not list(tmp_path.glob("*:*")) and not (tmp_path / "foo:").exists()
    with pytest.raises(UnsupportedURL):
        ShardReader("zz://x")
    with pytest.raises(UnsupportedURL):
        normalise("ftp://host/x")
    assert local_path("file:///a/b%20c") == Path("/a/b c")
    with pytest.raises(UnsupportedURL, match="local path"):
        local_path("file://otherhost/x")


_READ_AND_EXIT = """
import sys
from mobjaverse.shards import read_remote_table
for url in sys.argv[1:]:
    assert read_remote_table(url, ["a"]).num_rows == 200_000
"""


def test_remote_reads_never_abort_the_process_at_exit(tmp_path, s3):
    """An fsspec file given to pyarrow's threaded reader aborted about one process in six at exit ("terminate
    called without an active exception", the CI failure of an S3 ingest); remote tables are read in the calling
    thread, so a process that read them ends cleanly, every time."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    urls = []
    for i in range(6):
        path = tmp_path / f"f{i}.parquet"
        pq.write_table(pa.table({"a": np.arange(200_000), "b": np.random.rand(200_000)}), path, row_group_size=20_000)
        s3.put(str(path), f"mjv-in/abort/f{i}.parquet")
        urls.append(f"s3://mjv-in/abort/f{i}.parquet")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = []
    for _ in range(12):  # before the fix, all 12 ending cleanly had a chance of about 1 in 9
        procs.append(subprocess.Popen([sys.executable, "-c", _READ_AND_EXIT, *urls], env=env, stderr=subprocess.PIPE))
        if len(procs) % 3 == 0:
            for p in procs[-3:]:
                p.wait(timeout=120)
    codes = [p.wait(timeout=120) for p in procs]
    assert codes == [0] * 12, [p.stderr.read().decode()[-300:] for p in procs if p.returncode]

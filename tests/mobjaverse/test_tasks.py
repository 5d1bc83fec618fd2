"""The task framework's parts: markers that verify their outputs, unique temporary names, workers that die
with their parent, and ingest on every executor giving the same bytes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

from mobjaverse import synthetic
from mobjaverse.ingest import ingest
from mobjaverse.tasks.atomic import tmp_name, write_json_atomic
from mobjaverse.tasks.markers import check_marker, write_marker
from mobjaverse.tasks.plan import PlanMismatch, check_plan
from mobjaverse.writers.gltf import write_gltf
from tests.kill_storm import data_files

REPO = Path(__file__).resolve().parents[2]


def test_marker_vouches_only_for_intact_outputs(tmp_path):
    f = tmp_path / "clips" / "task-00000-00000.parquet"
    f.parent.mkdir()
    f.write_bytes(b"x" * 1000)
    m = tmp_path / "_done" / "task-00000.json"
    task = {"index": 0}
    write_marker(m, task, tmp_path, [f], {"counts": {"in": 3}})
    assert check_marker(m, task, tmp_path)["counts"] == {"in": 3}
    assert check_marker(m, {"index": 1}, tmp_path) is None  # a marker of another task
    f.write_bytes(b"x" * 999 + b"y")  # same size, other bytes: only the checksum sees it
    assert check_marker(m, task, tmp_path, verify="size") is not None
    assert check_marker(m, task, tmp_path, verify="checksum") is None
    f.write_bytes(b"x" * 10)
    assert check_marker(m, task, tmp_path, verify="size") is None
    f.unlink()
    assert check_marker(m, task, tmp_path, verify="size") is None
    m.write_text('{"cut": ')  # torn
    assert check_marker(m, task, tmp_path) is None


def test_marker_checksums_xxh3_and_older_sha256_markers(tmp_path):
    """New markers record XXH3-128 (the value xxhash computes for those bytes); a marker an older run wrote with
    a bare SHA-256 is still verified with SHA-256, and ``mobjaverse verify`` reads both."""
    import hashlib

    import xxhash

    from mobjaverse.verify import verify_dataset

    f = tmp_path / "clips" / "task-00000-00000.parquet"
    f.parent.mkdir()
    f.write_bytes(bytes(range(256)) * 40)
    m = tmp_path / "_done" / "task-00000.json"
    content = write_marker(m, {"index": 0}, tmp_path, [f])
    assert content["outputs"][0]["digest"] == "xxh3_128:" + xxhash.xxh3_128(f.read_bytes()).hexdigest()
    old = {
        "task_id": {"index": 0},
        "files": [f.name],
        "outputs": [
            {"path": "clips/" + f.name, "size": f.stat().st_size, "sha256": hashlib.sha256(f.read_bytes()).hexdigest()}
        ],
    }
    m.write_text(json.dumps(old))
    assert check_marker(m, {"index": 0}, tmp_path, verify="checksum") is not None
    f.write_bytes(bytes(range(256)) * 39 + bytes(256))
    assert check_marker(m, {"index": 0}, tmp_path, verify="checksum") is None
    report = verify_dataset(tmp_path)  # not a Parquet file: damaged on reading, whatever the manifest says
    assert report.checked == 1 and not report.ok


def test_temporary_names_are_unique_per_attempt(tmp_path):
    final = tmp_path / "a.parquet"
    names = {tmp_name(final) for _ in range(100)}
    assert len(names) == 100 and all(n.name.startswith(".a.parquet.") and n.name.endswith(".tmp") for n in names)
    write_json_atomic(tmp_path / "x.json", {"a": 1})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_plan_is_checked(tmp_path):
    p = tmp_path / "plan.json"
    assert check_plan(p, {"files": ["a"], "n": (1, 2)}, "out") is False
    assert check_plan(p, {"files": ["a"], "n": [1, 2]}, "out") is True
    with pytest.raises(PlanMismatch, match="other inputs"):
        check_plan(p, {"files": ["b"]}, "out")


DRIVER = """
import sys, time
from mobjaverse.tasks import LocalExecutor

with LocalExecutor(2, inline=False, start_method=sys.argv[1]) as ex:
    for _ in ex.map_unordered(time.sleep, [60, 60]):
        pass
"""


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_pool_workers_die_with_their_parent(tmp_path, start_method):
    """Busy pool workers of a driver killed with SIGKILL (not its group) end at once, instead of living on."""
    script = tmp_path / "driver.py"
    script.write_text(textwrap.dedent(DRIVER))
    proc = subprocess.Popen(
        [sys.executable, str(script), start_method],
        cwd=REPO,
        start_new_session=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        t0 = time.monotonic()
        kids = []
        while len(kids) < 2 and time.monotonic() - t0 < 60:
            kids = [
                k
                for k in psutil.Process(proc.pid).children(recursive=True)
                if "resource_tracker" not in " ".join(k.cmdline())
            ]
            time.sleep(0.05)
        assert len(kids) >= 2, "the pool did not start"
        time.sleep(1.0)  # the workers are inside their 60 s task
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        _, alive = psutil.wait_procs(kids, timeout=5)
        assert not alive, f"workers outlived their parent: {[k.pid for k in alive]}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def test_ingest_same_bytes_on_every_executor(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(6):
        clip = synthetic.make_clip(i, num_joints=8, num_frames=20)
        write_gltf(clip, src / f"a{i}.glb", synthetic.make_asset(clip))
    (src / "bad.glb").write_bytes(b"not a glb")
    ingest([src], tmp_path / "inline", workers=0, task_size=2, progress=False)
    ingest([src], tmp_path / "pool", workers=2, task_size=2, progress=False)
    pytest.importorskip("distributed")
    s = ingest([src], tmp_path / "dask", workers=2, task_size=2, progress=False, scheduler="local")
    assert s.clips == 6 and s.failures and sum(s.failures.values()) == 1
    ref = data_files(tmp_path / "inline")
    assert ref and data_files(tmp_path / "pool") == ref and data_files(tmp_path / "dask") == ref

"""Every command that takes a dataset takes its URL too: through the commands (subprocess), against moto's S3
server on 127.0.0.1 (tests/s3_server.py)."""

from __future__ import annotations

import json

import pytest

from tests import s3_server
from tests.interface_helpers import run_python

s3 = s3_server.s3  # fixtures: a moto S3 server on 127.0.0.1, private caches
private_cache = s3_server.private_cache


@pytest.fixture(scope="module")
def remote(s3, curated_small, tmp_path_factory):
    """An ingest folder and a curated folder on the store: ``(ingest URL, curated URL, local curated folder)``."""
    from mobjaverse.synthetic.defects import make_dataset

    root = tmp_path_factory.mktemp("urls")
    make_dataset(root / "ingest", num_clips=4, num_joints=6, num_frames=16, seed=5)
    s3.put(str(root / "ingest") + "/", "mjv-in/cmd/ingest/", recursive=True)
    s3.put(str(curated_small) + "/", "mjv-in/cmd/curated/", recursive=True)
    s3.invalidate_cache()
    return "s3://mjv-in/cmd/ingest", "s3://mjv-in/cmd/curated", curated_small


def _mj(*args: str):
    return run_python(["-m", "mobjaverse.cli", *args])


def _ok(r):
    assert r.returncode == 0, (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    return r


def test_info_failures_and_report_read_a_url(remote, private_cache):
    ingest, curated, local = remote
    info = json.loads(_ok(_mj("info", curated, "--json")).stdout)
    assert info["clips"] == json.loads(_ok(_mj("info", str(local), "--json")).stdout)["clips"] > 0
    assert json.loads(_ok(_mj("failures", ingest, "--json")).stdout) == []
    assert _ok(_mj("failures", ingest)).stdout.strip() == f"no failures in {ingest}"
    rep = json.loads(_ok(run_python(["-m", "mobjaverse_pipelines", "report", curated, "--json"])).stdout)
    assert rep["clips"] == info["clips"]


def test_export_publish_browse_and_verify_read_a_url(remote, tmp_path, private_cache):
    _, curated, local = remote
    out = _ok(_mj("export", curated, "0", "--out", str(tmp_path / "rig.glb")))
    assert (tmp_path / "rig.glb").stat().st_size > 1000, out.stdout
    _ok(_mj("publish", curated, "--out", str(tmp_path / "pub"), "-q"))
    assert (tmp_path / "pub" / "README.md").is_file() and list((tmp_path / "pub" / "data").glob("train-*.parquet"))
    _ok(_mj("browse", curated, "--out", str(tmp_path / "site"), "--limit", "2", "--no-3d", "-q"))
    assert (tmp_path / "site" / "index.html").is_file()
    r = _ok(_mj("verify", curated))
    assert r.stdout.strip().endswith("ok")


def test_render_reads_a_url(remote, tmp_path, private_cache):
    pytest.importorskip("pyrender")
    _, curated, local = remote
    from mobjaverse.shards import ShardReader

    clip_id = next(iter(ShardReader(local, "clips").ids))
    args = ["--clips", clip_id, "--views", "1", "--frames", "1", "--size", "32", "--video", "none"]
    r = _mj("render", curated, "--out", str(tmp_path / "r"), *args, "-q")
    _ok(r)
    assert list((tmp_path / "r").glob("*/render.json"))


def test_curate_and_run_take_url_inputs(remote, s3, tmp_path, private_cache):
    ingest, _, _ = remote
    args = ["curate", "--input", ingest, "--output", "s3://mjv-out/cmd/cur", "--workers", "1", "-q"]
    r = _ok(run_python(["-m", "mobjaverse.cli", *args], cwd=tmp_path))
    assert "report: s3://mjv-out/cmd/cur/report/report.md" in r.stdout
    s3.invalidate_cache()
    assert s3.exists("mjv-out/cmd/cur/report/report.md")
    assert not list(tmp_path.glob("s3*"))  # no local folder named after the URL
    r = run_python(["-m", "mobjaverse_pipelines", "run", "--input", ingest, "--output", str(tmp_path / "cur"), "-q"])
    _ok(r)
    assert (tmp_path / "cur" / "report" / "report.md").is_file()


def test_a_url_that_holds_no_dataset_is_one_line(remote, private_cache):
    for args in (["info", "s3://mjv-in/cmd/nothing"], ["verify", "s3://mjv-in/cmd/nothing"]):
        r = _mj(*args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and "does not exist" in lines[0], r.stderr[-2000:]
    r = run_python(["-m", "mobjaverse_pipelines", "run", "--input", "s3://mjv-in/cmd/nothing", "--output", "x"])
    assert r.returncode == 2 and "s3://mjv-in/cmd/nothing does not exist" in r.stderr, r.stderr[-2000:]

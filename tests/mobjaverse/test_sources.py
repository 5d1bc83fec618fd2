"""Sources: Objaverse-XL candidates into a manifest, a resumable fetch with checksums from a local HTTP server
(127.0.0.1 only), and ingest --manifest carrying licences and sources; source_path relative to the input."""

from __future__ import annotations

import functools
import hashlib
import http.server
import json
import threading
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mobjaverse import synthetic
from mobjaverse.cli import main
from mobjaverse.ingest import ingest
from mobjaverse.shards import ShardReader
from mobjaverse.sources.manifest import read_manifest
from mobjaverse.sources.objaverse_xl import animation_hint
from mobjaverse.writers.gltf import write_gltf


@pytest.fixture
def http_root(tmp_path):
    """A folder served over HTTP on 127.0.0.1 (a free port) for the test's duration; yields (folder, base URL)."""
    root = tmp_path / "www"
    root.mkdir()

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(root)))
    t = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True)
    t.start()
    try:
        yield root, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def _glb(path: Path, i: int) -> str:
    clip = synthetic.make_clip(i, num_joints=6, num_frames=12)
    write_gltf(clip, path, synthetic.make_asset(clip))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _annotations(www: Path, base: str) -> Path:
    shas = [_glb(www / f"m{i}.glb", i) for i in range(4)]
    rows = [
        # served by the objaverse package's XL API (smithsonian: a plain download of fileIdentifier)
        {
            "fileIdentifier": f"{base}/m0.glb",
            "source": "smithsonian",
            "license": "CC0",
            "fileType": "glb",
            "sha256": shas[0],
            "metadata": "{}",
        },
        {
            "fileIdentifier": f"{base}/m1.glb",
            "source": "smithsonian",
            "license": "CC-BY-4.0",
            "fileType": "glb",
            "sha256": shas[1],
            "metadata": json.dumps({"animationCount": 2}),
        },
        # a direct URL: fsspec
        {
            "fileIdentifier": f"{base}/m2.glb",
            "source": "web",
            "license": "CC-BY-SA-4.0",
            "fileType": "glb",
            "sha256": shas[2],
            "metadata": json.dumps({"isAnimated": True}),
        },
        {
            "fileIdentifier": f"{base}/m3.glb",
            "source": "web",
            "license": "CC0",
            "fileType": "glb",
            "sha256": "0" * 64,
            "metadata": "{}",
        },  # the server has other bytes: checksum_mismatch
        {
            "fileIdentifier": f"{base}/gone.glb",
            "source": "web",
            "license": "CC0",
            "fileType": "glb",
            "sha256": "1" * 64,
            "metadata": "{}",
        },  # 404: missing
        {
            "fileIdentifier": f"{base}/still.glb",
            "source": "web",
            "license": "CC0",
            "fileType": "glb",
            "sha256": "2" * 64,
            "metadata": json.dumps({"animationCount": 0}),
        },  # left out: not animated
        {
            "fileIdentifier": f"{base}/x.stl",
            "source": "thingiverse",
            "license": "CC0",
            "fileType": "stl",
            "sha256": "3" * 64,
            "metadata": "{}",
        },  # left out: format
    ]
    p = www / "annotations.parquet"
    pq.write_table(pa.Table.from_pylist(rows), p)
    return p


def test_animation_hints():
    assert animation_hint('{"animationCount": 3}') is True
    assert animation_hint({"AnimationCount": 0}) is False
    assert animation_hint({"isAnimated": "false"}) is False
    assert animation_hint("{}") is None and animation_hint("not json") is None


def test_sources_fetch_ingest(tmp_path, http_root, capsys):
    pytest.importorskip("aiohttp")
    www, base = http_root
    _annotations(www, base)
    manifest = tmp_path / "candidates.parquet"
    assert (
        main(["sources", "objaverse-xl", "--annotations", f"{base}/annotations.parquet", "--out", str(manifest)]) == 0
    )
    assert "5 candidates of 7" in capsys.readouterr().out
    rows = read_manifest(manifest)
    assert [r["path"].rsplit("/", 1)[1] for r in rows] == ["m0.glb", "m1.glb", "m2.glb", "m3.glb", "gone.glb"]
    assert [r["animated"] for r in rows] == [None, True, True, None, None]

    raw = tmp_path / "raw"
    assert main(["fetch", str(manifest), "--out", str(raw), "--workers", "2", "-q"]) == 0
    got = {Path(r["source_url"]).name: r for r in read_manifest(raw / "manifest.parquet")}
    assert {k: r["fetch_status"] for k, r in got.items()} == {
        "m0.glb": "ok",
        "m1.glb": "ok",
        "m2.glb": "ok",
        "m3.glb": "checksum_mismatch",
        "gone.glb": "missing",
    }
    for name in ("m0.glb", "m1.glb", "m2.glb"):
        f = raw / got[name]["path"]
        assert hashlib.sha256(f.read_bytes()).hexdigest() == got[name]["sha256"] == f.stem
    assert not [p for p in raw.rglob(".*") if p.is_file()]
    # resumable: a rerun fetches nothing that is already there and intact, and replaces a damaged file
    before = {p.name: p.stat().st_mtime_ns for p in (raw / "files").iterdir()}
    damaged = raw / got["m1.glb"]["path"]
    damaged.write_bytes(b"cut short")
    assert main(["fetch", str(manifest), "--out", str(raw), "-q"]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in (raw / "files").iterdir()}
    assert {k for k in after if after[k] != before.get(k)} == {damaged.name}
    assert hashlib.sha256(damaged.read_bytes()).hexdigest() == damaged.stem

    out = tmp_path / "data"
    assert main(["ingest", "--manifest", str(raw / "manifest.parquet"), "--out", str(out), "-q"]) == 0
    clips = list(ShardReader(out))
    assert len(clips) == 3
    by_licence = {c["licence"]: c for c in clips}
    assert set(by_licence) == {"CC0", "CC-BY-4.0", "CC-BY-SA-4.0"}
    for c in clips:
        meta = json.loads(c["meta_json"])
        assert meta["source"]["url"].startswith(base) and c["source_path"].startswith("files/")
    assert json.loads(by_licence["CC-BY-4.0"]["meta_json"])["source"]["name"] == "smithsonian"


def test_source_path_is_relative_to_the_input_root(tmp_path):
    (tmp_path / "in" / "sub").mkdir(parents=True)
    _glb(tmp_path / "in" / "sub" / "a.glb", 0)
    _glb(tmp_path / "in" / "b.glb", 1)
    (tmp_path / "in" / "sub" / "bad.glb").write_bytes(b"nope")
    ingest([tmp_path / "in"], tmp_path / "o", workers=0, progress=False)
    assert sorted(r["source_path"] for r in ShardReader(tmp_path / "o")) == ["b.glb", "sub/a.glb"]
    assert [r["source_path"] for r in ShardReader(tmp_path / "o", "failures")] == ["sub/bad.glb"]
    ingest([tmp_path / "in" / "b.glb"], tmp_path / "one", workers=0, progress=False)
    assert [r["source_path"] for r in ShardReader(tmp_path / "one")] == ["b.glb"]


def _gltf_manifest(www: Path, base: str, path: Path) -> Path:
    """A manifest over the HTTP server: a .gltf with an external .bin and .png, one whose buffer URI escapes its
    folder, one whose .bin the server lacks, and a plain GLB."""
    from mobjaverse.sources.manifest import write_manifest
    from tests.mobjaverse.test_remote_gltf import _external

    _external(www / "good", "a.gltf", "data/a%20buf.bin", 0)  # percent-encoded, in a subfolder; tex/skin.png
    _external(www / "esc", "esc.gltf", "../outside.bin", 1, image=None)
    (www / "outside.bin").write_bytes(b"\0" * 4096)  # what the escape would reach
    _external(www / "gone", "g.gltf", "g.bin", 2, image=None)
    (www / "gone" / "g.bin").unlink()
    sha = {
        n: _glb(www / "m.glb", 3) if n == "m.glb" else hashlib.sha256((www / n).read_bytes()).hexdigest()
        for n in ("good/a.gltf", "esc/esc.gltf", "gone/g.gltf", "m.glb")
    }
    write_manifest(
        path,
        [
            {"path": f"{base}/{n}", "sha256": s, "licence": "CC0", "source": "web", "file_type": n.rsplit(".", 1)[1]}
            for n, s in sha.items()
        ],
    )
    return path


def _by_name(manifest: Path) -> dict[str, dict]:
    return {(r["source_url"] or r["path"]).rsplit("/", 1)[1]: r for r in read_manifest(manifest)}


def test_fetch_gltf_with_its_buffers_and_images(tmp_path, http_root):
    """fetch places a .gltf's external .bin and .png beside it, so RAW ingests to the clips of a direct ingest; a
    document whose URI escapes is refused (nothing of it kept), one whose .bin is gone is missing, the rest is
    fetched; a rerun trusts the recorded digests and repairs a damaged reference."""
    pytest.importorskip("aiohttp")
    from mobjaverse.readers.base import Limits
    from mobjaverse.sources.fetch import fetch
    from tests.mobjaverse.test_remote_gltf import PNG, _clips

    www, base = http_root
    manifest = _gltf_manifest(www, base, tmp_path / "m.parquet")
    raw = tmp_path / "raw"
    assert fetch(manifest, raw, workers=2, progress=False) == {"ok": 2, "refused": 1, "missing": 1}
    got = _by_name(raw / "manifest.parquet")
    assert {k: r["fetch_status"] for k, r in got.items()} == {
        "a.gltf": "ok",
        "esc.gltf": "refused",
        "g.gltf": "missing",
        "m.glb": "ok",
    }
    assert "uri_escape" in got["esc.gltf"]["fetch_message"] and "../outside.bin" in got["esc.gltf"]["fetch_message"]
    assert "missing_file" in got["g.gltf"]["fetch_message"] and "'g.bin'" in got["g.gltf"]["fetch_message"]
    doc = raw / got["a.gltf"]["path"]
    key = got["a.gltf"]["sha256"]
    assert doc == raw / "files" / key / "asset" / f"{key}.gltf"
    assert (doc.parent / "data" / "a buf.bin").read_bytes() == (www / "good" / "data" / "a buf.bin").read_bytes()
    assert (doc.parent / "tex" / "skin.png").read_bytes() == PNG
    record = json.loads((raw / "files" / key / "references.json").read_text())
    want = [(p, hashlib.sha256((doc.parent / p).read_bytes()).hexdigest()) for p in ("data/a buf.bin", "tex/skin.png")]
    assert [(f["path"], f["sha256"]) for f in record["files"]] == want
    assert got["m.glb"]["path"] == f"files/{got['m.glb']['sha256']}.glb"  # a file without references stays flat
    files = sorted(p.relative_to(raw / "files").as_posix() for p in (raw / "files").rglob("*") if p.is_file())
    assert not [f for f in files if "outside" in f or "esc" in f or f.startswith(".")]  # refused: nothing kept
    assert len(files) == 5  # the good folder (document, two references, record) and the GLB

    direct = ingest([www / "good" / "a.gltf", www / "m.glb"], tmp_path / "direct", workers=0, progress=False)
    via = ingest([], tmp_path / "via", workers=0, progress=False, manifest=raw / "manifest.parquet")
    assert direct.clips == via.clips == 2 and not sum(via.failures.values())
    assert _clips(tmp_path / "via") == _clips(tmp_path / "direct")

    # resumable: nothing is fetched again while intact; a damaged reference makes its document fetched again
    stamp = {f: (raw / "files" / f).stat().st_mtime_ns for f in files}
    assert fetch(manifest, raw, progress=False)["ok"] == 2
    assert {f: (raw / "files" / f).stat().st_mtime_ns for f in files} == stamp
    (doc.parent / "tex" / "skin.png").write_bytes(b"cut")
    assert fetch(manifest, raw, progress=False)["ok"] == 2
    assert (doc.parent / "tex" / "skin.png").read_bytes() == PNG

    # the size limit on a reference, as ingest applies it, and on a document alone: those are refused
    small = Limits(max_file_bytes=(www / "good" / "data" / "a buf.bin").stat().st_size - 1)
    assert (www / "m.glb").stat().st_size > small.max_file_bytes
    counts = fetch(manifest, tmp_path / "raw2", progress=False, limits=small)
    assert counts["ok"] == 0 and counts["refused"] == 3
    msg = {k: r["fetch_message"] for k, r in _by_name(tmp_path / "raw2" / "manifest.parquet").items()}
    assert msg["a.gltf"].startswith("too_large") and "a%20buf.bin" in msg["a.gltf"]
    assert msg["m.glb"].startswith("too_large")

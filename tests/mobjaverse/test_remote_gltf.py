"""A remote glTF's external buffers and images are fetched from beside it (moto's S3 server on 127.0.0.1), under
the rules of a local read: no ``..`` escape, no absolute or other-scheme URI, size and count limits."""

from __future__ import annotations

import base64
import json
import shutil
from pathlib import Path
from urllib.parse import unquote

import pytest

from mobjaverse import synthetic
from mobjaverse.ingest import ingest
from mobjaverse.readers.base import IngestError, Limits
from mobjaverse.remote_input import MAX_REFERENCES, fetch_input
from mobjaverse.writers.gltf import write_gltf
from tests import s3_server
from tests.conftest import ASSETS

s3 = s3_server.s3  # fixtures: a moto S3 server on 127.0.0.1, private caches
private_cache = s3_server.private_cache

PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8DwHwAFBQIAX8jx0gAAAABJRU5ErkJggg=="
)  # a 1x1 image


def _external(folder: Path, name: str, bin_uri: str, seed: int = 0, image: str | None = "tex/skin.png") -> Path:
    """A .gltf whose buffer lives in the file ``bin_uri`` (relative to it), with an image file beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    clip = synthetic.make_clip(seed, num_joints=6, num_frames=12)
    p = write_gltf(clip, folder / name, synthetic.make_asset(clip))
    doc = json.loads(p.read_text())
    data = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    doc["buffers"][0]["uri"] = bin_uri
    target = (folder / unquote(bin_uri)).resolve()
    if ":" not in bin_uri and folder.resolve() in target.parents:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    if image:
        doc.setdefault("images", []).append({"uri": image, "mimeType": "image/png"})
        (folder / image).parent.mkdir(parents=True, exist_ok=True)
        (folder / image).write_bytes(PNG)
    p.write_text(json.dumps(doc))
    return p


def _clips(root) -> list[tuple]:
    from mobjaverse.shards import read_columns

    t = read_columns(root, "clips", ["clip_id", "num_frames", "num_joints", "rotations", "offsets", "rest_positions"])
    return sorted(tuple(map(str, r.values())) for r in t.to_pylist())


def _failures(root) -> dict[str, str]:
    from mobjaverse.shards import read_columns

    t = read_columns(root, "failures", ["source_path", "reason"]).to_pylist()
    return {r["source_path"].rsplit("/", 1)[-1]: r["reason"] for r in t}


def test_remote_gltf_reads_its_bin_and_image(tmp_path, s3, private_cache):
    src = tmp_path / "in"
    _external(src, "a.gltf", "a.bin", 0)
    _external(src, "b.gltf", "data/b%20buf.bin", 1, image=None)  # percent-encoded, in a subfolder
    s3.put(str(src) + "/", "mjv-in/ext/", recursive=True)
    with fetch_input("s3://mjv-in/ext/a.gltf") as local:
        assert (local.parent / "a.bin").read_bytes() == (src / "a.bin").read_bytes()
        assert (local.parent / "tex" / "skin.png").read_bytes() == PNG
        folder = local.parent
    assert not folder.exists()  # the download is removed after the read
    assert not sum(ingest([src], tmp_path / "local", workers=0, task_size=4, progress=False).failures.values())
    s = ingest(["s3://mjv-in/ext"], tmp_path / "remote", workers=0, task_size=4, progress=False)
    assert s.clips == 2 and not sum(s.failures.values()), _failures(tmp_path / "remote")
    assert _clips(tmp_path / "remote") == _clips(tmp_path / "local")


@pytest.mark.parametrize(
    "uri",
    [
        "../outside.bin",
        "sub/../../outside.bin",
        "/mjv-in/outside.bin",
        "s3://mjv-in/outside.bin",
        "file:///etc/passwd",
    ],
)
def test_remote_gltf_reference_outside_its_folder_is_never_fetched(tmp_path, s3, private_cache, uri):
    src = tmp_path / "in"
    _external(src, "esc.gltf", uri, image=None)
    s3.pipe("mjv-in/outside.bin", b"\0" * 4096)  # what an escape would reach
    s3.put(str(src / "esc.gltf"), "mjv-in/esc/esc.gltf")
    with fetch_input("s3://mjv-in/esc/esc.gltf") as local:
        assert [p.name for p in local.parent.parent.rglob("*") if p.is_file()] == ["esc.gltf"]
    s = ingest(["s3://mjv-in/esc/esc.gltf"], tmp_path / "o", workers=0, progress=False)
    assert s.clips == 0 and _failures(tmp_path / "o") == {"esc.gltf": "uri_escape"}


def test_remote_gltf_missing_or_too_large_reference(tmp_path, s3, private_cache):
    src = tmp_path / "in"
    big = _external(src / "big", "big.gltf", "big.bin", image=None)
    _external(src / "gone", "gone.gltf", "gone.bin", image=None)
    _external(src / "gone", "dir.gltf", "sub", image=None)  # names a folder on the store
    s3.put(str(src) + "/", "mjv-in/lim/", recursive=True)
    s3.rm("mjv-in/lim/gone/gone.bin")
    s3.rm("mjv-in/lim/gone/sub")
    s3.pipe("mjv-in/lim/gone/sub/x.bin", b"\0" * 64)
    s = ingest(["s3://mjv-in/lim/gone"], tmp_path / "o", workers=0, progress=False)
    assert _failures(tmp_path / "o") == {"gone.gltf": "missing_file", "dir.gltf": "missing_file"}
    size = (src / "big" / "big.bin").stat().st_size
    doc = big.stat().st_size
    with pytest.raises(IngestError, match="referenced file 'big.bin'") as e:  # one file over the limit
        with fetch_input("s3://mjv-in/lim/big/big.gltf", Limits(max_file_bytes=size - 1)):
            pass
    assert e.value.reason == "too_large" and e.value.path == "s3://mjv-in/lim/big/big.gltf"
    with pytest.raises(IngestError, match="the file and its references"):  # each fits, both do not
        with fetch_input("s3://mjv-in/lim/big/big.gltf", Limits(max_file_bytes=max(size, doc) + 1)):
            pass
    with pytest.raises(IngestError, match="the file: .* exceed"):
        with fetch_input("s3://mjv-in/lim/big/big.gltf", Limits(max_file_bytes=doc - 1)):
            pass
    many = json.loads(big.read_text())
    many["images"] = [{"uri": f"i{k}.png"} for k in range(MAX_REFERENCES + 1)]
    s3.pipe("mjv-in/lim/many.gltf", json.dumps(many).encode())
    with pytest.raises(IngestError, match="referenced files exceed"):
        with fetch_input("s3://mjv-in/lim/many.gltf"):
            pass
    assert s.clips == 0


def test_real_gltf_with_external_bin_from_s3(tmp_path, s3, private_cache):
    """The shared assets' Blender-exported .gltf files with a .bin beside them: the rows of a local ingest."""
    names = [p.name for p in sorted((ASSETS / "blend").glob("*.gltf")) if p.with_suffix(".bin").is_file()]
    if not names:
        pytest.skip(f"no .gltf with an external .bin under {ASSETS / 'blend'}")
    src = tmp_path / "in"
    src.mkdir()
    for n in names:
        for f in (n, n.replace(".gltf", ".bin")):
            shutil.copy(ASSETS / "blend" / f, src / f)
    s3.put(str(src) + "/", "mjv-in/real/", recursive=True)
    local = ingest([src], tmp_path / "local", workers=0, progress=False)
    remote = ingest(["s3://mjv-in/real"], tmp_path / "remote", workers=0, progress=False)
    assert remote.clips == local.clips > 0 and remote.failures == local.failures
    assert _clips(tmp_path / "remote") == _clips(tmp_path / "local")

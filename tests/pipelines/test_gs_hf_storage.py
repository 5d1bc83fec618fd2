"""gs:// and hf:// end to end, against local servers on 127.0.0.1 (a GCS emulator, a fake Hugging Face Hub):
ingest from the URL to the URL, the ShardReader and the torch Dataset on it, curation from it to it; each gives
the tables of a local run. Skipped when gcsfs (and the emulator) or huggingface_hub is absent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mobjaverse import synthetic
from mobjaverse.ingest import ingest as run_ingest
from mobjaverse.shards import ShardReader
from mobjaverse.writers.gltf import write_gltf
from mobjaverse_pipelines import LocalExecutor, Pipeline
from mobjaverse_schemas import layout
from tests import object_stores, s3_server
from tests.kill_storm import data_files

gcs = object_stores.gcs  # fixtures: the GCS emulator, the fake Hub, private caches
hf_hub = object_stores.hf_hub
private_cache = s3_server.private_cache


class Store:
    """One object store under test: URLs for a prefix, and uploads / downloads that bypass our code."""

    def __init__(self, request, kind: str):
        self.kind = kind
        if kind == "gs":
            self.fs = request.getfixturevalue("gcs")
        else:
            self.hub = request.getfixturevalue("hf_hub")

    def url(self, where: str, name: str) -> str:
        return f"gs://mjv-{where}/{name}" if self.kind == "gs" else f"hf://datasets/me/{where}/{name}"

    def upload(self, folder: Path, name: str) -> str:
        if self.kind == "gs":
            self.fs.put(str(folder) + "/", f"mjv-in/{name}/", recursive=True)
        else:
            for f in folder.rglob("*"):
                if f.is_file():
                    self.hub.files["me/in"][f"{name}/{f.relative_to(folder).as_posix()}"] = f.read_bytes()
        return self.url("in", name)

    def download(self, name: str, target: Path) -> Path:
        if self.kind == "gs":
            self.fs.invalidate_cache()
            self.fs.get(f"mjv-out/{name}/", str(target) + "/", recursive=True)
        else:
            for path, data in self.hub.files["me/out"].items():
                if path.startswith(name + "/"):
                    (target / path[len(name) + 1 :]).parent.mkdir(parents=True, exist_ok=True)
                    (target / path[len(name) + 1 :]).write_bytes(data)
        return target

    def names(self, name: str) -> list[str]:
        if self.kind == "gs":
            self.fs.invalidate_cache()
            return sorted(p[len(f"mjv-out/{name}/") :] for p in self.fs.find(f"mjv-out/{name}"))
        return sorted(p[len(name) + 1 :] for p in self.hub.files["me/out"] if p.startswith(name + "/"))


@pytest.fixture(params=["gs", "hf"])
def store(request, private_cache) -> Store:
    return Store(request, request.param)


def _inputs(root: Path) -> None:
    """Four GLBs, a .gltf whose buffer is a .bin beside it, and a broken file."""
    root.mkdir(parents=True)
    for i in range(4):
        clip = synthetic.make_clip(i, num_joints=8, num_frames=16)
        write_gltf(clip, root / f"a{i:02d}.glb", synthetic.make_asset(clip))
    clip = synthetic.make_clip(9, num_joints=6, num_frames=12)
    p = write_gltf(clip, root / "ext.gltf", synthetic.make_asset(clip))
    doc = json.loads(p.read_text())
    import base64

    (root / "ext.bin").write_bytes(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))
    doc["buffers"][0]["uri"] = "ext.bin"
    p.write_text(json.dumps(doc))
    (root / "bad.glb").write_bytes(b"glTF truncated")


def _rows(root, table: str) -> list:
    from mobjaverse.shards import read_columns
    from mobjaverse_schemas import SCHEMAS

    rows = read_columns(root, table, SCHEMAS[table].names).to_pylist()
    return sorted((tuple((k, v) for k, v in r.items() if k not in ("source_path", "log_path")) for r in rows), key=str)


def test_ingest_from_and_to_the_url(tmp_path, store):
    src = tmp_path / "in"
    _inputs(src)
    url_in, url_out = store.upload(src, "raw"), store.url("out", "ingested")
    local = run_ingest([src], tmp_path / "local", workers=0, task_size=2, progress=False)
    s = run_ingest([url_in], url_out, workers=2, task_size=2, progress=False)
    assert s.clips == local.clips == 5 and s.failures == local.failures and sum(s.failures.values()) == 1
    for t in ("clips", "assets", "failures"):
        assert _rows(url_out, t) == _rows(tmp_path / "local", t), t
    from mobjaverse.shards import read_columns

    paths = set(read_columns(url_out, "clips", ["source_path"]).column("source_path").to_pylist())
    assert paths == {f"{url_in}/a{i:02d}.glb" for i in range(4)} | {f"{url_in}/ext.gltf"}
    # the reader and the torch Dataset on the URL, served from a private local cache
    r = ShardReader(url_out)
    assert len(r) == 5 and r.memory_mapped and str(r.cache_dir).startswith(str(tmp_path / "cache"))
    from mobjaverse.torch_data import ClipWindowDataset

    ds = ClipWindowDataset(url_out, window=8)
    assert len(ds) == 5 and ds[0]["rotations"].shape[0] == 8
    # a rerun finds every task complete on the store
    again = run_ingest([url_in], url_out, workers=0, task_size=2, progress=False)
    assert again.tasks_skipped == 3 and again.clips == 5
    assert [n for n in store.names("ingested") if n.startswith(f"{layout.INGEST_STAGE_DIR}/{layout.DONE_DIR}/")]


def test_curate_from_and_to_the_url(tmp_path, ingest, store):
    """Curation reads its input from the URL and writes its output there: the tables of a local run."""
    import shutil

    p = Pipeline.from_dict({"rows_per_task": 8, "skip": ["vlm_filter", "bind_textures", "render"]})
    p.run(ingest[0], tmp_path / "local", LocalExecutor(1), progress=False)
    url_in, url_out = store.upload(ingest[0], "ingest"), store.url("out", "curated")
    p.run(url_in, url_out, LocalExecutor(2), progress=False)
    back = store.download("curated", tmp_path / "back")
    assert data_files(back, timed=False) == data_files(tmp_path / "local", timed=False)
    assert (back / "report" / "report.md").exists() and (back / "clips").is_dir()
    assert len(ShardReader(url_out)) == len(ShardReader(tmp_path / "local"))
    before = store.names("curated")
    shutil.rmtree(tmp_path / "cache")  # a rerun from an empty staging folder finds everything complete
    p.run(url_in, url_out, LocalExecutor(1), progress=False)
    assert store.names("curated") == before

"""bind_textures: quality checks, the procedural and HTTP binders, the stage, and the render stage drawing it."""

from __future__ import annotations

import base64
import io
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from PIL import Image

from mobjaverse import synthetic
from mobjaverse.data import Asset, Mesh, TextureRef
from mobjaverse.shards import ShardReader, shard_files
from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import LocalExecutor, Pipeline
from mobjaverse_pipelines.textures import HttpBinder, ProceduralBinder, make_binder, part_palette, texture_problem


def png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def textured(asset: Asset, data: bytes | None, uvs=True) -> Asset:
    n = len(asset.mesh.vertices)
    uv = np.random.default_rng(0).random((n, 2)).astype(np.float32) if uvs else None
    tex = () if data is None else (TextureRef(data=data, mime="image/png"),)
    mesh = Mesh(asset.mesh.vertices, asset.mesh.faces, uv, tex)
    return Asset(asset.asset_id, asset.skeleton, asset.provenance, mesh, asset.skin)


@pytest.fixture(scope="module")
def base_asset():
    return synthetic.make_asset(synthetic.make_clip(2, num_joints=8, num_frames=10, seed=1))


def test_texture_problems(base_asset):
    rng = np.random.default_rng(1)
    noisy = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    assert texture_problem(textured(base_asset, None)) == "no_texture"
    assert texture_problem(textured(base_asset, png(noisy), uvs=False)) == "no_uvs"
    assert texture_problem(textured(base_asset, b"\x89PNG broken")) == "texture_unreadable"
    assert texture_problem(textured(base_asset, png(noisy[:16, :16]))) == "texture_small"
    assert texture_problem(textured(base_asset, png(np.full((128, 128, 3), 90, np.uint8)))) == "texture_flat"
    assert texture_problem(textured(base_asset, png(noisy))) == "ok"
    bare = Asset("a", base_asset.skeleton, base_asset.provenance)
    assert texture_problem(bare) is None


def test_procedural_binder_colours_each_part(base_asset):
    b = ProceduralBinder().bind(base_asset)
    img = np.asarray(Image.open(io.BytesIO(b.png)).convert("RGB"))
    h, w = img.shape[:2]
    assert b.uv_origin == "bottom_left" and b.uvs.shape == (len(base_asset.mesh.vertices), 2)
    px = np.floor(b.uvs[:, 0] * w).astype(int), np.floor((1 - b.uvs[:, 1]) * h).astype(int)
    sampled = img[px[1], px[0]]
    skin = base_asset.skin
    part = skin.joints[np.arange(len(skin.joints)), np.argmax(skin.weights, axis=1)]
    assert np.array_equal(sampled, part_palette(base_asset.skeleton.num_joints)[part])
    assert len(np.unique(part)) > 3


class FakeTextureService:
    """127.0.0.1 only; answers each POST from a script of actions (``500``, ``ok``, ``bad``)."""

    def __init__(self, actions):
        self.actions, self.bodies, self.auth = list(actions), [], []
        fake = self

        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                fake.bodies.append(body)
                fake.auth.append(self.headers.get("Authorization"))
                act = fake.actions.pop(0) if fake.actions else "ok"
                if act == "500":
                    self.send_response(500)
                    self.end_headers()
                    return
                n = body["mesh"]["num_vertices"]
                uvs = np.tile([[0.25, 0.75]], (n, 1)).astype("<f4")
                img = np.zeros((32, 32, 3), np.uint8)
                img[:16, :16] = (10, 200, 10)  # the top-left quarter green: where (0.25, 0.75) from the bottom lands
                reply = {
                    "texture_png": base64.b64encode(png(img)).decode(),
                    "uv_origin": "bottom_left",
                    "uvs": base64.b64encode(uvs.tobytes()).decode(),
                    "model": "fake-tex-1",
                }
                if act == "bad":
                    reply["uvs"] = "not base64!"
                data = json.dumps(reply).encode()
                self.send_response(200)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/texture"

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def test_http_binder_against_a_local_fake(base_asset, monkeypatch):
    monkeypatch.setenv("FAKE_TEX_KEY", "tk")
    svc = FakeTextureService(["500", "ok", "bad"])
    try:
        binder = HttpBinder(svc.url, model="m", api_key_env="FAKE_TEX_KEY", timeout_s=5, backoff_s=0.01)
        views = [np.zeros((16, 16, 3), np.uint8)] * 2
        b = binder.bind(base_asset, views)
        assert b.model == "fake-tex-1" and b.binder == "http" and np.allclose(b.uvs, [0.25, 0.75])
        body = svc.bodies[-1]
        assert len(body["views"]) == 2 and body["model"] == "m" and svc.auth[-1] == "Bearer tk"
        v = np.frombuffer(base64.b64decode(body["mesh"]["vertices"]), "<f4").reshape(-1, 3)
        assert np.array_equal(v, base_asset.mesh.vertices)
        with pytest.raises(ValueError, match="schema"):
            binder.bind(base_asset, views)
    finally:
        svc.close()
    with pytest.raises(ValueError):
        make_binder("nope")


def test_bind_textures_and_render_stages(tmp_path):
    src = tmp_path / "ingest"
    ids = sorted(make_dataset(src, num_clips=4, num_joints=8, num_frames=10, seed=3, defects=False))
    before = {p.name: p.read_bytes() for p in (src / "assets").iterdir()}
    cfg = {
        "rows_per_task": 2,
        "stages": [
            {"stage": "bind_textures"},
            {"stage": "render", "views": 2, "frames": 3, "size": 64, "video": "gif"},
            {"stage": "stats", "plots": False},
        ],
    }
    out = tmp_path / "cur"
    Pipeline.from_dict(cfg).run(src, out, LocalExecutor(1), progress=False)
    assert {p.name: p.read_bytes() for p in (src / "assets").iterdir()} == before  # never changed in place
    assets = ShardReader(out, "assets")  # the bound table is the curated folder's
    assert len(assets) == 4
    for aid in assets.ids:
        a = assets.asset(aid)
        tb = a.meta["texture_binding"]
        assert tb["binder"] == "procedural" and tb["problem"] == "no_texture" and tb["created_at"]
        assert a.meta["uv_origin"] == "bottom_left" and texture_problem(a) in ("ok", "texture_small")
    clips = ShardReader(out, "clips")
    for cid in ids:
        c = clips.clip(cid)
        assert c.meta["texture_binding"]["binder"] == "procedural"
        folder = out / c.meta["preview"]
        info = json.loads((folder / "render.json").read_text())
        assert info["textured"] and (folder / "contact_sheet.png").is_file() and (folder / "preview.gif").is_file()
        sheet = np.asarray(Image.open(folder / "contact_sheet.png").convert("RGB")).reshape(-1, 3).astype(int)
        colourful = sheet[(sheet.max(1) - sheet.min(1)) > 60]
        assert len(colourful) > 30  # per-part colours, not clay grey
    import pyarrow.parquet as pq

    dec = [
        r for f in shard_files(out, "decisions") for r in pq.read_table(f).to_pylist() if r["stage"] == "bind_textures"
    ]
    assert sorted(d["item_id"] for d in dec) == ids and {d["reason"] for d in dec} == {"texture_bound"}
    from mobjaverse.render import RenderOptions
    from mobjaverse.render.batch import render_dataset

    again = render_dataset(out, tmp_path / "cli", ids[:1], RenderOptions(views=1, frames=1, size=48), video=None)
    assert again.rendered == ids[:1]  # `mobjaverse render CURATED` finds the bound textures by itself
    assert json.loads((tmp_path / "cli" / ids[0].replace("/", "__") / "render.json").read_text())["textured"]
    md = (out / "report" / "report.md").read_text()
    assert "Contact sheets per category" in md and (out / "report" / "sheets").is_dir()
    assert any((out / "report" / "sheets").glob("*.png"))

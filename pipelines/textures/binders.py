"""Texture binders behind one interface: an asset (mesh, skin) and views of it in, a texture and UVs out.

* ``procedural`` (:class:`ProceduralBinder`, the default, offline): one colour per body part, the part
  being each vertex's most-weighted joint; the colours sit in a small palette image (one cell per joint,
  hues spread by the golden angle, so neighbouring joints differ) and each vertex's UV is the centre of
  its part's cell. Triangles that span two parts blend through the palette between the two cells.
* ``http`` (:class:`HttpBinder`): a texture-generation service. ``POST endpoint`` with JSON
  ``{"model", "mesh": {"vertices", "faces"} (base64 little-endian float32 / int32), "views": [PNG base64]}``;
  the reply is ``{"texture_png": base64, "uvs": base64 float32 (N, 2), "uv_origin": "bottom_left" |
  "top_left", "model": ...}``. Endpoint, model, the environment variable of the key, the timeout and
  retries come from the config.

A :class:`Binding` carries the provenance the stage records (binder, model, time).
"""

from __future__ import annotations

import base64
import colorsys
import io
import json
import logging
import os
import time
import urllib.error
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mobjaverse.data import Asset

from .. import http_post
from ..http_post import json_headers

log = logging.getLogger(__name__)

MAX_REPLY_BYTES = 64 << 20


@dataclass
class Binding:
    """A new texture for an asset: PNG bytes, per-vertex ``uvs (N, 2)`` and where their origin is."""

    png: bytes
    uvs: np.ndarray
    uv_origin: str
    binder: str
    model: str
    created_at: float = field(default_factory=time.time)
    meta: dict[str, Any] = field(default_factory=dict)


class TextureBinder:
    name = "binder"
    model = ""

    def bind(self, asset: Asset, views: list[np.ndarray]) -> Binding:
        raise NotImplementedError


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def part_palette(num_joints: int, saturation: float = 0.55, value: float = 0.9) -> np.ndarray:
    """``(J, 3)`` uint8 colours, joint ``j`` at hue ``j * golden angle``."""
    golden = 0.618033988749895
    cols = [colorsys.hsv_to_rgb((0.08 + j * golden) % 1.0, saturation, value) for j in range(num_joints)]
    return (np.asarray(cols).reshape(-1, 3) * 255 + 0.5).astype(np.uint8)


class ProceduralBinder(TextureBinder):
    """Per-part colours from the skin weights (see the module docstring)."""

    name = "procedural"
    model = "part_colours_v1"

    def __init__(self, cell: int = 4, saturation: float = 0.55, value: float = 0.9):
        self.cell, self.saturation, self.value = cell, saturation, value

    def bind(self, asset: Asset, views: list[np.ndarray] | None = None) -> Binding:
        mesh, skin = asset.mesh, asset.skin
        if mesh is None:
            raise ValueError(f"{asset.asset_id}: no mesh to texture")
        j = asset.skeleton.num_joints
        n = len(mesh.vertices)
        if skin is not None:
            part = skin.joints[np.arange(n), np.argmax(skin.weights, axis=1)]
        else:
            part = np.zeros(n, np.int64)
        side = int(np.ceil(np.sqrt(j)))
        pal = part_palette(j, self.saturation, self.value)
        img = np.zeros((side * self.cell, side * self.cell, 3), np.uint8)
        for k in range(j):
            r, c = divmod(k, side)
            img[r * self.cell : (r + 1) * self.cell, c * self.cell : (c + 1) * self.cell] = pal[k]
        r, c = np.divmod(part, side)
        # UVs with the origin at the bottom left: row r of the image (from the top) is v = 1 - (r + 0.5) / side
        uvs = np.stack([(c + 0.5) / side, 1.0 - (r + 0.5) / side], axis=1).astype(np.float32)
        return Binding(_png(img), uvs, "bottom_left", self.name, self.model, meta={"parts": int(len(set(part)))})


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


class HttpBinder(TextureBinder):
    """A texture-generation service over HTTP (see the module docstring)."""

    name = "http"

    def __init__(
        self,
        endpoint: str,
        model: str = "default",
        api_key_env: str | None = None,
        timeout_s: float = 120.0,
        max_retries: int = 2,
        backoff_s: float = 1.0,
    ):
        self.endpoint, self.model = endpoint, model
        self.api_key = os.environ.get(api_key_env) if api_key_env else None
        self.timeout_s, self.max_retries, self.backoff_s = timeout_s, max_retries, backoff_s

    def bind(self, asset: Asset, views: list[np.ndarray]) -> Binding:
        mesh = asset.mesh
        if mesh is None:
            raise ValueError(f"{asset.asset_id}: no mesh to texture")
        body = {
            "model": self.model,
            "asset_id": asset.asset_id,
            "mesh": {
                "vertices": _b64(mesh.vertices, "<f4"),
                "faces": _b64(mesh.faces, "<i4"),
                "num_vertices": len(mesh.vertices),
                "num_faces": len(mesh.faces),
            },
            "views": [base64.b64encode(_png(v)).decode("ascii") for v in views],
        }
        headers = json_headers(self.api_key)
        data = json.dumps(body).encode()
        last = ""
        for attempt in range(self.max_retries + 1):
            try:
                payload = http_post.post(self.endpoint, data, headers, self.timeout_s, MAX_REPLY_BYTES)
                return self._parse(asset, json.loads(payload))
            except urllib.error.HTTPError as e:
                last = f"HTTP {e.code}"
                if e.code < 500 and e.code != 429:
                    break
            except (urllib.error.URLError, TimeoutError, ConnectionError, OSError) as e:
                last = f"{type(e).__name__}: {getattr(e, 'reason', e)}"
            if attempt < self.max_retries:
                time.sleep(self.backoff_s * 2**attempt)
        raise RuntimeError(f"texture service {self.endpoint} failed: {last}")

    def _parse(self, asset: Asset, reply: dict) -> Binding:
        n = len(asset.mesh.vertices)
        try:
            png = base64.b64decode(reply["texture_png"], validate=True)
            uvs = np.frombuffer(base64.b64decode(reply["uvs"], validate=True), "<f4").reshape(n, 2)
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"texture service reply does not fit the schema: {e}") from None
        origin = reply.get("uv_origin", "bottom_left")
        if origin not in ("bottom_left", "top_left") or not np.all(np.isfinite(uvs)):
            raise ValueError(f"texture service reply has bad uvs or uv_origin {origin!r}")
        from PIL import Image

        with Image.open(io.BytesIO(png)) as im:
            im.verify()  # a reply that is not an image fails here, not in the renderer
        return Binding(png, uvs.copy(), origin, self.name, str(reply.get("model", self.model)))


BINDERS = {"procedural": ProceduralBinder, "http": HttpBinder}


def make_binder(kind: str, options: dict[str, Any] | None = None) -> TextureBinder:
    if kind not in BINDERS:
        raise ValueError(f"unknown texture binder {kind!r}; known: {sorted(BINDERS)}")
    return BINDERS[kind](**(options or {}))

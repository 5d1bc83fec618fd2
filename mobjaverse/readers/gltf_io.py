"""glTF 2.0 containers and binary data: GLB framing, JSON, buffers, bounds-checked accessors, images.

Everything here treats the file as untrusted: GLB chunk lengths, buffer sizes, buffer views and accessor
ranges are checked against the bytes actually present before any array is built, external URIs are
resolved with :func:`~mobjaverse.readers.base.safe_join` (a URI escaping the asset's folder is refused and
never opened), and every failure is an :class:`~mobjaverse.readers.base.IngestError` naming the file.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from .base import IngestError, Limits, safe_join

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

#: componentType -> little-endian numpy dtype
COMPONENT_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
#: accessor type -> number of components
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
#: the divisor of normalised integer components (signed ones are clamped to -1 below)
_NORMALISERS = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}


def index(value, count: int, what: str, path: Path) -> int:
    """Check a JSON index into an array of ``count`` items."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < count:
        raise IngestError("bad_reference", f"{what} {value!r} is not an index into {count} items", path)
    return int(value)


def _split_glb(data: bytes, path: Path) -> tuple[bytes, bytes | None]:
    """The JSON chunk and the optional BIN chunk of a GLB file."""
    if len(data) < 12:
        raise IngestError("truncated", f"GLB header needs 12 bytes, file has {len(data)}", path)
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise IngestError("parse_error", f"GLB version {version}, only 2 is supported", path)
    if length > len(data):
        raise IngestError("truncated", f"GLB header declares {length} bytes, file has {len(data)}", path)
    chunks, offset = [], 12
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise IngestError("truncated", f"GLB chunk at byte {offset} declares {size} bytes past the end", path)
        chunks.append((kind, data[offset + 8 : offset + 8 + size]))
        offset += 8 + size + (-size % 4)  # chunks are 4-byte aligned
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise IngestError("truncated" if not chunks else "parse_error", "GLB has no JSON chunk first", path)
    binary = next((c for k, c in chunks[1:] if k == CHUNK_BIN), None)
    return chunks[0][1], binary


def _parse_json(text: bytes, path: Path) -> dict:
    try:
        s = text.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise IngestError("parse_error", f"JSON is not UTF-8 ({e.reason} at byte {e.start})", path) from e
    try:
        doc = json.loads(s)
    except json.JSONDecodeError as e:
        cut = e.pos >= len(s.rstrip()) or e.msg.startswith("Unterminated string")  # the text just stops
        raise IngestError("truncated" if cut else "parse_error", f"invalid JSON: {e.msg} at char {e.pos}", path) from e
    except RecursionError as e:
        raise IngestError("parse_error", "JSON nested too deeply", path) from e
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
        raise IngestError("parse_error", "not a glTF document (no top-level 'asset' object)", path)
    version = str(doc["asset"].get("version", ""))
    if not version.startswith("2"):
        raise IngestError("unsupported_format", f"glTF version {version!r}, only 2.x is supported", path)
    return doc


#: top-level glTF arrays whose items must be JSON objects
COLLECTIONS = (
    "accessors",
    "animations",
    "buffers",
    "bufferViews",
    "images",
    "materials",
    "meshes",
    "nodes",
    "samplers",
    "scenes",
    "skins",
    "textures",
)


@dataclass
class Document:
    """A parsed glTF file with lazily loaded, size-checked buffers.

    The JSON is kept as the standard library parsed it (``dict`` / ``list``); :meth:`items` hands out the
    top-level arrays, whose shape :func:`load_document` has checked (a list of objects each).

    Attributes:
        json: the parsed JSON document.
        path: the source file (for error messages and URI resolution).
        glb_bin: the BIN chunk of a GLB file (buffer 0 when its URI is absent).
    """

    json: dict
    path: Path
    limits: Limits
    glb_bin: bytes | None = None
    is_glb: bool = False
    _buffers: dict[int, bytes] = field(default_factory=dict)
    _decoded: dict[tuple[int, bool], np.ndarray] = field(default_factory=dict)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def items(self, name: str) -> list[dict]:
        """The top-level array ``name`` (``nodes``, ``skins``, ...), empty when absent."""
        return self.json.get(name) or []

    def buffer(self, i: int) -> bytes:
        """The bytes of buffer ``i``, no longer than its declared ``byteLength``."""
        if i in self._buffers:
            return self._buffers[i]
        buffers = self.items("buffers")
        b = buffers[index(i, len(buffers), "buffer", self.path)]
        declared = b.get("byteLength")
        if isinstance(declared, bool) or not isinstance(declared, int) or declared < 0:
            raise IngestError("parse_error", f"buffer {i} has no valid byteLength ({declared!r})", self.path)
        uri = b.get("uri")
        if uri is None:
            if i != 0 or self.glb_bin is None:
                raise IngestError("parse_error", f"buffer {i} has no URI and there is no GLB binary chunk", self.path)
            data = self.glb_bin
        else:
            data = self.read_uri(uri, f"buffer {i}")
        if len(data) < declared:
            raise IngestError("truncated", f"buffer {i} declares {declared} bytes but holds {len(data)}", self.path)
        data = memoryview(data)[:declared]  # no copy
        self._buffers[i] = data
        return data

    def read_uri(self, uri: str, what: str) -> bytes:
        """Bytes of a ``data:`` URI or of a file inside the asset's folder (checked before it is opened)."""
        if not isinstance(uri, str):
            raise IngestError("parse_error", f"{what} URI is not a string", self.path)
        if uri.startswith("data:"):
            return decode_data_uri(uri, what, self.path)
        target = safe_join(self.folder, uri, self.path)
        if not target.is_file():
            raise IngestError("missing_file", f"{what} file {uri!r} not found next to the asset", self.path)
        size = target.stat().st_size
        if size > self.limits.max_file_bytes:
            raise IngestError("too_large", f"{what} file {uri!r} has {size} bytes", self.path)
        return target.read_bytes()

    def buffer_view(self, i: int) -> tuple[bytes, int, int, int | None]:
        """``(buffer bytes, byteOffset, byteLength, byteStride)`` of buffer view ``i``, bounds checked."""
        views = self.items("bufferViews")
        v = views[index(i, len(views), "bufferView", self.path)]
        data = self.buffer(index(v.get("buffer"), len(self.items("buffers")), f"bufferView {i} buffer", self.path))
        off, length = v.get("byteOffset", 0), v.get("byteLength")
        if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in (off, length)):
            raise IngestError("parse_error", f"bufferView {i} has an invalid offset or length", self.path)
        if off + length > len(data):
            raise IngestError(
                "buffer_overrun",
                f"bufferView {i} spans bytes {off}..{off + length} of a {len(data)}-byte buffer",
                self.path,
            )
        stride = v.get("byteStride")
        if stride is not None and (not isinstance(stride, int) or not 4 <= stride <= 252):
            raise IngestError("parse_error", f"bufferView {i} has an invalid byteStride {stride!r}", self.path)
        return data, off, length, stride

    def accessor(self, i: int, *, float64: bool = True) -> np.ndarray:
        """Decode accessor ``i`` to ``(count, components)`` (normalised integers become floats in [0, 1] / [-1, 1]).

        Decoded once per document (animations share key-time accessors): the array is read-only.
        """
        key = (i, float64) if isinstance(i, int) and not isinstance(i, bool) else None
        if key is not None and key in self._decoded:
            return self._decoded[key]
        out = self._decode(i, float64)
        out.flags.writeable = False
        if key is not None:
            self._decoded[key] = out
        return out

    def _decode(self, i: int, float64: bool) -> np.ndarray:
        accessors = self.items("accessors")
        a = accessors[index(i, len(accessors), "accessor", self.path)]
        ctype, atype, count = a.get("componentType"), a.get("type"), a.get("count")
        if (
            not isinstance(ctype, int)
            or ctype not in COMPONENT_DTYPES
            or not isinstance(atype, str)
            or atype not in TYPE_SIZES
        ):
            raise IngestError("parse_error", f"accessor {i} has componentType {ctype!r} / type {atype!r}", self.path)
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise IngestError("parse_error", f"accessor {i} has an invalid count {count!r}", self.path)
        dtype = np.dtype(COMPONENT_DTYPES[ctype])
        ncomp = TYPE_SIZES[atype]
        if atype.startswith("MAT") and dtype.itemsize < 4 and atype != "MAT4":
            raise IngestError("unsupported_format", f"accessor {i}: padded small-integer matrices", self.path)
        elem = ncomp * dtype.itemsize
        view_index = a.get("bufferView")
        if view_index is None:
            # no bytes back a zero-filled accessor, so its count alone sizes the arrays (and their float64
            # copies): it is held to the vertex limit, the largest per-element count a document may ask for
            self.limits.check("vertices", count, self.path, f"accessor {i} (zero-filled, no bufferView)")
            out = np.zeros((count, ncomp), dtype)
        else:
            data, off, length, stride = self.buffer_view(view_index)
            stride = stride or elem
            start = a.get("byteOffset", 0)
            if not isinstance(start, int) or start < 0 or stride < elem:
                raise IngestError("parse_error", f"accessor {i} has an invalid byteOffset or stride", self.path)
            need = 0 if count == 0 else start + stride * (count - 1) + elem
            if need > length:
                raise IngestError(
                    "buffer_overrun",
                    f"accessor {i} needs {need} bytes of bufferView {view_index}, which has {length} (count {count})",
                    self.path,
                )
            if count == 0:
                out = np.zeros((0, ncomp), dtype)
            else:
                # a read-only view of the buffer: the conversions below (and sparse substitution) copy
                out = np.ndarray(
                    (count, ncomp), dtype, buffer=data, offset=off + start, strides=(stride, dtype.itemsize)
                )
        if a.get("sparse") is not None:
            out = self._apply_sparse(i, a, out)
        if a.get("normalized") and ctype != 5126:
            res = out.astype(np.float64) / _NORMALISERS[ctype]
            out = np.maximum(res, -1.0)
        elif ctype == 5126 and float64:
            out = out.astype(np.float64)
        return out

    def _apply_sparse(self, i: int, a: dict, out: np.ndarray) -> np.ndarray:
        s = a["sparse"]
        n = s.get("count")
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= len(out):
            raise IngestError("parse_error", f"accessor {i} has an invalid sparse count {n!r}", self.path)
        si, sv = s.get("indices") or {}, s.get("values") or {}
        idx = self._raw(si.get("bufferView"), si.get("byteOffset", 0), n, 1, si.get("componentType"), i)[:, 0]
        if n and idx.max() >= len(out):
            raise IngestError(
                "buffer_overrun", f"accessor {i} sparse index {int(idx.max())} beyond {len(out)}", self.path
            )
        vals = self._raw(sv.get("bufferView"), sv.get("byteOffset", 0), n, out.shape[1], a["componentType"], i)
        out = out.copy()
        out[idx.astype(np.int64)] = vals
        return out

    def _raw(self, view: int, start: int, count: int, ncomp: int, ctype, i: int) -> np.ndarray:
        if not isinstance(ctype, int) or ctype not in COMPONENT_DTYPES:
            raise IngestError("parse_error", f"accessor {i} sparse componentType {ctype!r}", self.path)
        dtype = np.dtype(COMPONENT_DTYPES[ctype])
        data, off, length, _ = self.buffer_view(view)
        need = start + count * ncomp * dtype.itemsize
        if not isinstance(start, int) or start < 0 or need > length:
            raise IngestError(
                "buffer_overrun",
                f"accessor {i} sparse data needs {need} bytes of bufferView {view}, which has {length}",
                self.path,
            )
        return np.frombuffer(data, dtype, count * ncomp, off + start).reshape(count, ncomp).copy()

    def image_bytes(self, i: int) -> tuple[str | None, bytes | None, str | None]:
        """``(relative uri, embedded bytes, mime)`` of image ``i``; a file URI is checked but not read."""
        images = self.items("images")
        im = images[index(i, len(images), "image", self.path)]
        uri, mime = im.get("uri"), im.get("mimeType")
        if uri is not None:
            if not isinstance(uri, str):
                raise IngestError("parse_error", f"image {i} URI is not a string", self.path)
            if uri.startswith("data:"):
                mime = uri[5:].split(";", 1)[0].split(",", 1)[0] or mime
                return None, decode_data_uri(uri, f"image {i}", self.path), mime
            safe_join(self.folder, uri, self.path)
            return unquote(uri), None, mime
        if im.get("bufferView") is not None:
            data, off, length, _ = self.buffer_view(im["bufferView"])
            return None, bytes(data[off : off + length]), mime
        return None, None, mime


def decode_data_uri(uri: str, what: str, path: Path) -> bytes:
    """The payload of a ``data:[mime][;base64],...`` URI."""
    head, sep, payload = uri.partition(",")
    if not sep:
        raise IngestError("parse_error", f"{what} data URI has no ',' separator", path)
    if head.endswith(";base64"):
        try:
            return base64.b64decode(payload, validate=False)
        except (ValueError, TypeError) as e:
            raise IngestError("parse_error", f"{what} data URI is not valid base64: {e}", path) from e
    return unquote(payload).encode("latin-1", errors="replace")


def load_document(path: Path, limits: Limits) -> Document:
    """Parse a ``.gltf`` or ``.glb`` file (recognised by its bytes, not its extension) into a :class:`Document`."""
    data = path.read_bytes()
    glb_bin, is_glb = None, data[:4] == GLB_MAGIC
    if is_glb:
        text, glb_bin = _split_glb(data, path)
    elif path.suffix.lower() == ".glb":
        raise IngestError("parse_error", f"not a GLB file (magic {data[:4]!r})", path)
    else:
        text = data
    doc = _parse_json(text, path)
    for name in COLLECTIONS:
        items = doc.get(name)
        if items is not None and not (isinstance(items, list) and all(isinstance(x, dict) for x in items)):
            raise IngestError("parse_error", f"malformed glTF structure: '{name}' is not a list of objects", path)
    caps = (("nodes", limits.max_nodes), ("accessors", 16 * limits.max_nodes), ("animations", limits.max_nodes))
    for what, cap in caps:
        if len(doc.get(what) or []) > cap:
            raise IngestError("too_large", f"{len(doc[what])} {what} exceed the limit of {cap}", path)
    return Document(doc, path, limits, glb_bin, is_glb)

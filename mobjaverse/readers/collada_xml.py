"""Collada documents: safe XML parsing, ``#id`` references, typed sources and the asset's unit and up axis.

The XML is untrusted. It is parsed by ``defusedxml`` (a maintained guard around the standard parser), which
refuses any entity declaration and any external reference (DTD, entity or XInclude) as ``unsafe_xml``: no
entity-expansion bomb, no file or network read. A bare ``<!DOCTYPE COLLADA>`` without declarations is harmless
and accepted. The tag namespace (Collada 1.4 or 1.5) is stripped once, so the rest of the reader works with bare
tag names.
"""

from __future__ import annotations

import codecs
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from defusedxml import DefusedXmlException
from defusedxml import ElementTree as SafeET

from ..quat import X_UP_TO_Y_UP, Z_UP_TO_Y_UP
from .base import IngestError, Limits

_DECL_ENCODING = re.compile(rb"""^<\?xml[^>]*encoding\s*=\s*["']([A-Za-z0-9._\-]+)["']""")
_BOMS = (
    (codecs.BOM_UTF32_LE, "utf-32"),
    (codecs.BOM_UTF32_BE, "utf-32"),
    (codecs.BOM_UTF8, "utf-8-sig"),
    (codecs.BOM_UTF16_LE, "utf-16"),
    (codecs.BOM_UTF16_BE, "utf-16"),
)


def _decode(raw: bytes, path: Path) -> str:
    """The document as text, from its byte-order mark, its XML declaration or UTF-8."""
    enc = next((e for bom, e in _BOMS if raw.startswith(bom)), None)
    if enc is None and len(raw) >= 4 and raw[:4] in (b"<\0?\0", b"\0<\0?"):
        enc = "utf-16-le" if raw[1] == 0 else "utf-16-be"
    if enc is None:
        m = _DECL_ENCODING.match(raw.lstrip()[:400])
        enc = m.group(1).decode("ascii") if m else "utf-8"
    try:
        return raw.decode(enc)
    except (LookupError, UnicodeDecodeError) as e:
        raise IngestError("parse_error", f"cannot decode the document as {enc}: {e}", path) from e


def floats(text: str | None, what: str, path: Path, n: int | None = None) -> np.ndarray:
    """Whitespace-separated numbers as float64; ``n`` checks the count."""
    try:
        a = np.array((text or "").split(), dtype=np.float64)
    except ValueError as e:
        raise IngestError("parse_error", f"{what} is not a list of numbers", path) from e
    if n is not None and a.size != n:
        raise IngestError("parse_error", f"{what} has {a.size} values, expected {n}", path)
    return a


def ints(text: str | None, what: str, path: Path) -> np.ndarray:
    try:
        return np.array((text or "").split(), dtype=np.int64)
    except (ValueError, OverflowError) as e:
        raise IngestError("parse_error", f"{what} is not a list of integers", path) from e


def finite(a: np.ndarray, what: str, path: Path) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise IngestError("non_finite", f"{what} holds NaN or infinite values", path)
    return a


def axis_matrix(up: str) -> np.ndarray:
    """``(3, 3)`` rotation taking the file's up axis to +Y: Z_UP (x, y, z) -> (x, z, -y), X_UP -> (-y, x, z)."""
    if up == "Z_UP":
        return Z_UP_TO_Y_UP.copy()
    if up == "X_UP":
        return X_UP_TO_Y_UP.copy()
    return np.eye(3)


@dataclass
class Document:
    """A parsed Collada file.

    Attributes:
        root: the ``COLLADA`` element, tags without namespace.
        ids: ``id`` attribute -> element.
        meter: metres per unit (``asset/unit@meter``).
        up_axis: ``X_UP``, ``Y_UP`` or ``Z_UP``.
        to_y_up: ``(4, 4)`` similarity from file coordinates to ours (axis change and unit scale).
    """

    path: Path
    limits: Limits
    root: ET.Element
    ids: dict[str, ET.Element]
    meter: float
    up_axis: str
    to_y_up: np.ndarray
    warnings: list[str] = field(default_factory=list)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def ref(self, url: str | None, what: str, tag: str | tuple[str, ...] | None = None) -> ET.Element:
        """The element a local ``#id`` URL names; a dangling or external URL is ``bad_reference``."""
        if not url or not url.startswith("#"):
            raise IngestError("bad_reference", f"{what} {url!r} is not a local #id reference", self.path)
        el = self.ids.get(url[1:])
        if el is None:
            raise IngestError("bad_reference", f"{what} {url!r} names no element", self.path)
        if tag is not None and el.tag not in ((tag,) if isinstance(tag, str) else tag):
            raise IngestError("bad_reference", f"{what} {url!r} is a <{el.tag}>, expected <{tag}>", self.path)
        return el

    def source(self, el: ET.Element, what: str) -> np.ndarray | list[str]:
        """A ``<source>``'s data as ``(count, stride)`` floats, or a list of names for Name/IDREF arrays."""
        sid = el.get("id", "?")
        acc = el.find("technique_common/accessor")
        arr = next((c for c in el if c.tag.endswith("_array")), None)
        if arr is None:
            raise IngestError("parse_error", f"{what}: source {sid!r} has no data array", self.path)
        if acc is not None and acc.get("source") and acc.get("source")[1:] != arr.get("id"):
            self.ref(acc.get("source"), f"{what}: accessor source")
        count = int(acc.get("count", "0")) if acc is not None else None
        stride = int(acc.get("stride", "1")) if acc is not None else 1
        offset = int(acc.get("offset", "0")) if acc is not None else 0
        if stride < 1 or offset < 0 or (count is not None and count < 0):
            raise IngestError("parse_error", f"{what}: source {sid!r} has a bad accessor", self.path)
        if arr.tag in ("Name_array", "IDREF_array", "SIDREF_array"):
            values: np.ndarray | list[str] = (arr.text or "").split()
            n = len(values)
        elif arr.tag in ("float_array", "int_array"):
            values = floats(arr.text, f"{what}: {arr.tag} {arr.get('id')!r}", self.path)
            n = values.size
        else:
            raise IngestError("parse_error", f"{what}: unsupported <{arr.tag}> in source {sid!r}", self.path)
        if count is None:
            count = n
        need = offset + count * stride
        if need > n:
            raise IngestError(
                "parse_error", f"{what}: source {sid!r} needs {need} values, its array has {n}", self.path
            )
        if isinstance(values, list):
            return values[offset:need:stride]
        return values[offset:need].reshape(count, stride)

    def input_source(self, inp: ET.Element, what: str) -> np.ndarray | list[str]:
        return self.source(self.ref(inp.get("source"), f"{what} input source", "source"), what)


def load_document(path: Path, raw: bytes, limits: Limits) -> Document:
    """Parse ``raw`` (the file's bytes) into a :class:`Document`; nothing outside ``path``'s folder is read."""
    text = _decode(raw, path)
    try:
        root = SafeET.fromstring(text, forbid_dtd=False, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as e:
        raise IngestError("unsafe_xml", f"refused by defusedxml: {type(e).__name__} ({e})", path) from e
    except ET.ParseError as e:
        raise IngestError("parse_error", f"not well-formed XML: {e}", path) from e
    ids: dict[str, ET.Element] = {}
    count = 0
    for el in root.iter():
        count += 1
        if isinstance(el.tag, str) and el.tag.startswith("{"):
            el.tag = el.tag.split("}", 1)[1]
        i = el.get("id")
        if i is not None:
            ids.setdefault(i, el)
    if root.tag != "COLLADA":
        raise IngestError("parse_error", f"the root element is <{root.tag}>, not <COLLADA>", path)
    if count > 50 * limits.max_nodes + 1000:
        raise IngestError("too_large", f"{count} XML elements (limit {50 * limits.max_nodes + 1000})", path)
    unit = root.find("asset/unit")
    meter = float(unit.get("meter", "1")) if unit is not None else 1.0
    if not (np.isfinite(meter) and meter > 0):
        raise IngestError("parse_error", f"asset unit meter={meter} is not a positive number", path)
    up_el = root.find("asset/up_axis")
    up = (up_el.text or "Y_UP").strip().upper() if up_el is not None else "Y_UP"
    doc = Document(path, limits, root, ids, meter, up, np.eye(4))
    if up not in ("X_UP", "Y_UP", "Z_UP"):
        doc.warnings.append(f"unknown up_axis {up!r}; Y_UP assumed")
        up = doc.up_axis = "Y_UP"
    doc.to_y_up[:3, :3] = meter * axis_matrix(up)
    return doc


def convert_frames(doc: Document, mats: np.ndarray) -> np.ndarray:
    """Joint frames ``(..., 4, 4)`` into our coordinates: ``A · M · diag(1/s)``, so rotations stay rotations."""
    inv_scale = np.diag([1 / doc.meter, 1 / doc.meter, 1 / doc.meter, 1.0])
    return doc.to_y_up @ mats @ inv_scale


def convert_points(doc: Document, pts: np.ndarray) -> np.ndarray:
    """Points ``(N, 3)`` into our coordinates."""
    return pts @ doc.to_y_up[:3, :3].T

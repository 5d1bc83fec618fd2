"""The SDNA of a ``.blend`` file (its ``DNA1`` block): the layout of every struct the file's blocks hold.

Only what locating a ``Library``'s path needs is decoded: the names, types, type sizes and struct field lists,
and from them the byte offset and size of a struct's top-level fields. Every count and index is checked against
the block it comes from; an inconsistent SDNA is a ``parse_error`` naming the file.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

from .base import IngestError

#: most names, types or structs one SDNA may declare (Blender 5 has about 5,000 names and 1,000 structs)
MAX_ENTRIES = 200_000
_DIMS = re.compile(rb"\[(\d+)\]")


class _Cursor:
    def __init__(self, data: bytes, little: bool, path: Path):
        self.data, self.pos, self.e, self.path = data, 0, "<" if little else ">", path

    def fail(self, why: str):
        return IngestError("parse_error", f"the file's SDNA (DNA1 block) is damaged: {why}", self.path)

    def tag(self, name: bytes) -> None:
        self.pos = (self.pos + 3) & ~3
        if self.data[self.pos : self.pos + 4] != name:
            raise self.fail(f"{name.decode()} expected at byte {self.pos}")
        self.pos += 4

    def ints(self, fmt: str, n: int) -> tuple:
        size = struct.calcsize(fmt) * n
        if self.pos + size > len(self.data):
            raise self.fail(f"{n} values past the end of the block")
        out = struct.unpack_from(f"{self.e}{n}{fmt}", self.data, self.pos)
        self.pos += size
        return out

    def count(self) -> int:
        (n,) = self.ints("i", 1)
        if not 0 <= n <= MAX_ENTRIES:
            raise self.fail(f"a count of {n}")
        return n

    def strings(self, n: int) -> list[bytes]:
        out = []
        for _ in range(n):
            end = self.data.find(b"\0", self.pos)
            if end < 0:
                raise self.fail("a name runs past the end of the block")
            out.append(self.data[self.pos : end])
            self.pos = end + 1
        return out


class SDNA:
    """Names, types, type sizes and structs (``struct index -> (type index, [(type index, name index)])``)."""

    def __init__(self, data: bytes, pointer_size: int, little: bool, path: Path):
        c = _Cursor(data, little, path)
        self.path, self.pointer_size = path, pointer_size
        c.tag(b"SDNA")
        c.tag(b"NAME")
        self.names = c.strings(c.count())
        c.tag(b"TYPE")
        self.types = c.strings(c.count())
        c.tag(b"TLEN")
        self.sizes = c.ints("h", len(self.types))
        c.tag(b"STRC")
        self.structs: list[tuple[int, list[tuple[int, int]]]] = []
        for _ in range(c.count()):
            t, n = c.ints("h", 2)
            if not 0 <= t < len(self.types) or n < 0:
                raise c.fail(f"struct {len(self.structs)} has type {t} and {n} fields")
            flat = c.ints("h", 2 * n)
            fields = list(zip(flat[::2], flat[1::2], strict=True))
            if any(not (0 <= ft < len(self.types) and 0 <= fn < len(self.names)) for ft, fn in fields):
                raise c.fail(
                    f"struct {self.types[t].decode(errors='replace')} names a type or field that does not exist"
                )
            self.structs.append((t, fields))
        self._c = c

    def struct_name(self, index: int) -> str:
        if not 0 <= index < len(self.structs):
            raise self._c.fail(f"a block names struct {index} of {len(self.structs)}")
        return self.types[self.structs[index][0]].decode("ascii", "replace")

    def field_size(self, type_index: int, name: bytes) -> int:
        """Bytes of one field: a pointer (``*x``, ``(*f)()``) or the type's size times its array dimensions."""
        if name.startswith((b"*", b"(*")):
            base = self.pointer_size
        else:
            base = self.sizes[type_index]
        count = 1
        for d in _DIMS.findall(name):
            count *= int(d)
        return base * count

    def fields(self, index: int) -> dict[str, tuple[int, int, str]]:
        """Top-level fields of struct ``index``: ``bare name -> (offset, size, type name)``."""
        self.struct_name(index)
        out, offset = {}, 0
        for t, n in self.structs[index][1]:
            name = self.names[n]
            bare = re.sub(rb"[\*\(\)]|\[\d+\]", b"", name).split(b"(")[0].decode("ascii", "replace")
            size = self.field_size(t, name)
            out.setdefault(bare, (offset, size, self.types[t].decode("ascii", "replace")))
            offset += size
        return out

    def size_of(self, index: int) -> int:
        return self.sizes[self.structs[index][0]]


def library_paths(
    dna: bytes, blocks: list[tuple[int, int, bytes]], pointer_size: int, little: bool, path: Path
) -> list[str]:
    """The library paths written in ``LI`` blocks ``(SDNA index, count, data)``, as text (undecodable bytes
    escaped), read from the ``filepath`` field of struct ``Library`` (and ``name``, its path before Blender 2.93).

    Raises:
        IngestError: ``parse_error`` when a block is not a ``Library`` or is shorter than its struct.
    """
    sdna = SDNA(dna, pointer_size, little, path)
    out: list[str] = []
    for index, count, data in blocks:
        kind = sdna.struct_name(index)
        if kind != "Library":
            raise IngestError("parse_error", f"a library block holds a {kind!r} struct, not a Library", path)
        fields = sdna.fields(index)
        wanted = [fields[k] for k in ("filepath", "name") if k in fields and fields[k][2] == "char"]
        if not wanted:
            raise IngestError("parse_error", "the file's Library struct has no path field", path)
        size = sdna.size_of(index)
        if size <= 0 or len(data) < size * max(count, 1):
            raise IngestError(
                "parse_error",
                f"a library block of {len(data)} bytes is shorter than {max(count, 1)} "
                f"Library structs of {size} bytes",
                path,
            )
        for k in range(max(count, 1)):
            for offset, length, _ in wanted:
                raw = data[k * size + offset : k * size + offset + length].split(b"\0", 1)[0]
                if raw:
                    out.append(raw.decode("utf-8", "surrogateescape"))
    return out

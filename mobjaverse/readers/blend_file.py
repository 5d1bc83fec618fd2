"""The ``.blend`` container, read without Blender: header, block headers, the SDNA, and the linked libraries.

Blender opens a ``.blend`` file's linked libraries as it loads the file, before any script of ours can look,
so the Blender path reads the container here first (stdlib, plus ``zstandard`` for compressed files) and
refuses a file that links a library outside its folder before a Blender job is sent (:func:`check_libraries`).

What is understood:

* the classic 12-byte header ``BLENDER`` + pointer size (``_`` 4 bytes, ``-`` 8 bytes) + endianness (``v``
  little, ``V`` big) + a 3-digit version, with its block headers ``code, len, old pointer, SDNA index, count``
  (20 or 24 bytes);
* Blender 5's header ``BLENDER`` + header size (``17``) + ``-`` + format version (``01``) + ``v`` + a 4-digit
  version, whose block headers are ``code, SDNA index, old pointer, len (int64), count (int64)`` (32 bytes);
* gzip (Blender before 3.0) and zstd (Blender 3 and later, several frames) compressed files;
* the ``DNA1`` block (the file's own struct layouts), from which the ``Library`` struct's ``filepath`` (and the
  older ``name``) fields are located in every ``LI`` block.

Everything is bounded: the bytes read after decompression, the number of blocks, each block's size against what
is left of the file, the size of the blocks kept (``LI`` and ``DNA1``). A file that is not a ``.blend``, is cut
short or lies about its sizes fails with an :class:`~mobjaverse.readers.base.IngestError` naming the file and the
reason (``parse_error``, ``truncated``, ``too_large``, ``missing_dependency`` for zstd without ``zstandard``).
"""

from __future__ import annotations

import gzip
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from .base import DEFAULT_LIMITS, IngestError, Limits, check_file

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
GZIP_MAGIC = b"\x1f\x8b"
#: most blocks one file may have (a production scene has some hundred thousand)
MAX_BLOCKS = 5_000_000
#: largest ``LI`` or ``DNA1`` block kept in memory, and most ``LI`` blocks one file may hold
MAX_KEPT_BLOCK = 16 << 20
MAX_LIBRARIES = 10_000
#: decompressed bytes read at most, as a multiple of ``Limits.max_file_bytes``
INFLATE_RATIO = 4
#: most library files followed, directly or through other libraries, from one file
MAX_LIBRARY_FILES = 64
_SKIP_CHUNK = 1 << 20


@dataclass
class BlendHeader:
    version: int  # 278, 303, 500 ...
    pointer_size: int  # 4 or 8
    little_endian: bool
    header_size: int  # 12 (classic) or 17 (Blender 5)
    large_blocks: bool  # Blender 5's 32-byte block headers
    compression: str | None  # None, "gzip" or "zstd"


@dataclass
class BlendInfo:
    """What :func:`read_blend` found: the header, the block count, and each linked library's path as written."""

    header: BlendHeader
    blocks: int = 0
    libraries: list[str] = field(default_factory=list)


class _Stream:
    """Exact reads and forward skips over the decompressed bytes, counting them against a budget."""

    def __init__(self, raw, budget: int, path: Path, compressed: bool):
        self.raw, self.budget, self.path, self.pos, self.compressed = raw, budget, path, 0, compressed
        self.seekable = hasattr(raw, "seekable") and raw.seekable() and not isinstance(raw, gzip.GzipFile)

    def read(self, n: int, what: str) -> bytes:
        self._spend(n)
        data = self.raw.read(n)
        while len(data) < n:  # decompressors may return short reads
            more = self.raw.read(n - len(data))
            if not more:
                raise IngestError(
                    "truncated",
                    f"the file ends inside {what} at byte {self.pos + len(data)} ({n} bytes expected)",
                    self.path,
                )
            data += more
        self.pos += n
        return data

    def skip(self, n: int, what: str) -> None:
        if self.seekable:
            self._spend(n)
            self.raw.seek(n, os.SEEK_CUR)
            self.pos += n
            return
        while n > 0:
            k = min(n, _SKIP_CHUNK)
            self.read(k, what)
            n -= k

    def _spend(self, n: int) -> None:
        if self.pos + n > self.budget:
            if not self.compressed:  # the budget of a plain file is its size
                raise IngestError(
                    "truncated", f"the file ends at byte {self.budget}, inside what needs {self.pos + n}", self.path
                )
            raise IngestError("too_large", f"more than {self.budget} bytes once decompressed", self.path)


def _open(path: Path, size: int, limits: Limits):
    """The file's decompressed byte stream and its compression (the caller closes the stream)."""
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic.startswith(GZIP_MAGIC):
        return gzip.open(path, "rb"), "gzip", INFLATE_RATIO * limits.max_file_bytes
    if magic == ZSTD_MAGIC:
        return _zstd_reader(path), "zstd", INFLATE_RATIO * limits.max_file_bytes
    return open(path, "rb"), None, size


def _zstd_reader(path: Path):
    try:
        from compression import zstd  # Python 3.14

        return zstd.open(path, "rb")
    except ImportError:
        pass
    try:
        import zstandard
    except ImportError:
        raise IngestError(
            "missing_dependency",
            "the file is zstd-compressed and the zstandard package is missing: pip install 'mobjaverse[blend]'",
            path,
        ) from None
    f = open(path, "rb")
    return zstandard.ZstdDecompressor().stream_reader(f, read_across_frames=True, closefd=True)


def _header(s: _Stream, compression: str | None) -> BlendHeader:
    head = s.read(12, "the file header")
    if not head.startswith(b"BLENDER"):
        raise IngestError("parse_error", f"not a .blend file (it starts with {head[:12]!r})", s.path)
    if head[7:9].isdigit():  # Blender 5: BLENDER17-01v0500
        size = int(head[7:9])
        if size < 17 or head[9:10] != b"-":
            raise IngestError("parse_error", f"unknown .blend header {head!r}", s.path)
        rest = head[10:] + s.read(size - 12, "the file header")
        fmt, endian, version = rest[:2], rest[2:3], rest[3:7]
        if fmt != b"01" or endian != b"v" or not version.isdigit():
            raise IngestError("parse_error", f"unsupported .blend header format {(head + rest[2:])!r}", s.path)
        return BlendHeader(int(version), 8, True, size, True, compression)
    pointer, endian, version = head[7:8], head[8:9], head[9:12]
    if pointer not in (b"_", b"-") or endian not in (b"v", b"V") or not version.isdigit():
        raise IngestError("parse_error", f"unknown .blend header {head!r}", s.path)
    return BlendHeader(int(version), 4 if pointer == b"_" else 8, endian == b"v", 12, False, compression)


def _block_format(h: BlendHeader) -> tuple[struct.Struct, tuple[int, int, int, int]]:
    """The block-header struct and the positions of (code, len, SDNA index, count) in its fields."""
    e = "<" if h.little_endian else ">"
    if h.large_blocks:
        return struct.Struct(e + "4siQqq"), (0, 3, 1, 4)
    return struct.Struct(e + ("4siIii" if h.pointer_size == 4 else "4siQii")), (0, 1, 3, 4)


def read_blend(path: str | os.PathLike, limits: Limits = DEFAULT_LIMITS, max_blocks: int = MAX_BLOCKS) -> BlendInfo:
    """Read the container of the ``.blend`` file ``path``: header, block count, linked library paths.

    Raises:
        IngestError: ``parse_error`` (not a .blend file, an inconsistent header, block or SDNA),
            ``truncated`` (cut short), ``too_large`` (past the limits), ``missing_dependency``.
    """
    path = Path(path)
    size = check_file(path, limits)
    raw, compression, budget = _open(path, size, limits)
    with raw:
        try:
            return _scan(_Stream(raw, budget, path, compression is not None), compression, max_blocks)
        except IngestError:
            raise
        except EOFError as e:  # a compressed stream cut short
            raise IngestError("truncated", f"the compressed file is cut short ({e})", path) from e
        except (OSError, ValueError) as e:  # corrupt gzip or zstd data
            raise IngestError("parse_error", f"cannot decompress the file ({type(e).__name__}: {e})", path) from e
        except Exception as e:
            if "zstd" not in type(e).__name__.lower():  # zstandard.ZstdError is not an OSError
                raise
            raise IngestError("parse_error", f"cannot decompress the file ({e})", path) from e


def _scan(s: _Stream, compression: str | None, max_blocks: int) -> BlendInfo:
    h = _header(s, compression)
    bh, (i_code, i_len, i_sdna, i_nr) = _block_format(h)
    info = BlendInfo(h)
    libs: list[tuple[int, int, bytes]] = []  # (SDNA index, count, data)
    dna = None
    while True:
        if info.blocks >= max_blocks:
            raise IngestError("too_large", f"more than {max_blocks} blocks", s.path)
        at = s.pos
        fields = bh.unpack(s.read(bh.size, f"block header {info.blocks}"))
        code, length, sdna, nr = fields[i_code], fields[i_len], fields[i_sdna], fields[i_nr]
        info.blocks += 1
        if code == b"ENDB":
            break
        if length < 0 or nr < 0 or sdna < 0:
            raise IngestError(
                "parse_error",
                f"block {code!r} at byte {at} has a negative size, count or struct index ({length}, {nr}, {sdna})",
                s.path,
            )
        left = s.budget - s.pos
        if length > left:
            if s.compressed:
                raise IngestError(
                    "too_large",
                    f"block {code!r} at byte {at} claims {length} bytes, past the "
                    f"{s.budget} bytes a compressed file may inflate to",
                    s.path,
                )
            raise IngestError(
                "truncated",
                f"block {code!r} at byte {at} claims {length} bytes, only {left} are left in the file",
                s.path,
            )
        what = f"block {code!r} at byte {at}"
        if code in (b"LI\0\0", b"DNA1"):
            if length > MAX_KEPT_BLOCK:
                raise IngestError("too_large", f"{what} has {length} bytes (at most {MAX_KEPT_BLOCK})", s.path)
            data = s.read(length, what)
            if code == b"DNA1":
                dna = data
            else:
                if len(libs) >= MAX_LIBRARIES:
                    raise IngestError("too_large", f"more than {MAX_LIBRARIES} library blocks", s.path)
                libs.append((sdna, nr, data))
        else:
            s.skip(length, what)
    if libs:
        if dna is None:
            raise IngestError("parse_error", "the file links libraries but has no DNA1 block", s.path)
        from .blend_sdna import library_paths

        info.libraries = library_paths(dna, libs, h.pointer_size, h.little_endian, s.path)
    return info


def blender_target(text: str, base: Path) -> Path:
    """The file Blender opens for library path ``text`` written in a file in folder ``base``: ``//`` is that
    folder, backslashes are separators (Blender turns them into ``/`` on Linux), and any other relative path
    (a Windows drive path included) resolves against the working folder, which Blender's workers share with
    this process."""
    text = text.replace("\\", "/")
    if text.startswith("//"):
        return (base / text[2:]).resolve()
    return Path(text).resolve()


def is_outside(target: Path, root: Path) -> bool:
    return target != root and root not in target.parents


def escaping_libraries(libraries, folder: Path) -> list[str]:
    """Those of ``libraries`` (paths as a file in ``folder`` writes them) that Blender would open outside
    ``folder`` and that exist there (what Blender reports having linked, checked after load)."""
    root = folder.resolve()
    out = []
    for lib in libraries:
        if lib:
            real = blender_target(str(lib), root)
            if is_outside(real, root) and os.path.lexists(real):
                out.append(str(lib))
    return out


@dataclass
class LibraryCheck:
    """What :func:`check_libraries` found: ``path``'s container and the linked libraries outside its folder that
    do not exist (Blender finds nothing to open there; each is worth a warning)."""

    info: BlendInfo
    missing: list[str] = field(default_factory=list)

    def warnings(self) -> list[str]:
        return [
            f"linked library {lib!r} is outside the file's folder and does not exist: nothing was read from it"
            for lib in self.missing
        ]


def check_libraries(path: str | os.PathLike, limits: Limits = DEFAULT_LIMITS) -> LibraryCheck:
    """Read ``path``'s container and refuse it (``uri_escape``) when a library it links, directly or through
    the libraries it links in its folder, is a file (or anything else that exists) outside the file's folder.

    A library outside the folder that does not exist is reported in :attr:`LibraryCheck.missing`: Blender opens
    nothing for it (the test assets of glTF-Blender-IO link a Windows path of their author's machine). Libraries
    inside the folder are read in turn (at most :data:`MAX_LIBRARY_FILES`), since Blender follows theirs too.
    """
    path = Path(path)
    root = path.parent.resolve()
    first = read_blend(path, limits)
    out = LibraryCheck(first)
    seen: set[Path] = {path.resolve()}
    todo = [(path, first)]
    while todo:
        file, info = todo.pop()
        for lib in info.libraries:
            real = blender_target(lib, file.parent)
            if is_outside(real, root):
                if os.path.lexists(real):
                    via = "" if file == path else f" (through {file.name})"
                    raise IngestError("uri_escape", f"the file links a library outside its folder{via}: {lib!r}", path)
                out.missing.append(lib)
                continue
            if real in seen or not real.is_file():
                continue
            seen.add(real)
            if len(seen) > MAX_LIBRARY_FILES:
                raise IngestError("too_large", f"more than {MAX_LIBRARY_FILES} linked library files", path)
            try:
                todo.append((real, read_blend(real, limits)))
            except IngestError as e:
                raise IngestError(e.reason, f"linked library {lib!r}: {e.message}", path) from e
    return out

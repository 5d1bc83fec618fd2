"""``.blend`` files for the container reader's tests: a classic-format writer (any pointer size, either
endianness, with an SDNA and ``LI`` blocks) and the Blender script that makes real linked files.

The writer builds what Blender's own files hold at the container level (header, block headers, a ``DNA1``
block with a ``Library`` struct, ``ENDB``), so 32-bit and big-endian files, which bpy 5 no longer writes,
are covered too.
"""

from __future__ import annotations

import struct
from pathlib import Path

#: a Blender script: ``blender blend_fixtures_bpy.py OUT``; see :func:`make_linked_files`
BPY_SCRIPT = Path(__file__).with_name("blend_fixtures_bpy.py")


def _pad4(b: bytes) -> bytes:
    return b + b"\0" * (-len(b) % 4)


def sdna_block(little: bool) -> bytes:
    """An SDNA with one struct, ``Library { void *next; char idname[66]; char filepath[1024]; int flag; }``."""
    e = "<" if little else ">"
    names = [b"*next", b"idname[66]", b"filepath[1024]", b"flag"]
    types = [b"char", b"int", b"void", b"Library"]
    out = b"SDNA" + b"NAME" + struct.pack(e + "i", len(names)) + _pad4(b"".join(n + b"\0" for n in names))
    out += b"TYPE" + struct.pack(e + "i", len(types)) + _pad4(b"".join(t + b"\0" for t in types))
    out += b"TLEN" + _pad4(struct.pack(e + "4h", 1, 4, 0, 0))  # Library's size is set per pointer size below
    out += b"STRC" + struct.pack(e + "i", 1) + struct.pack(e + "10h", 3, 4, 2, 0, 0, 1, 0, 2, 1, 3)
    return out


def library_size(pointer_size: int) -> int:
    return pointer_size + 66 + 1024 + 4


def classic_blend(
    libraries: list[str],
    pointer_size: int = 8,
    little: bool = True,
    version: str = "279",
    extra_blocks: int = 1,
    filler_bytes: int = 16,
) -> bytes:
    """A classic-format ``.blend``: ``extra_blocks`` filler blocks of ``filler_bytes``, one ``LI`` block a library."""
    e = "<" if little else ">"
    head = b"BLENDER" + (b"_" if pointer_size == 4 else b"-") + (b"v" if little else b"V") + version.encode()
    ptr = "I" if pointer_size == 4 else "Q"

    def block(code: bytes, data: bytes, sdna: int = 0, nr: int = 1) -> bytes:
        return struct.pack(e + "4si" + ptr + "ii", code, len(data), 0x1000, sdna, nr) + data

    dna = bytearray(sdna_block(little))
    tlen = dna.index(b"TLEN") + 4
    dna[tlen + 6 : tlen + 8] = struct.pack(e + "h", library_size(pointer_size))
    out = head + b"".join(block(b"DATA", bytes(filler_bytes)) for _ in range(extra_blocks))
    for lib in libraries:
        body = bytes(pointer_size) + b"LI".ljust(66, b"\0") + lib.encode().ljust(1024, b"\0") + bytes(4)
        out += block(b"LI\0\0", body)
    return out + block(b"DNA1", bytes(dna)) + block(b"ENDB", b"")


def make_linked_files(blender: Path, out: Path) -> dict[str, Path]:
    """Real Blender 5 files (``blend_fixtures_bpy.py``): a library outside the folder and files linking it,
    uncompressed and zstd-compressed, a file linking a library beside it, and one linking it through another."""
    import subprocess

    p = subprocess.run([str(blender), str(BPY_SCRIPT), str(out)], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    names = {
        "outside_lib": "libs/lib.blend",
        "outside": "in/scene.blend",
        "outside_z": "in/scene_z.blend",
        "inside_lib": "ok/lib.blend",
        "inside": "ok/scene.blend",
        "inside_z": "ok/scene_z.blend",
        "via": "in/via.blend",
        "via_mid": "in/mid.blend",
    }
    paths = {k: out / v for k, v in names.items()}
    for p in paths.values():
        assert p.is_file(), p
    return paths

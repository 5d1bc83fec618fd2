"""The ``.blend`` container reader (``mobjaverse/readers/blend_file.py``) and the refusal it gives the Blender
path: a file linking a library outside its folder is refused before any Blender worker starts, whether the
file is Blender 5's (new header, zstd) or a classic one (32/64-bit pointers, either endianness, gzip)."""

from __future__ import annotations

import gzip
import struct
import sys

import pytest

from mobjaverse.readers.base import DEFAULT_LIMITS, IngestError
from mobjaverse.readers.blend_file import check_libraries, read_blend

from .blend_fixtures import classic_blend, make_linked_files


def _err(fn, *args, **kw) -> IngestError:
    with pytest.raises(IngestError) as e:
        fn(*args, **kw)
    return e.value


@pytest.fixture(scope="module")
def linked(tmp_path_factory):
    from tests.readers.blender_helpers import BLENDER

    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    return make_linked_files(BLENDER, tmp_path_factory.mktemp("linked"))


@pytest.mark.parametrize("pointer_size,little", [(4, True), (8, True), (4, False), (8, False)])
def test_classic_headers_and_library_paths(tmp_path, pointer_size, little):
    p = tmp_path / "a.blend"
    p.write_bytes(classic_blend(["//chars/hero.blend", "/abs/x.blend"], pointer_size, little, extra_blocks=5))
    info = read_blend(p)
    h = info.header
    assert (h.version, h.pointer_size, h.little_endian, h.large_blocks, h.compression) == (
        279,
        pointer_size,
        little,
        False,
        None,
    )
    assert info.libraries == ["//chars/hero.blend", "/abs/x.blend"] and info.blocks == 5 + 2 + 2
    g = tmp_path / "g.blend"
    g.write_bytes(gzip.compress(p.read_bytes()))
    assert read_blend(g).libraries == info.libraries and read_blend(g).header.compression == "gzip"


def test_blender5_files_and_zstd(linked):
    for key, compression in (("outside", None), ("outside_z", "zstd")):
        info = read_blend(linked[key])
        assert info.header.compression == compression
        assert linked[key].read_bytes()[:4] == (b"\x28\xb5\x2f\xfd" if compression else b"BLEN")
        h = info.header
        assert (h.version, h.header_size, h.large_blocks, h.pointer_size) == (500, 17, True, 8)
        assert info.libraries == ["//../libs/lib.blend"]
    assert read_blend(linked["outside_lib"]).libraries == []


@pytest.mark.parametrize("key", ["outside", "outside_z", "via"])
def test_outside_library_refused_before_blender_starts(linked, tmp_path, key):
    from mobjaverse.readers.blender import BlenderPool

    with BlenderPool(workers=1, log_dir=tmp_path / "logs") as pool:
        e = _err(pool.ingest_one, 0, linked[key], 30.0, DEFAULT_LIMITS)
        assert pool.startup_times == [] and pool._slots == [None]  # no Blender worker, no job
    assert e.reason == "uri_escape" and "../libs/lib.blend" in e.message and str(linked[key]) in str(e)
    if key == "via":
        assert "through mid.blend" in e.message
    assert list((tmp_path / "logs").iterdir()) == []


@pytest.mark.parametrize("key", ["inside", "inside_z"])
def test_library_beside_the_file_is_allowed(linked, key):
    check = check_libraries(linked[key])
    assert check.info.libraries == ["//lib.blend"] and check.missing == []


def test_missing_outside_library_is_a_warning_not_a_refusal(tmp_path):
    (tmp_path / "in").mkdir()
    p = tmp_path / "in" / "a.blend"
    p.write_bytes(classic_blend(["//../gone/lib.blend", "C:\\\\Users\\\\x\\\\lib.blend"]))
    check = check_libraries(p)
    assert check.missing == ["//../gone/lib.blend", "C:\\\\Users\\\\x\\\\lib.blend"]
    assert all("does not exist" in w for w in check.warnings())
    (tmp_path / "gone").mkdir()
    (tmp_path / "gone" / "lib.blend").write_bytes(b"x")
    assert _err(check_libraries, p).reason == "uri_escape"


@pytest.mark.parametrize("lib", ["//..\\\\secret.blend", "/{secret}", "//sub/../../secret.blend", "//link.blend"])
def test_escapes_by_backslash_absolute_dotdot_and_symlink(tmp_path, lib):
    (tmp_path / "in").mkdir()
    secret = tmp_path / "secret.blend"
    secret.write_bytes(classic_blend([]))
    (tmp_path / "in" / "link.blend").symlink_to(secret)
    p = tmp_path / "in" / "a.blend"
    p.write_bytes(classic_blend([lib.format(secret=str(secret).lstrip("/"))]))
    assert _err(check_libraries, p).reason == "uri_escape"


def test_nested_libraries_are_followed_inside_the_folder(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "secret.blend").write_bytes(classic_blend([]))
    (tmp_path / "in" / "b.blend").write_bytes(classic_blend(["//../secret.blend"], 4, False))
    (tmp_path / "in" / "a.blend").write_bytes(classic_blend(["//b.blend", "//a.blend"]))  # itself: no loop
    e = _err(check_libraries, tmp_path / "in" / "a.blend")
    assert e.reason == "uri_escape" and "through b.blend" in e.message


def _damaged(tmp_path, name: str, data: bytes):
    p = tmp_path / name
    p.write_bytes(data)
    return _err(read_blend, p)


def test_damaged_containers_fail_with_a_reason(tmp_path):
    good = classic_blend(["//x.blend"])
    cases = {
        "truncated.blend": (good[: len(good) // 2], "truncated"),
        "no_endb.blend": (good[:-24], "truncated"),
        "garbage.blend": (b"BLENDER-v300" + bytes(range(256)) * 8, "truncated"),
        "not_blend.blend": (b"PK\x03\x04" + bytes(64), "parse_error"),
        "bad_header.blend": (b"BLENDER?v300" + bytes(64), "parse_error"),
        "new_header_bad.blend": (b"BLENDER17-02v0500" + bytes(64), "parse_error"),
        "zstd_garbage.blend": (b"\x28\xb5\x2f\xfd" + bytes(range(200)), "parse_error"),
        "gzip_cut.blend": (gzip.compress(good)[:100], "truncated"),
    }
    big = bytearray(good)
    struct.pack_into("<i", big, 12 + 4, 1 << 30)  # the first block claims 1 GiB
    cases["oversized_block.blend"] = (bytes(big), "truncated")
    neg = bytearray(good)
    struct.pack_into("<i", neg, 12 + 4, -5)
    cases["negative_block.blend"] = (bytes(neg), "parse_error")
    for name, (data, reason) in cases.items():
        e = _damaged(tmp_path, name, data)
        assert e.reason in {reason, "parse_error"} and name in str(e), (name, e)
        assert e.reason == reason, (name, e)


def test_limits_on_blocks_library_struct_and_inflated_size(tmp_path):
    p = tmp_path / "many.blend"
    p.write_bytes(classic_blend([], extra_blocks=50))
    assert _err(read_blend, p, max_blocks=20).reason == "too_large"
    bomb = tmp_path / "bomb.blend"
    bomb.write_bytes(gzip.compress(classic_blend(["//x.blend"], filler_bytes=8 << 20)))  # 8 KB inflating to 8 MB
    import dataclasses

    small = dataclasses.replace(DEFAULT_LIMITS, max_file_bytes=1 << 20)
    assert _err(read_blend, bomb, small).reason == "too_large"
    assert read_blend(bomb).libraries == ["//x.blend"]
    wrong = bytearray(classic_blend(["//x.blend"]))
    at = wrong.index(b"LI\0\0")
    struct.pack_into("<i", wrong, at + 4 + 4 + 8, 7)  # the LI block names struct 7 (there is one)
    p.write_bytes(bytes(wrong))
    assert _err(read_blend, p).reason == "parse_error"


def test_zstd_without_zstandard_is_a_clear_refusal(linked, monkeypatch):
    monkeypatch.setitem(sys.modules, "zstandard", None)
    monkeypatch.setitem(sys.modules, "compression", None)
    e = _err(read_blend, linked["outside_z"])
    assert e.reason == "missing_dependency" and "mobjaverse[blend]" in e.message


def test_shared_blend_assets_still_ingest(tmp_path):
    """The real .blend files pass the check; glTF-Blender-IO's links a library of its author's machine (a Windows
    path and ``//..\\pbr_node``), which does not exist here: a warning, and the file ingests."""
    from mobjaverse.readers.blender import BlenderPool
    from tests.conftest import asset
    from tests.readers.blender_helpers import BLENDER

    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    names = ["00_parented_to_bone_and_animated.blend", "03_skinned_cylinder.blend", "parent_is_skined.blend"]
    paths = [asset(f"blend/{n}") for n in names]
    with BlenderPool(workers=1, timeout_s=120, log_dir=tmp_path / "logs") as pool:
        results = {p.name: r for p, r in pool.imap(paths)}
        assert len(pool.asset_times) == 3
    for name, r in results.items():
        assert not isinstance(r, Exception), (name, r)
        assert r.assets and (r.clips or name == "parent_is_skined.blend"), name
    warned = [w for w in results["03_skinned_cylinder.blend"].warnings if "does not exist" in w]
    assert len(warned) == 2 and "pbr_node" in warned[1]


def test_damaged_blender5_files(linked, tmp_path):
    """Variants of the files bpy 5 wrote: cut short (plain and zstd), a block claiming more than the file,
    garbage after the header; each fails before Blender with its reason, the file named."""
    zstandard = pytest.importorskip("zstandard")
    plain = linked["outside"].read_bytes()
    raw = zstandard.ZstdDecompressor().stream_reader(linked["outside_z"].read_bytes(), read_across_frames=True)
    inflated = raw.read()
    assert inflated.startswith(b"BLENDER17-01v0500")
    big = bytearray(plain)
    struct.pack_into("<q", big, 17 + 4 + 4 + 8, 1 << 40)  # the first block's 64-bit length: 1 TiB
    cases = {
        "cut.blend": (plain[: len(plain) * 2 // 3], "truncated"),
        "cut_z.blend": (linked["outside_z"].read_bytes()[:-500], "truncated"),
        "oversized.blend": (bytes(big), "truncated"),
        "garbage.blend": (plain[:17] + bytes(range(256)) * 40, "truncated"),
        "recompressed.blend": (gzip.compress(inflated), None),
    }
    for name, (data, reason) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        if reason is None:
            assert read_blend(p).libraries == ["//../libs/lib.blend"]
            continue
        e = _err(read_blend, p)
        assert e.reason == reason and name in str(e), (name, e)

"""The dispatcher's contract: every reader runs under one guard, so failures keep a reason code."""

from __future__ import annotations

import logging
import sys
import types

import pytest

from mobjaverse.data import InvalidData, ReadResult
from mobjaverse.readers import READERS, read_file
from mobjaverse.readers.base import IngestError, Limits, read_guarded

from .gltf_fixtures import skinned_chain


@pytest.fixture
def fake_reader(monkeypatch):
    """A reader for ``.fake`` files that raises whatever the file names (as readers' bugs would)."""
    mod = types.ModuleType("fake_dispatch_reader")

    def read_fake(path, *, fps=30.0, limits=None, **options):
        kind = path.read_text().strip()
        if kind == "invalid":
            raise InvalidData("not_topologically_sorted", "parents out of order")
        if kind == "key":
            raise KeyError("HIERARCHY")
        if kind == "value":
            raise ValueError("could not convert string to float: 'x'")
        if kind == "bug":
            raise RuntimeError("a reader bug")
        return ReadResult([], [], ["one warning"])

    mod.read_fake = read_fake
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setitem(READERS, ".fake", ("native", f"{mod.__name__}:read_fake"))
    return read_fake


@pytest.mark.parametrize(
    "kind, reason", [("invalid", "not_topologically_sorted"), ("key", "parse_error"), ("value", "parse_error")]
)
def test_read_file_guards_every_reader(tmp_path, fake_reader, kind, reason):
    p = tmp_path / f"{kind}.fake"
    p.write_text(kind)
    with pytest.raises(IngestError) as info:
        read_file(p)
    assert info.value.reason == reason and info.value.path == str(p)


def test_a_real_bug_is_not_hidden(tmp_path, fake_reader):
    p = tmp_path / "bug.fake"
    p.write_text("bug")
    with pytest.raises(RuntimeError):
        read_file(p)


def test_warnings_are_logged_once_under_nested_guards(tmp_path, fake_reader, caplog):
    p = tmp_path / "ok.fake"
    p.write_text("ok")
    with caplog.at_level(logging.WARNING):
        read_guarded(p, "fake", read_file, p)  # the dispatcher's guard nested in another one
    assert [r.getMessage() for r in caplog.records].count(f"{p}: one warning") == 1


def test_gltf_warning_logged_once_through_the_dispatcher(tmp_path, caplog):
    b = skinned_chain(2)
    b.doc.pop("animations", None)  # a skin nothing animates: the reader warns
    p = b.save_glb(tmp_path / "still.glb")
    with caplog.at_level(logging.WARNING):
        read_file(p)
    assert sum("no animation moves it" in r.getMessage() for r in caplog.records) == 1


def test_limits_check_is_the_one_wording(tmp_path):
    lim = Limits(max_joints=3)
    lim.check("joints", 3, tmp_path)
    with pytest.raises(IngestError) as info:
        lim.check("joints", 4, tmp_path / "x.glb", "skin 0")
    assert info.value.reason == "too_large"
    assert info.value.message == "skin 0: 4 joints exceed the limit of 3"
    with pytest.raises(AttributeError):
        lim.check("bananas", 1)
    p = skinned_chain(4).save_glb(tmp_path / "big.glb")
    with pytest.raises(IngestError) as info:
        read_file(p, limits=Limits(max_joints=2))
    assert info.value.message.endswith("joints exceed the limit of 2")

"""Fixtures shared by the Blender reader tests: one pool of two Blender workers and the scenes Blender builds,
each made once per test module that asks for them (modules that need another pool define their own)."""

from __future__ import annotations

import pytest

from mobjaverse.readers.blender import BlenderPool
from tests.readers.blender_helpers import build_scenes


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    """Two Blender workers, 120 s per asset, logs in a temporary folder."""
    with BlenderPool(workers=2, timeout_s=120, log_dir=tmp_path_factory.mktemp("blender_logs")) as p:
        yield p


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """The fixture scenes of ``blender_scenes.py`` (see :func:`~tests.readers.blender_helpers.build_scenes`)."""
    return build_scenes(tmp_path_factory.mktemp("blender_scenes"))

"""Shared pieces of the Blender tests: the skip marker, a module-scoped pool and the fixture builder."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from mobjaverse.readers.blender import BlenderPool, blender_python

BLENDER = blender_python()
SCENES = Path(__file__).with_name("blender_scenes.py")
POSE_REFERENCE = Path(__file__).with_name("blender_pose_reference.py")

needs_blender = [
    pytest.mark.blender,
    pytest.mark.skipif(BLENDER is None, reason="no Blender environment (make install-blender)"),
]


def ingest(pool: BlenderPool, path, fps: float = 30.0):
    """One file through ``pool``: its ReadResult or IngestError."""
    ((_, result),) = list(pool.imap([Path(path)], fps=fps))
    return result


def blender_pose(path: Path, out: Path) -> dict:
    """Blender's own evaluated world positions of ``path`` as it plays (``blender_pose_reference.py``)."""
    cmd = [str(BLENDER), str(POSE_REFERENCE), str(path), str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(out.read_text())


def build_scenes(out: Path) -> dict[str, Path]:
    """Run ``blender_scenes.py`` in the Blender environment; returns the fixture paths and marker paths."""
    paths = {"text_marker": out / "text_block_ran", "driver_marker": out / "driver_ran"}
    cmd = [str(BLENDER), str(SCENES), str(out), str(paths["text_marker"]), str(paths["driver_marker"])]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for name in ("hostile", "mesh_only", "two_rigs", "nla_timing", "props"):
        paths[name] = out / f"{name}.blend"
        assert paths[name].is_file()
    for name in ("nla_timing", "props"):
        assert (out / f"{name}.fbx").is_file()
    paths["light_rig"] = out / "light_rig.fbx"
    paths["light_rig_stock"] = out / "light_rig_stock_import.txt"
    return paths

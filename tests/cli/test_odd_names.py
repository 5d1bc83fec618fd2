"""File names that are not UTF-8, through ``mobjaverse ingest``: each costs at most its own row, never the batch,
and every row names its file so that its exact bytes come back (native readers and Blender)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import synthetic
from mobjaverse.ingest_plan import lossless_name, name_bytes
from mobjaverse.shards import ShardReader
from mobjaverse.writers.gltf import write_gltf
from tests.conftest import ASSETS, REPO
from tests.readers.blender_helpers import needs_blender
from tests.readers.npz_fixtures import npz_arrays


def _mobjaverse(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def _put(folder: Path, raw_name: bytes, src: Path | None = None) -> Path:
    """Copy ``src`` into ``folder`` under the file name of bytes ``raw_name`` (folders in it made)."""
    dest = Path(os.fsdecode(os.fsencode(folder) + b"/" + raw_name))
    dest.parent.mkdir(parents=True, exist_ok=True)
    if src is not None:
        shutil.copyfile(src, dest)
    return dest


def _need(*rel: str) -> list[Path]:
    paths = [ASSETS / r for r in rel]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real assets {missing} are absent")
    return paths


def _rows(out: Path) -> tuple[dict[bytes, dict], dict[bytes, dict]]:
    """Clips and failure rows of an ingest folder, keyed by the bytes their ``source_path`` names."""
    res = _mobjaverse("failures", str(out), "--json")
    assert res.returncode == 0, res.stderr
    failures = {name_bytes(r["source_path"]): r for r in json.loads(res.stdout or "[]")}
    clips = {name_bytes(r["source_path"]): r for r in ShardReader(out, columns=["source_path", "clip_name"])}
    return clips, failures


def test_escaping_round_trips_exact_bytes():
    for raw in (b"caf\xe9.bvh", b"a\\xe9.bvh", b"a\\\\b\xff\\x.glb", "naïve/ok.dae".encode(), b"\xc3", b"x\\"):
        text = lossless_name(os.fsdecode(raw))
        text.encode("utf-8")  # every table can hold it
        assert name_bytes(text) == raw, (raw, text)
    assert lossless_name("plain/name.glb") == "plain/name.glb"


def test_native_readers_odd_names_cost_no_batch(tmp_path):
    bvh, dae, usd = _need("bvh/01_01.bvh", "dae/letter-f-animated.dae", "usd/lbs.usda")
    src = tmp_path / "in"
    clip = synthetic.make_clip(0, num_joints=6, num_frames=12)
    write_gltf(clip, _put(src, b"good.glb"), synthetic.make_asset(clip))
    _put(src, b"good.bvh", bvh)
    odd_bvh = _put(src, b"caf\xe9.bvh", bvh)
    with open(odd_bvh, "a") as f:
        f.write("\n")  # other bytes than good.bvh: not a duplicate
    clip2 = synthetic.make_clip(1, num_joints=7, num_frames=12)
    write_gltf(clip2, _put(src, b"sk\xff.glb"), synthetic.make_asset(clip2))
    _put(src, b"f\xe9 \\x41.dae", dae)  # an odd byte and a literal backslash
    _put(src, b"lbs\xe9.usda", usd)
    np.savez(_put(src, b"rel/\xe9ab/raw_data.npz"), **npz_arrays(0))
    out = tmp_path / "out"
    res = _mobjaverse("ingest", str(src), "--out", str(out))
    assert "Traceback" not in res.stderr and "codec can't" not in res.stderr, res.stderr
    assert res.returncode == 0, res.stderr
    clips, failures = _rows(out)
    assert {
        b"good.glb",
        b"good.bvh",
        b"caf\xe9.bvh",
        b"sk\xff.glb",
        b"f\xe9 \\x41.dae",
        b"rel/\xe9ab/raw_data.npz",
    } <= set(clips), sorted(clips)
    assert clips[b"caf\xe9.bvh"]["clip_name"] == "caf\\xe9"  # a name taken from the file name, escaped alike
    # pxr opens only UTF-8 paths: the USD file is one failure row that says so, found again by its bytes
    assert set(failures) == {b"lbs\xe9.usda"}, failures
    assert failures[b"lbs\xe9.usda"]["reason"] == "unsupported_name"
    for raw in [*clips, *failures]:  # every recorded name leads back to its file
        assert Path(os.fsdecode(os.fsencode(src) + b"/" + raw)).is_file(), raw


@needs_blender[0]
@needs_blender[1]
def test_blender_readers_odd_names_cost_no_batch(tmp_path):
    bvh, fbx, old_fbx, blend = _need(
        "bvh/01_01.bvh",
        "fbx/maya_game_sausage_7500_binary_wiggle.fbx",
        "fbx/max7_skin_5000_binary.fbx",
        "blend/03_skinned_cylinder.blend",
    )
    src = tmp_path / "in"
    _put(src, b"good.bvh", bvh)
    _put(src, b"m\xe9.fbx", fbx)
    _put(src, b"c\xe9.blend", blend)
    _put(src, b"old\xe9.fbx", old_fbx)  # FBX 3000: Blender refuses it, and its log is named too
    clip = synthetic.make_clip(1, num_joints=7, num_frames=12)
    write_gltf(clip, _put(src, b"sk\xff.glb"), synthetic.make_asset(clip))
    _put(src, b"caf\xe9.bvh", bvh).open("a").write("\n")
    out = tmp_path / "out"
    res = _mobjaverse("ingest", str(src), "--out", str(out), "--engine", "blender")
    assert "codec can't" not in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert res.returncode == 0, res.stderr
    clips, failures = _rows(out)
    assert {b"good.bvh", b"m\xe9.fbx", b"c\xe9.blend", b"sk\xff.glb", b"caf\xe9.bvh"} <= set(clips), sorted(clips)
    assert clips[b"caf\xe9.bvh"]["clip_name"] == "caf\\xe9"  # as the native reader names it
    assert set(failures) == {b"old\xe9.fbx"}, failures
    log = failures[b"old\xe9.fbx"]["log_path"]
    assert log and Path(log).is_file(), log  # the log it names exists under that name

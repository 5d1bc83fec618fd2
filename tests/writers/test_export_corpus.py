"""Every clip exports to a glTF the Khronos validator passes and Blender opens as an animated character.

The corpus: the shared assets (every format, ingested once with ``mobjaverse ingest`` and curated once with the
default pipeline, which binds procedural textures), the generated creatures (written as BVH and ingested), a
generated ingest folder with skinned assets, and a generated asset whose source left vertices unweighted.
Each clip goes through ``mobjaverse export`` as GLB; one validator run and one Blender process check them all.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import records, synthetic
from mobjaverse.cli import main
from mobjaverse.data import Asset, Skin
from mobjaverse.publish.layout import final_clip_table
from mobjaverse.render.posing import gl_uvs, load_texture
from mobjaverse.shards import ShardReader, ShardWriter
from mobjaverse.synthetic.creatures import CREATURES, make_creature
from mobjaverse.writers.bvh import write_bvh
from mobjaverse.writers.export import clip_asset
from tests.conftest import ASSETS
from tests.interface_helpers import REPO, validate_gltf
from tests.readers.blender_helpers import BLENDER

HERE = Path(__file__).parent
WEIGHTLESS = 60  # vertices of the generated asset left with no weight
_ENTRY = "import sys; from mobjaverse.cli import main; sys.exit(main())"


def _cli(*args: str, timeout: float = 600) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    res = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO)
    assert res.returncode == 0, (args, res.stdout[-2000:], res.stderr[-3000:])


def _weightless_folder(root: Path) -> Path:
    """An ingest-like folder with one generated skinned asset whose first vertices carry no weight."""
    clip = synthetic.make_clip(0, num_joints=10, num_frames=24, seed=11)
    asset = synthetic.make_asset(clip)
    w = asset.skin.weights.copy()
    w[:WEIGHTLESS] = 0
    asset = Asset(asset.asset_id, asset.skeleton, asset.provenance, asset.mesh, Skin(asset.skin.joints, w, 10))
    with ShardWriter(root, "clips", prefix="part") as clips, ShardWriter(root, "assets", prefix="part") as assets:
        clips.write(records.clip_to_row(clip))
        assets.write(records.asset_to_row(asset))
    return root


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, curated_small) -> dict[str, Path]:
    """Dataset folders by name: generated always, the shared assets ingested and curated when present."""
    from mobjaverse.synthetic.defects import make_dataset

    root = tmp_path_factory.mktemp("corpus")
    bvh = root / "creature_files"
    bvh.mkdir()
    for name in CREATURES:
        write_bvh(make_creature(name), bvh / f"{name}.bvh")
    script = Path(sys.executable).with_name("mobjaverse")  # the installed command, else its entry point
    mobjaverse = [str(script)] if script.is_file() else [sys.executable, "-c", _ENTRY]
    _cli(*mobjaverse, "ingest", str(bvh), "--out", str(root / "creatures"), "--workers", "1", "-q")
    make_dataset(root / "synthetic", num_clips=8, num_joints=12, num_frames=20, seed=4, defects=False)
    sets = {
        "creatures": root / "creatures",
        "synthetic": root / "synthetic",
        "synthetic_curated": curated_small,
        "weightless": _weightless_folder(root / "weightless"),
    }
    if ASSETS.is_dir():
        _cli(*mobjaverse, "ingest", str(ASSETS), "--out", str(root / "shared"), "--workers", "1", "-q")
        pipelines = [sys.executable, "-m", "mobjaverse_pipelines", "run"]
        _cli(*pipelines, "--input", str(root / "shared"), "--output", str(root / "shared_curated"), "--workers", "1")
        sets["shared"], sets["shared_curated"] = root / "shared", root / "shared_curated"
    return sets


@pytest.fixture(scope="module")
def exports(corpus, tmp_path_factory) -> list[dict]:
    """Every clip of every corpus folder exported by ``mobjaverse export`` (``{"path", "dataset", "index",
    "joints", "frames", "fps", "mesh"}`` each)."""
    out = tmp_path_factory.mktemp("exports")
    rows = []
    for name, root in corpus.items():
        reader = ShardReader(final_clip_table(root))
        assert len(reader), name
        for i in range(len(reader)):
            clip = reader.clip(i)
            path = out / f"{name}_{i}.glb"
            assert main(["export", str(root), str(i), "--out", str(path), "-q"]) == 0, (name, i)
            has_mesh = clip_asset(final_clip_table(root), clip) is not None
            rows.append(
                {
                    "path": path,
                    "dataset": name,
                    "index": i,
                    "joints": clip.skeleton.num_joints,
                    "frames": clip.motion.num_frames,
                    "fps": clip.motion.fps,
                    "mesh": has_mesh,
                }
            )
    return rows


@pytest.fixture(scope="module")
def blender(exports) -> dict[str, dict]:
    """What one Blender process made of every export, by path."""
    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    cmd = [str(BLENDER), str(HERE / "blender_export_check.py"), "--", *(str(e["path"]) for e in exports)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    got = [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]
    return {r["path"]: r for r in got}


def test_every_export_validates_without_errors_or_warnings(exports):
    reports = validate_gltf(*(e["path"] for e in exports))
    assert len(reports) == len(exports)
    bad = {}
    for r in reports:
        if r["errors"] or r["warnings"]:
            bad[Path(r["path"]).name] = dict(Counter(m["code"] for m in r["messages"] if m["severity"] <= 1))
    assert not bad, bad
    names = {e["dataset"] for e in exports}
    assert {"creatures", "synthetic", "synthetic_curated", "weightless"} <= names


def _glb_json(path: Path) -> dict:
    data = path.read_bytes()
    (length,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + length])


def test_weightless_vertices_are_bound_to_their_nearest_joint(exports):
    (e,) = [e for e in exports if e["dataset"] == "weightless"]
    doc = _glb_json(e["path"])
    (node,) = [n for n in doc["nodes"] if "mesh" in n]
    assert node["extras"] == {"weightless_vertices": WEIGHTLESS, "weightless_vertices_bound_to": "nearest_joint"}


@pytest.mark.blender
def test_blender_imports_every_export_as_an_animated_character(exports, blender):
    for e in exports:
        r = blender[str(e["path"])]
        where = (e["dataset"], e["index"], r)
        assert r["armatures"] == 1 and r["bones"] == [e["joints"]], where
        assert r["action"] is not None, where
        one_frame = 1 / r["scene_fps"]
        assert abs(r["seconds"] - (e["frames"] - 1) / e["fps"]) <= one_frame + 1e-6 or e["frames"] == 1, where
        if e["mesh"]:
            assert r["skinned_meshes"] == 1 and r["unmoved_vertices"] == [0], where  # every vertex follows a joint
        else:
            assert r["skinned_meshes"] == 0, where


def _preview_part_colours(root: Path, index: int) -> dict[str, tuple[int, int, int]]:
    """The colour the renderer's previews give each body part: the texture at the renderer's (OpenGL) UVs of the
    vertices each joint weighs most, the most common colour per joint name."""
    table = final_clip_table(root)
    clip = ShardReader(table).clip(index)
    asset = clip_asset(table, clip)
    tex, uv = load_texture(asset), gl_uvs(asset)
    h, w = tex.shape[:2]
    x = np.clip((uv[:, 0] % 1.0 * w).astype(int), 0, w - 1)
    y = np.clip(((1.0 - uv[:, 1] % 1.0) * h).astype(int), 0, h - 1)  # image rows run from the top
    rgb = tex[y, x, :3]
    part = asset.skin.joints[np.arange(len(uv)), np.argmax(asset.skin.weights, axis=1)]
    names = clip.skeleton.joint_names or [f"joint{i}" for i in range(clip.skeleton.num_joints)]  # the writer's
    out = {}
    for j in np.unique(part):
        c = Counter(map(tuple, rgb[part == j].tolist()))
        out[names[j]] = c.most_common(1)[0][0]
    return out


def _bound_clips(corpus: dict[str, Path], name: str) -> list[int]:
    root = corpus[name]
    table = final_clip_table(root)
    reader = ShardReader(table)
    found = []
    for i in range(len(reader)):
        a = clip_asset(table, reader.clip(i))
        if a is not None and a.skin is not None and "texture_binding" in a.meta:
            found.append(i)
    return found


@pytest.mark.blender
@pytest.mark.parametrize("name", ["synthetic_curated", "shared_curated"])
def test_bound_texture_colours_agree_with_the_preview_per_body_part(corpus, exports, blender, name):
    """Blender's texture colour on each body part of an export equals the preview's colour of that part."""
    if name not in corpus:
        pytest.skip(f"real assets folder {ASSETS} is absent")
    bound = _bound_clips(corpus, name)
    assert bound, f"no clip of {name} has a bound texture"
    if name == "shared_curated":  # the Kenney runner: many parts, the one whose colours were shuffled
        by_joints = sorted(
            bound, key=lambda i: -ShardReader(final_clip_table(corpus[name])).clip(i).skeleton.num_joints
        )
        bound = by_joints[:1]
    else:
        bound = bound[:2]
    for i in bound:
        (e,) = [e for e in exports if e["dataset"] == name and e["index"] == i]
        want = _preview_part_colours(corpus[name], i)
        (got,) = blender[str(e["path"])]["part_colours"]
        assert set(got) == set(want), (name, i)
        wrong = {}
        for part, rgb in want.items():
            top = got[part][0]  # the most common colour Blender shows on that part
            if max(abs(a - b) for a, b in zip(top[:3], rgb, strict=True)) > 3:
                wrong[part] = (top[:3], rgb)
        assert not wrong, (name, i, f"{len(wrong)} of {len(want)} parts differ (Blender, preview)", wrong)


@pytest.mark.blender
def test_a_gltf_read_through_blender_exports_its_uvs_as_the_native_reader_does(tmp_path):
    """Blender's UVs have their origin at the bottom left whatever the source: the export flips them back."""
    from mobjaverse.readers.gltf import read_gltf
    from tests.conftest import asset

    if BLENDER is None:
        pytest.skip("no Blender environment (make install-blender)")
    fox = asset("gltf/Fox.glb")
    meshes = {}
    for engine in ("native", "blender"):
        args = ["ingest", str(fox), "--out", str(tmp_path / engine), "--engine", engine, "--workers", "1", "-q"]
        assert main(args) == 0
        assert main(["export", str(tmp_path / engine), "0", "--out", str(tmp_path / f"{engine}.glb"), "-q"]) == 0
        meshes[engine] = read_gltf(tmp_path / f"{engine}.glb").assets[0].mesh
    a, b = meshes["native"], meshes["blender"]
    d = ((b.vertices[:, None] - a.vertices[None]) ** 2).sum(-1)  # (Nb, Na)
    assert np.sqrt(d.min(1)).max() < 1e-3 * np.ptp(a.vertices, 0).max()
    same_place = d <= d.min(1, keepdims=True) + 1e-8  # a vertex on a UV seam has copies at its place
    uv_gap = np.where(same_place, np.abs(b.uvs[:, None] - a.uvs[None]).max(-1), np.inf).min(1)
    assert (uv_gap < 1e-3).mean() > 0.99, f"{(uv_gap >= 1e-3).mean():.2%} of the vertices have other UVs"

"""The published folder as the Hub's readers see it: typed arrays of the clip's shapes and a preview per row.

Everything is read in a fresh interpreter that imports no project package, through the command line's output.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from mobjaverse import synthetic
from mobjaverse.records import clip_to_row
from mobjaverse.render.output import clip_folder
from mobjaverse.shards import ShardWriter
from tests.interface_helpers import run_python

pytest.importorskip("datasets")
pytest.importorskip("duckdb")
pytest.importorskip("polars")
PIL = pytest.importorskip("PIL.Image")

#: Colour of each clip's stand-in contact sheet, so that a decoded preview can be matched to its row.
COLOURS = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (200, 200, 30)]

READ = r"""
import json, sys
import numpy as np
out, cache = sys.argv[1], sys.argv[2]
import datasets, duckdb, polars as pl
ds = datasets.load_dataset(out, split="train", cache_dir=cache)
res = {"features": {k: repr(v) for k, v in ds.features.items() if k.endswith("_list") or k == "preview"}}
rows = []
npds = ds.with_format("numpy")
for i in range(len(ds)):
    r = npds[i]
    rows.append({"clip_id": str(r["clip_id"]),
                 **{k: [str(r[k].dtype), list(r[k].shape)] for k in ds.features if k.endswith("_list")}})
res["numpy"] = rows
img = ds[0]["preview"]
res["preview"] = {"type": type(img).__module__ + "." + type(img).__name__, "size": list(img.size),
                  "pixel": list(img.convert("RGB").getpixel((2, 2))), "clip_id": ds[0]["clip_id"]}
res["no_preview"] = [r["clip_id"] for r in ds if r["preview"] is None]
q = f"SELECT clip_id, rotations_list[3][2] FROM read_parquet('{out}/data/train-*.parquet') ORDER BY clip_id"
res["duckdb"] = [[c, [float(x) for x in v]] for c, v in duckdb.sql(q).fetchall()]
df = pl.read_parquet(f"{out}/data/train-*.parquet")
res["polars"] = {k: str(df.schema[k]) for k in ("rotations_list", "offsets_list", "rest_rotations_list",
                                               "rest_positions_list", "joint_skin_weight_list")}
res["project_modules"] = sorted(m for m in sys.modules if m.split(".")[0] in ("mobjaverse", "mobjaverse_pipelines",
                                                                              "mobjaverse_schemas", "topocap_model"))
print(json.dumps(res))
"""


def _curated_with_previews(root: Path, n: int = 4, first_preview: str | None = None) -> list:
    """A curated clip table whose clips name rendered contact sheets (the last clip has none; ``first_preview``
    replaces the first clip's)."""
    clips = []
    with ShardWriter(root, "clips") as w:
        for i in range(n):
            c = synthetic.make_clip(i, num_joints=5 + 3 * i, num_frames=12 + i, seed=i)
            meta = {"split": "train"}
            if i < n - 1:
                folder = root / "renders" / clip_folder(c.clip_id)
                folder.mkdir(parents=True)
                PIL.new("RGB", (64 + i, 32), COLOURS[i]).save(folder / "contact_sheet.png")
                meta["preview"] = f"renders/{folder.name}" if i or first_preview is None else first_preview
            c = c.replace(meta_update=meta)
            w.write(clip_to_row(c))
            clips.append(c)
    return clips


def test_lists_are_typed_arrays_and_previews_are_images(tmp_path):
    cur = tmp_path / "cur"
    clips = _curated_with_previews(cur)
    out = tmp_path / "pub"
    r = run_python(["-m", "mobjaverse.cli", "publish", str(cur), "--out", str(out), "--lists", "-q"])
    assert r.returncode == 0, r.stderr[-2000:]
    res = subprocess.run(
        [sys.executable, "-I", "-c", READ, str(out), str(tmp_path / "hf")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["project_modules"] == []
    by_id = {c.clip_id: c for c in clips}
    for row in got["numpy"]:  # with_format("numpy"): float32 arrays in the clip's own shapes
        c = by_id[row["clip_id"]]
        t, j = c.motion.rotations.shape[:2]
        assert row["rotations_list"] == ["float32", [t, j, 4]]
        assert row["offsets_list"] == ["float32", [t, j, 3]]
        assert row["rest_rotations_list"] == ["float32", [j, 4]]
        assert row["rest_positions_list"] == ["float32", [j, 3]]
        assert row["joint_skin_weight_list"] == ["float32", [j]]
    for clip_id, q in got["duckdb"]:  # SQL indexes one joint's quaternion (1-based: frame 3, joint 2)
        np.testing.assert_allclose(q, by_id[clip_id].motion.rotations[2, 1], rtol=0, atol=1e-7)
    assert got["polars"]["rotations_list"] == "List(List(Array(Float32, shape=(4,))))"
    assert got["polars"]["rest_positions_list"] == "List(Array(Float32, shape=(3,)))"
    assert got["polars"]["joint_skin_weight_list"] == "List(Float32)"
    assert "Image" in got["features"]["preview"]
    pv = got["preview"]
    assert pv["type"].startswith("PIL.")  # datasets decodes the column to PIL images
    i = [c.clip_id for c in clips].index(pv["clip_id"])
    assert pv["size"] == [64 + i, 32] and pv["pixel"] == list(COLOURS[i])  # its own clip's sheet
    assert got["no_preview"] == [clips[-1].clip_id]  # no render: a null image, not a failure


def test_values_and_blobs_agree_and_escapes_are_refused(tmp_path):
    from mobjaverse.publish import publish

    outside = tmp_path / "secret"
    outside.mkdir()
    PIL.new("RGB", (8, 8)).save(outside / "contact_sheet.png")
    cur = tmp_path / "cur"
    clips = _curated_with_previews(cur, n=3, first_preview="../secret")  # names a file outside the folder
    publish(cur, tmp_path / "pub", lists=True)
    t = pq.read_table(tmp_path / "pub" / "data")
    by_id = {c.clip_id: c for c in clips}
    for row in t.to_pylist():
        c = by_id[row["clip_id"]]
        np.testing.assert_array_equal(np.asarray(row["rotations_list"], np.float32), c.motion.rotations)
        np.testing.assert_array_equal(np.asarray(row["offsets_list"], np.float32), c.motion.offsets)
        np.testing.assert_array_equal(np.asarray(row["rest_positions_list"], np.float32), c.skeleton.rest_positions)
    assert [r["preview"] is None for r in t.to_pylist() if r["clip_id"] == clips[0].clip_id] == [True]
    hf = json.loads(t.schema.metadata[b"huggingface"])["info"]["features"]
    assert hf["preview"] == {"_type": "Image"} and hf["rotations_list"]["feature"]["feature"]["length"] == 4

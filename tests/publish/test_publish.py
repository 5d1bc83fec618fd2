"""``mobjaverse publish``: the Hub-ready folder, read by datasets, duckdb and polars without project code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from mobjaverse.cli import main
from mobjaverse.publish import final_clip_table, publish
from mobjaverse.publish.card import hub_licence
from mobjaverse.shards import ShardReader, ShardWriter

pytest.importorskip("datasets")
pytest.importorskip("duckdb")
pytest.importorskip("polars")

#: Runs in a fresh interpreter (-I: no PYTHONPATH, no user site) and fails if any project package gets imported.
THIRD_PARTY_READERS = r"""
import json, sys
import numpy as np
out, cache = sys.argv[1], sys.argv[2]
info = json.load(open(f"{out}/meta/info.json"))
import datasets, duckdb, polars as pl
ds = datasets.load_dataset(out, cache_dir=cache)
res = {"datasets": {s: ds[s].num_rows for s in ds}}
row = ds["train"][0]
shape = [row[d] if isinstance(d, str) else d for d in info["columns"]["rotations"]["shape"]]
rot = np.frombuffer(row["rotations"], info["columns"]["rotations"]["dtype"]).reshape(shape)
res["first"] = {"clip_id": row["clip_id"], "rotations": rot.tolist()}
if "rotations_list" in row:
    res["first"]["rotations_list"] = np.asarray(row["rotations_list"], np.float32).tolist()
sql = f"SELECT split, count(*) FROM read_parquet('{out}/data/*.parquet') GROUP BY split"
res["duckdb"] = dict(duckdb.sql(sql).fetchall())
df = pl.read_parquet(f"{out}/data/*.parquet")
res["polars"] = {k: v for k, v in df.group_by("split").len().iter_rows()}
res["polars_frames"] = int(df["num_frames"].sum())
res["project_modules"] = sorted(m for m in sys.modules if m.split(".")[0] in ("mobjaverse", "mobjaverse_pipelines",
                                                                              "mobjaverse_schemas", "topocap_model"))
print(json.dumps(res))
"""


def _third_party(out: Path, tmp_path: Path) -> dict:
    res = subprocess.run(
        [sys.executable, "-I", "-c", THIRD_PARTY_READERS, str(out), str(tmp_path / "hf-cache")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _card(out: Path) -> tuple[dict, str]:
    text = (out / "README.md").read_text()
    assert text.startswith("---\n")
    head, body = text[4:].split("\n---\n", 1)
    return yaml.safe_load(head), body


@pytest.mark.parametrize("lists", [False, True])
def test_published_folder_reads_in_datasets_duckdb_polars(curated_small, tmp_path, lists):
    out = tmp_path / "pub"
    res = publish(curated_small, out, lists=lists)
    reader = ShardReader(final_clip_table(curated_small), "clips")
    want = {}
    for s in reader.read_column("split").to_pylist():
        want[s] = want.get(s, 0) + 1
    assert {k: v["clips"] for k, v in res.splits.items()} == want
    got = _third_party(out, tmp_path)
    assert got["project_modules"] == []
    assert got["datasets"] == want and got["duckdb"] == want and got["polars"] == want
    assert got["polars_frames"] == sum(reader.read_column("num_frames").to_pylist())
    clip = reader.clip(got["first"]["clip_id"])
    np.testing.assert_array_equal(np.asarray(got["first"]["rotations"], np.float32), clip.motion.rotations)
    if lists:
        np.testing.assert_array_equal(np.asarray(got["first"]["rotations_list"], np.float32), clip.motion.rotations)
    else:
        assert "rotations_list" not in got["first"]


def test_card_header_info_and_layout(curated_small, tmp_path):
    out = tmp_path / "pub"
    publish(curated_small, out, lists=True, name="Generated rigs")
    head, body = _card(out)
    assert head["license"] == "cc0-1.0" and head["pretty_name"] == "Generated rigs"
    files = head["configs"][0]["data_files"]
    assert [f["split"] for f in files] == ["train", "val_seen", "val_unseen"]
    for f in files:
        assert list(out.glob(f["path"])), f
    for section in (
        "## Splits",
        "## How to decode the arrays",
        "## Statistics",
        "## Licences and sources",
        "## How it was made",
        "np.frombuffer",
        "validate_tree",
    ):
        assert section in body, section
    for img in ("categories.png", "joints.png"):  # the report's plots, linked from the card
        assert (out / "images" / img).is_file() and f"(images/{img})" in body
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["columns"]["rotations"]["dtype"] == "float32"
    assert info["columns"]["rotations"]["shape_formula"] == "(num_frames, num_joints, 4)"
    assert info["columns"]["joint_skin_weight"]["shape_formula"] == "(num_joints,)"
    assert info["columns"]["rotations_list"]["type"] == "list<item: list<item: fixed_size_list<item: float>[4]>>"
    assert sum(s["clips"] for s in info["splits"].values()) == len(ShardReader(curated_small))
    assert json.loads((out / "meta" / "pipeline.json").read_text())["stages"][0][0] == "validate_tree"
    assert "source" not in json.loads((out / "meta" / "pipeline.json").read_text())  # no machine path
    t = pq.read_table(next((out / "data").glob("train-*.parquet")))
    assert t.schema.field("rotations_list").type.value_type.value_type.list_size == 4
    assert not any(p.startswith("/") for p in t.column("source_path").to_pylist())
    sources = (out / "meta" / "sources.csv").read_text().splitlines()
    assert sources[0].startswith("asset_id,source_path") and len(sources) > 1
    assert not (tmp_path / ".pub.partial").exists()


def test_mixed_licences_and_split_files(tmp_path):
    from mobjaverse import synthetic
    from mobjaverse.records import clip_to_row

    root = tmp_path / "cur"
    with ShardWriter(root, "clips") as w:
        for i in range(12):
            c = synthetic.make_clip(i, num_joints=5, num_frames=30)
            lic = ["CC-BY-4.0", "CC0-1.0", None][i % 3]
            prov = type(c.provenance)(f"/somewhere/src/{'ab'[i % 2]}/{i}.glb", c.provenance.sha256, "glb", lic, 30.0)
            w.write(clip_to_row(c.replace(provenance=prov, meta_update={"split": "train" if i < 9 else "test"})))
    out = tmp_path / "pub"
    res = publish(root, out, max_file_bytes=20_000)
    head, body = _card(out)
    assert head["license"] == "other" and head["license_link"] == "LICENSE.md"
    assert "CC-BY-4.0" in (out / "LICENSE.md").read_text() and "| unknown | 4 |" in body
    assert len(res.splits["train"]["files"]) > 1  # cut by size, named <split>-NNNNN-of-MMMMM
    n = len(res.splits["train"]["files"])
    assert res.splits["train"]["files"][0] == f"data/train-00000-of-{n:05d}.parquet"
    paths = set(pq.read_table(out / "data").column("source_path").to_pylist())
    assert paths == {f"{'ab'[i % 2]}/{i}.glb" for i in range(12)}  # relative to the sources' common folder
    assert hub_licence("CC BY 4.0") == "cc-by-4.0" and hub_licence("cc0") == "cc0-1.0" and hub_licence("x") is None


def test_publish_cli_errors(curated_small, tmp_path, capsys):
    assert main(["publish", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "missing" in capsys.readouterr().err
    assert main(["publish", str(curated_small), "--out", str(tmp_path / "o"), "--split", "nope"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "val_seen" in err and len(err.strip().splitlines()) == 1
    assert main(["publish", str(curated_small), "--out", str(tmp_path / "o"), "--split", "val_seen", "-q"]) == 0
    assert "published 1 clips" in capsys.readouterr().out
    assert main(["publish", str(curated_small), "--out", str(tmp_path / "o")]) == 2  # exists: refused
    assert "--overwrite" in capsys.readouterr().err
    assert main(["publish", str(curated_small), "--out", str(tmp_path / "o"), "--overwrite", "-q"]) == 0


def test_publish_real_assets(assets_dir, tmp_path):
    """Natively read shared assets, curated and published: the Hub's readers open the result."""
    from mobjaverse.ingest import IngestOptions, ingest
    from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline

    srcs = [assets_dir / d for d in ("gltf", "dae", "bvh") if (assets_dir / d).is_dir()]
    ingest(srcs, tmp_path / "ingest", options=IngestOptions(engine="native"), progress=False)
    Pipeline.from_yaml(DEFAULT_CONFIG).run(tmp_path / "ingest", tmp_path / "curated", LocalExecutor(1), progress=False)
    res = publish(tmp_path / "curated", tmp_path / "pub", lists=True)
    got = _third_party(tmp_path / "pub", tmp_path)
    assert got["datasets"] == {k: v["clips"] for k, v in res.splits.items()} == got["duckdb"]
    assert got["project_modules"] == []


def test_push_to_a_local_fake_hub(curated_small, tmp_path, monkeypatch, capsys):
    pytest.importorskip("huggingface_hub")
    from .fake_hub import FakeHub

    monkeypatch.setenv("HF_HUB_DISABLE_TELEMETRY", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    out = tmp_path / "pub"
    with FakeHub() as hub:
        rc = main(
            [
                "publish",
                str(curated_small),
                "--out",
                str(out),
                "--push",
                "me/rigs",
                "--endpoint",
                hub.url,
                "--token",
                "hf_fake",
                "-q",
            ]
        )
        err = capsys.readouterr().err
        assert rc == 0, (err, hub.requests)
    assert hub.repos["me/rigs"]["type"] == "dataset"
    local = sorted(str(p.relative_to(out).as_posix()) for p in out.rglob("*") if p.is_file())
    assert sorted(hub.files["me/rigs"]) == local
    assert hub.files["me/rigs"]["README.md"] == (out / "README.md").read_bytes()
    data = next(p for p in local if p.startswith("data/train-"))
    assert hub.files["me/rigs"][data] == (out / data).read_bytes()
    assert hub.card_headers and "configs:" in hub.card_headers[0]["content"]
    # an unreachable Hub: one line, exit 2, the folder kept
    rc = main(
        [
            "publish",
            str(curated_small),
            "--out",
            str(tmp_path / "pub2"),
            "--push",
            "me/rigs",
            "--endpoint",
            hub.url,
            "--token",
            "hf_fake",
            "-q",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "push to me/rigs failed" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "pub2" / "README.md").is_file()


def test_contact_sheet_where_previews_exist(curated_small, tmp_path):
    import shutil

    cur = tmp_path / "cur"
    shutil.copytree(curated_small, cur)
    shutil.copy(cur / "report" / "joints.png", cur / "report" / "contact_sheet.png")  # stands in for a render
    publish(cur, tmp_path / "pub")
    _, body = _card(tmp_path / "pub")
    assert "## Contact sheet" in body.splitlines() and "(images/contact_sheet.png)" in body
    assert (tmp_path / "pub" / "images" / "contact_sheet.png").is_file()
    _, plain = _card(publish(curated_small, tmp_path / "pub2").out)
    assert "## Contact sheet" not in plain.splitlines()


def test_assets_configuration_makes_characters(curated_small, tmp_path):
    from mobjaverse.records import row_to_asset, row_to_clip
    from mobjaverse.rig import asset_for_clip
    from mobjaverse.writers.gltf import write_gltf
    from tests.interface_helpers import assert_valid_gltf

    out = tmp_path / "pub"
    res = publish(curated_small, out, assets=True)
    head, body = _card(out)
    assert [c["config_name"] for c in head["configs"]] == ["default", "assets"] and "## Assets" in body
    assert res.assets and all((out / f).is_file() for f in res.assets)
    got = _third_party(out, tmp_path)  # the default configuration still loads alone
    assert got["project_modules"] == []
    import datasets

    a = datasets.load_dataset(str(out), "assets", split="train", cache_dir=str(tmp_path / "c2"))
    clips = datasets.load_dataset(str(out), split="train", cache_dir=str(tmp_path / "c2"))
    used = {
        r
        for s in ("train", "val_seen", "val_unseen")
        for r in datasets.load_dataset(str(out), split=s, cache_dir=str(tmp_path / "c2"))["asset_id"]
    }
    have = set(ShardReader(curated_small, "assets").ids)  # skeleton-only clips have no asset row
    assert set(a["asset_id"]) == used & have and len(a) < len(have)  # only the assets the clips use
    by_id = {r["asset_id"]: r for r in a}
    row = clips[0]
    asset = row_to_asset(by_id[row["asset_id"]])  # the Hub's rows go straight back into the data model
    clip = row_to_clip(row)
    p = write_gltf(clip, tmp_path / "char.glb", asset=asset_for_clip(asset, clip))
    assert_valid_gltf(p)
    assert json.loads((out / "meta" / "info.json").read_text())["assets"]["assets"] == len(a)

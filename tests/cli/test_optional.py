"""Optional parts stay optional: a base install ingests, curates and publishes; missing extras are named."""

from __future__ import annotations

import pytest

from mobjaverse import synthetic
from mobjaverse.readers.blender import pool
from mobjaverse.writers.bvh import write_bvh
from mobjaverse.writers.gltf import write_gltf
from tests.interface_helpers import run_python

#: Everything outside ``pip install .`` (the project's extras and the test-only readers).
EXTRAS = [
    "torch",
    "einops",
    "safetensors",
    "matplotlib",
    "dask",
    "distributed",
    "pxr",
    "pyrender",
    "OpenGL",
    "imageio",
    "datasets",
    "duckdb",
    "polars",
    "huggingface_hub",
    "bpy",
]


def _without(modules: list[str], module: str, *args: str, env: dict | None = None):
    return run_python(["-m", "tests.cli.without_modules", ",".join(modules), "--", module, *args], env=env)


def _corpus(folder):
    folder.mkdir()
    for i in range(6):
        clip = synthetic.make_clip(i, num_joints=8 + i, num_frames=30, seed=i)
        write_gltf(clip, folder / f"rig{i}.glb", asset=synthetic.make_asset(clip))
        write_bvh(clip, folder / f"rig{i}.bvh")
    return folder


def _one_error_line(r, *words):
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, (r.returncode, r.stderr[-3000:])
    assert lines[0].startswith("mobjaverse: error: "), lines
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_base_install_ingests_curates_and_publishes(tmp_path):
    """Every module a plain ``pip install .`` lacks is unimportable (``BASE``: derived from pyproject.toml)."""
    src = _corpus(tmp_path / "src")
    r = _without(["BASE"], "mobjaverse.cli", "--help")
    assert r.returncode == 0 and "review" in r.stdout and "curate" in r.stdout, r.stderr[-3000:]
    r = _without(["BASE"], "mobjaverse.cli", "review", "--help")  # the plugin registers without its extra
    assert r.returncode == 0 and "--port" in r.stdout, r.stderr[-3000:]
    r = _without(["BASE"], "mobjaverse.cli", "ingest", str(src), "--out", str(tmp_path / "data"), "-q")
    assert r.returncode == 0, r.stderr[-3000:]
    r = _without(["BASE"], "mobjaverse.cli", "review", str(tmp_path / "data"))  # serving needs the extra
    _one_error_line(r, "pip install 'mobjaverse[review]'")
    r = _without(
        ["BASE"],
        "mobjaverse_pipelines",
        "run",
        "--input",
        str(tmp_path / "data"),
        "--output",
        str(tmp_path / "cur"),
        "--workers",
        "1",
        "-q",
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "report without plots" in r.stderr and "matplotlib" in r.stderr  # a warning, not a failure
    for stage in ("vlm_filter", "bind_textures", "render"):  # one warning each, naming the extra
        lines = [ln for ln in r.stderr.splitlines() if f"stage {stage} left out" in ln]
        assert len(lines) == 1 and "pip install 'mobjaverse[render]'" in lines[0], r.stderr[-3000:]
    report = (tmp_path / "cur" / "report" / "report.md").read_text()
    assert "Stage render was left out" in report and "mobjaverse[render]" in report
    assert not list((tmp_path / "cur" / "report").glob("*.png"))
    r = _without(
        ["BASE"], "mobjaverse.cli", "curate", "--input", str(tmp_path / "data"), "--output", str(tmp_path / "c2")
    )
    assert r.returncode == 0 and "report:" in r.stdout, r.stderr[-3000:]
    r = _without(["BASE"], "mobjaverse.cli", "publish", str(tmp_path / "cur"), "--out", str(tmp_path / "pub"), "-q")
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "pub" / "README.md").is_file() and list((tmp_path / "pub" / "data").glob("train-*.parquet"))
    r = _without(["BASE"], "mobjaverse.cli", "render", str(tmp_path / "cur"), "--out", str(tmp_path / "r"))
    _one_error_line(r, "mobjaverse[render]")


def test_the_base_dependencies_leave_out_the_extras():
    """pygltflib is read only by topocap_model.animate and the tests: it is not a base dependency."""
    import tomllib

    from tests.cli.without_modules import REPO, base_modules

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert not [d for d in project["dependencies"] if d.startswith("pygltflib")]
    assert any(d.startswith("pygltflib") for d in project["optional-dependencies"]["torch"])
    assert any(d.startswith("pygltflib") for d in project["optional-dependencies"]["dev"])
    assert not {"pygltflib", "PIL", "starlette", "matplotlib", "torch"} & base_modules()


def test_missing_extras_are_named(tmp_path):
    r = _without(["torch"], "topocap_model.cli", "train", "cvae", "--data", str(tmp_path), "--config", "smoke")
    # the data check comes first; with data, the missing torch is named
    assert r.returncode == 2 and "Traceback" not in r.stderr
    data = tmp_path / "d"
    from mobjaverse.records import clip_to_row
    from mobjaverse.shards import ShardWriter

    with ShardWriter(data, "clips") as w:
        w.write(clip_to_row(synthetic.make_clip(0, num_joints=4, num_frames=8)))
    for args in (
        ["train", "cvae", "--data", str(data), "--config", "smoke"],
        ["eval", "cvae", "--data", str(data), "--checkpoint", str(tmp_path / "x.pt")],
        ["train", "cvae", "--data", str(data), "--config", "smoke", "--threads", "1"],  # --threads sets no torch
    ):
        r = _without(["torch"], "topocap_model.cli", *args)
        assert r.returncode == 2 and "mobjaverse[torch]" in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_push_without_huggingface_hub_names_the_extra(curated_small, tmp_path, monkeypatch, capsys):
    import sys

    from mobjaverse.cli import main

    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # as if not installed
    assert main(["publish", str(curated_small), "--out", str(tmp_path / "p"), "--push", "me/data", "-q"]) == 2
    err = capsys.readouterr().err
    assert "mobjaverse[publish]" in err and len(err.strip().splitlines()) == 1


def test_blender_environment_from_flag_config_or_variable(tmp_path, monkeypatch):
    fake = tmp_path / "env" / "bin" / "python"
    fake.parent.mkdir(parents=True)
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    cfg = tmp_path / "mobjaverse.toml"
    cfg.write_text('[blender]\npython = "env/bin/python"\n')  # relative to the file's folder
    monkeypatch.delenv(pool.ENV_VAR, raising=False)
    monkeypatch.setenv("MOBJAVERSE_CONFIG", str(cfg))
    assert pool.blender_python() == fake
    other = tmp_path / "other"
    other.write_text("")
    other.chmod(0o755)
    monkeypatch.setenv(pool.ENV_VAR, str(other))  # the variable wins over the file
    assert pool.blender_python() == other
    monkeypatch.setenv("MOBJAVERSE_CONFIG", str(tmp_path / "absent.toml"))
    monkeypatch.delenv(pool.ENV_VAR)
    with pytest.raises(ValueError, match="absent.toml"):
        pool.blender_python()
    cfg.write_text("[blender\n")
    monkeypatch.setenv("MOBJAVERSE_CONFIG", str(cfg))
    with pytest.raises(ValueError, match="TOML"):
        pool.blender_python()


def test_missing_blender_environment_is_a_user_error(tmp_path, monkeypatch, capsys):
    from mobjaverse.cli import main

    (tmp_path / "a.blend").write_bytes(b"BLENDER-v300" + b"\0" * 64)
    write_bvh(synthetic.make_clip(0, num_joints=4, num_frames=5), tmp_path / "b.bvh")
    monkeypatch.setattr(pool, "blender_python", lambda: None)  # no environment anywhere
    assert main(["ingest", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "need Blender" in err and "a.blend" in err and "--blender-python" in err and len(err.splitlines()) == 1
    assert main(["ingest", str(tmp_path), "--out", str(tmp_path / "o"), "--blender-python", str(tmp_path / "x")]) == 2
    assert "--blender-python" in capsys.readouterr().err
    assert main(["ingest", str(tmp_path / "b.bvh"), "--out", str(tmp_path / "o2"), "-q"]) == 0  # no Blender needed
    monkeypatch.delenv(pool.ENV_VAR, raising=False)

"""The wheel: every package folder is listed, the folders `pipelines/` and `schemas/` install under namespaced
names (so installing it claims no generic top-level name), package data travels, `python -m` works through the
new names, and the folders cannot be imported under their own names by mistake."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {
    "mobjaverse": "mobjaverse",
    "pipelines": "mobjaverse_pipelines",
    "schemas": "mobjaverse_schemas",
    "topocap_model": "topocap_model",
}


def _config() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_folder_is_listed_under_its_installed_name():
    cfg = _config()
    assert cfg["package-dir"] == {"mobjaverse_pipelines": "pipelines", "mobjaverse_schemas": "schemas"}
    found = set()
    for folder, name in FOLDERS.items():
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder)
            found.add(".".join((name, *rel.parts)))
    assert set(cfg["packages"]) == found


def test_wheel_claims_only_namespaced_top_level_names(tmp_path):
    pytest.importorskip("wheel")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(REPO),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (whl,) = tmp_path.glob("mobjaverse-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    tops = {n.split("/", 1)[0] for n in names if not n.split("/", 1)[0].endswith((".dist-info", ".data"))}
    assert tops == set(FOLDERS.values())
    for data in (
        "mobjaverse_pipelines/configs/default.yaml",
        "mobjaverse_pipelines/data/category_labels.csv",
        "topocap_model/configs/small.yaml",
    ):
        assert data in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    text = zipfile.ZipFile(whl).read(entry).decode()
    assert "mobjaverse_pipelines.cli:register_curate" in text
    assert not re.search(r"(?<![\w])(pipelines|schemas)\.", text)  # no entry point under an old name


def test_python_m_through_the_new_names():
    for mod in ("mobjaverse_pipelines", "mobjaverse_schemas"):
        proc = subprocess.run(
            [sys.executable, "-m", mod, "--help"] if mod.endswith("pipelines") else [sys.executable, "-m", mod],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert proc.stdout.strip()


@pytest.mark.parametrize("folder", ["pipelines", "schemas"])
def test_folder_imported_under_its_own_name_is_refused(folder):
    code = f"import sys; sys.path.insert(0, {str(REPO)!r}); import {folder}"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert f"import {FOLDERS[folder]}, not {folder}" in proc.stderr

"""The dataset-folder contract (:mod:`mobjaverse_schemas.layout`): its functions, that the installed packages build
no dataset path by hand, and that ingest writes the one marker dialect and refuses a folder of the earlier one."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mobjaverse import synthetic
from mobjaverse.publish.card import curated_card, write_curated_card
from mobjaverse.writers.gltf import write_gltf
from mobjaverse_schemas import layout

ROOT = Path(__file__).resolve().parents[1]
#: the installed packages' source folders
PACKAGES = ("mobjaverse", "pipelines", "topocap_model", "schemas")

#: names of the contract that are only ever dataset paths: joining one by hand (``root / "clips"``) bypasses it
CONTRACT_NAMES = (
    *layout.TABLES,
    layout.CONFIG_FILE,
    layout.PLAN_FILE,
    layout.WARNINGS_FILE,
    layout.DONE_DIR,
    layout.STAGE_FILE,
    layout.MANIFEST_DIR,
    layout.LEGACY_INGEST_TASKS_DIR,
    "plan.json",
    layout.KEPT_INPUT,
    layout.PIPELINE_FILE,
    layout.CARD_FILE,
    layout.REPORT_DIR,
    layout.REPORT_JSON,
    layout.REPORT_MD,
    layout.SHEETS_DIR,
    layout.PREVIEWS_DIR,
    layout.RENDERS_DIR,
    layout.REVIEW_DIR,
    layout.VERDICTS_DIR,
    layout.LICENCE_FILE,
    layout.INFO_FILE,
    layout.SOURCES_FILE,
)
_NAMES = "|".join(re.escape(n) for n in CONTRACT_NAMES)
#: a path built by hand: ``x / "clips"``, ``Path(x, "clips")``, ``os.path.join(x, "clips")``, ``join(x, "clips")``,
#: a stage folder's name guessed (``name[:2].isdigit()``, ``glob("[0-9][0-9]_name")``) or made (``f"{i:02d}_{key}"``)
BY_HAND = (
    re.compile(rf'/\s*["\']({_NAMES})["\']'),
    re.compile(rf'(?:Path|join)\([^()\n]*,\s*["\']({_NAMES})["\']'),
    re.compile(r"\[:2\]\.isdigit\(\)"),
    re.compile(r":02d\}_"),
    re.compile(r"\[0-9\]\[0-9\]_"),
)


def by_hand(text: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of every path of the contract that ``text`` (a module's source) builds by hand."""
    return [
        (i, line.strip())
        for i, line in enumerate(text.splitlines(), 1)
        if not line.lstrip().startswith("#") and any(p.search(line) for p in BY_HAND)
    ]


def package_sources() -> list[Path]:
    out = []
    for pkg in PACKAGES:
        out += [f for f in sorted((ROOT / pkg).rglob("*.py")) if "node_modules" not in f.parts]
    return [f for f in out if f != ROOT / "schemas" / "layout.py"]


def test_no_module_builds_a_dataset_path_by_hand():
    found = [f"{f.relative_to(ROOT)}:{i}: {line}" for f in package_sources() for i, line in by_hand(f.read_text())]
    assert not found, "paths of the dataset-folder contract built outside mobjaverse_schemas.layout:\n" + "\n".join(
        found
    )


@pytest.mark.parametrize(
    "line",
    [
        'x = root / "clips"',
        "x = (root / 'decisions').is_dir()",
        'cfg = sd / "_config.json"',
        'm = sd / "_done" / f"{t}.json"',
        'Path(out, "videos")',
        'os.path.join(out, "pipeline.json")',
        "keep = [p for p in d.iterdir() if p.name[:2].isdigit()]",
        'name = f"{i + 1:02d}_{key}"',
        'bound = sorted(Path(dataset).glob("[0-9][0-9]_bind_textures"))',
    ],
)
def test_the_check_sees_each_way_of_building_a_path(line):
    assert by_hand(line), line


def test_the_check_leaves_names_that_are_not_paths():
    assert not by_hand('ShardReader(root, "clips")\nlayout.clips_dir(root)\n# root / "clips"\n')


def test_stage_folders(tmp_path):
    assert layout.stage_name(1, "validate_tree") == "01_validate_tree"
    assert layout.stage_dir(tmp_path, 12, "split") == tmp_path / "12_split"
    assert layout.stage_key(tmp_path / "03_dedupe") == "dedupe"
    assert layout.ingest_stage_dir(tmp_path) == tmp_path / "00_ingest" == tmp_path / layout.INGEST_STAGE_DIR
    for name in ("01_validate_tree", "00_ingest", "10_crash_on"):
        assert layout.is_stage_dir(tmp_path / name), name
    for name in ("clips", "1_x", "01-x", "01_", "_done", "input.kept", "ab_c"):
        assert not layout.is_stage_dir(tmp_path / name), name
    with pytest.raises(ValueError, match="not a stage folder"):
        layout.stage_key("clips")
    with pytest.raises(ValueError, match="0..99"):
        layout.stage_name(100, "x")
    with pytest.raises(ValueError, match="cannot name"):
        layout.stage_name(1, "a/b")
    for name in ("02_b", "01_a", "clips", "10_c"):
        (tmp_path / name).mkdir()
    (tmp_path / "03_file").write_text("")  # a file is no stage folder
    assert layout.stage_dirs(tmp_path) == [tmp_path / "01_a", tmp_path / "02_b", tmp_path / "10_c"]
    assert layout.stage_dirs(tmp_path / "absent") == []


def test_tables_and_bookkeeping(tmp_path):
    assert layout.table_dir(tmp_path, "clips") == layout.clips_dir(tmp_path) == tmp_path / "clips"
    assert layout.table_dir(tmp_path, layout.FEATURES) == tmp_path / "features"
    with pytest.raises(ValueError, match="unknown table 'clip'"):
        layout.table_dir(tmp_path, "clip")
    sd = layout.stage_dir(tmp_path, 1, "validate_tree")
    assert layout.task_name(7) == "task-00007"
    assert layout.marker_path(sd, layout.task_name(7)) == sd / "_done" / "task-00007.json"
    assert layout.done_dir(sd) == sd / "_done"
    assert (layout.config_path(sd), layout.plan_path(sd), layout.stage_file(sd), layout.warnings_path(sd)) == (
        sd / "_config.json",
        sd / "_plan.json",
        sd / "_stage.json",
        sd / "_warnings.json",
    )
    assert layout.manifest_path(tmp_path, "assets") == tmp_path / "_manifest" / "assets.json"
    assert layout.kept_input_dir(sd) == sd / "input.kept"
    # every marker of every stage, the ingest's included, is found by the one glob
    for m in (layout.marker_path(sd, "task-00000"), layout.marker_path(layout.ingest_stage_dir(tmp_path), "task-1")):
        m.parent.mkdir(parents=True)
        m.write_text("{}")
    assert len(list(tmp_path.glob(layout.MARKER_GLOB))) == 2
    assert layout.CURATED_TABLES == ("clips", "decisions", "failures", "assets")
    assert layout.INGEST_TABLES == ("clips", "assets", "failures")


def test_curated_card_bytes(tmp_path):
    """The curated folder's card, byte for byte, with the configurations of the tables present only."""
    for t in ("clips", "failures"):
        (tmp_path / t).mkdir()
    expected = (
        '---\nconfigs:\n- config_name: clips\n  data_files: "clips/*.parquet"\n  default: true\n'
        '- config_name: failures\n  data_files: "failures/*.parquet"\n---\n\n# Curated Mobjaverse clips\n\n'
        "Tables (Parquet): `clips/` (the curated clip table), `decisions/` (every clip a stage dropped or changed), "
        "`failures/` (files the ingest could not read), `assets/` (meshes and skins). "
        "The report is in `report/report.md`.\n"
    )
    assert curated_card(tmp_path) == expected
    write_curated_card(tmp_path)
    assert (tmp_path / "README.md").read_bytes() == expected.encode()


# -- ingest's bookkeeping: the one dialect, and a folder of the earlier one ----------------------------------------
def _inputs(root: Path, n: int = 3) -> Path:
    root.mkdir()
    for i in range(n):
        clip = synthetic.make_clip(i, num_joints=4, num_frames=6)
        write_gltf(clip, root / f"a{i}.glb", synthetic.make_asset(clip))
    return root


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mobjaverse.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=300
    )


def _to_legacy(out: Path) -> None:
    """Rewrite an ingest folder's bookkeeping as the earlier version wrote it: ``_tasks/plan.json`` and
    ``_tasks/task-NNNNN.done`` (the same contents)."""
    sd = layout.ingest_stage_dir(out)
    legacy = out / layout.LEGACY_INGEST_TASKS_DIR
    legacy.mkdir()
    layout.config_path(sd).rename(legacy / "plan.json")
    for m in layout.done_dir(sd).glob("*.json"):
        m.rename(legacy / f"{m.stem}.done")
    shutil.rmtree(sd)


def test_ingest_writes_the_one_dialect(tmp_path):
    src = _inputs(tmp_path / "in")
    out = tmp_path / "out"
    r = _cli("ingest", str(src), "--out", str(out), "--task-size", "1", "-q")
    assert r.returncode == 0, r.stderr
    sd = layout.ingest_stage_dir(out)
    assert json.loads(layout.config_path(sd).read_text())["files"]
    markers = sorted(p.name for p in layout.done_dir(sd).iterdir())
    assert markers == ["task-00000.json", "task-00001.json", "task-00002.json"]
    assert not (out / layout.LEGACY_INGEST_TASKS_DIR).exists()
    marker = json.loads(layout.marker_path(sd, "task-00000").read_text())
    assert {o["path"].split("/")[0] for o in marker["outputs"]} <= set(layout.INGEST_TABLES)
    again = _cli("ingest", str(src), "--out", str(out), "--task-size", "1")
    assert again.returncode == 0 and "resumed: 3 tasks" in again.stdout, again.stderr
    v = _cli("verify", str(out), "--json")
    report = json.loads(v.stdout)
    assert v.returncode == 0 and report["ok"] and not report["unvouched"] and report["vouched"] == report["checked"]


def test_ingest_refuses_a_folder_of_the_earlier_dialect(tmp_path):
    src = _inputs(tmp_path / "in")
    out = tmp_path / "out"
    assert _cli("ingest", str(src), "--out", str(out), "--task-size", "1", "-q").returncode == 0
    _to_legacy(out)
    before = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    r = _cli("ingest", str(src), "--out", str(out), "--task-size", "1", "-q")
    assert r.returncode != 0
    assert str(out) in r.stderr and "_tasks/" in r.stderr and "earlier version" in r.stderr, r.stderr
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == before  # nothing written or removed
    # its markers still vouch for its tables: `mobjaverse verify` reads them
    v = _cli("verify", str(out), "--json")
    report = json.loads(v.stdout)
    assert v.returncode == 0 and report["ok"] and report["vouched"] == report["checked"] > 0, v.stdout

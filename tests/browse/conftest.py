"""Fixtures of the dataset browser tests: a small dataset with splits, categories, decisions and previews."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mobjaverse import records, synthetic
from mobjaverse.render.output import clip_folder
from mobjaverse.shards import ShardWriter, write_table
from tests.browser_helpers import launch_chromium
from tests.browser_helpers import output_dir as browser_output_dir

HOSTILE_NAME = '<script>window.PWNED=1</script><img src=x onerror="window.PWNED=2">"\'&'
# (joints, category, split) of each clip; clip 0 carries the hostile name
PLAN = [
    (8, "biped", "train"),
    (12, "biped", "train"),
    (20, "quadruped", "val_seen"),
    (12, "bird", "val_unseen"),
    (30, "quadruped", "train"),
]


def _sheet(path: Path, seed: int) -> None:
    Image = pytest.importorskip("PIL.Image", reason="needs Pillow (the render extra)")
    rng = np.random.default_rng(seed)
    img = np.zeros((128, 384, 3), np.uint8)
    img[:] = rng.integers(40, 220, 3)
    img[32:96, 32:352] = 255 - img[0, 0]
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)


def make_browse_dataset(root: Path, previews: bool = True) -> list[str]:
    """A curated-like folder: clips with splits and categories, assets, decisions, render-stage sheets."""
    ids = []
    with ShardWriter(root, "clips", prefix="part") as cw, ShardWriter(root, "assets", prefix="part") as aw:
        for i, (j, cat, split) in enumerate(PLAN):
            clip = synthetic.make_clip(i, num_joints=j, num_frames=24, seed=5, category=cat)
            row = records.clip_to_row(clip)
            name = HOSTILE_NAME if i == 0 else f"walk {i}"
            row.update(
                category=cat,
                split=split,
                licence="CC-BY-4.0",
                clip_name=name,
                source_path=os.sep + os.path.join("home", "someone", "secret", f"asset{i}.glb"),
            )
            cw.write(row)
            aw.write(records.asset_to_row(synthetic.make_asset(clip)))
            ids.append(clip.clip_id)
    write_table(
        root,
        "decisions",
        [
            {
                "item_id": ids[1],
                "item_kind": "clip",
                "stage": "standardise",
                "kept": True,
                "changed": True,
                "reason": "standardised",
                "message": "scaled to a unit box <b>bold</b>",
                "metrics": {"scale": 0.5},
            },
            {
                "item_id": "someone/else",
                "item_kind": "clip",
                "stage": "prune",
                "kept": False,
                "changed": False,
                "reason": "too_many_joints",
                "message": "dropped",
                "metrics": {},
            },
        ],
    )
    if previews:
        for i, cid in enumerate(ids[:3]):
            _sheet(root / "renders" / clip_folder(cid) / "contact_sheet.png", i)
    return ids


@pytest.fixture
def browse_dataset(tmp_path) -> tuple[Path, list[str]]:
    root = tmp_path / "curated"
    return root, make_browse_dataset(root)


@pytest.fixture(scope="session")
def output_dir() -> Path:
    """Screenshots for a person to look at: ``test-output/browse/`` (ignored by git)."""
    return browser_output_dir("browse")


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium driven by Playwright (its own browser download is never used)."""
    yield from launch_chromium()

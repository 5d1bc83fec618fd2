"""The generated data of :mod:`mobjaverse.synthetic`: deterministic for the seed and arguments, and every option
of the folder writers writes what it says."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from mobjaverse.shards import ShardReader
from mobjaverse.synthetic import creatures, defects, topologies


def folder_digest(root: Path) -> str:
    """sha256 over every file's relative path and bytes under ``root``."""
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


WRITERS = {
    "defects": lambda root, seed: defects.make_dataset(root, num_clips=16, num_frames=12, seed=seed),
    "topologies": lambda root, seed: topologies.write_dataset(root, clips_per_topology=1, frames=8, seed=seed),
    "unsplit": lambda root, seed: topologies.write_unsplit(root, n=3, frames=6, seed=seed),
}


@pytest.mark.parametrize("name", sorted(WRITERS))
def test_folders_are_byte_identical_for_a_seed_and_differ_across_seeds(name, tmp_path):
    write = WRITERS[name]
    for folder, seed in (("a", 3), ("b", 3), ("c", 4)):
        write(tmp_path / folder, seed)
    assert folder_digest(tmp_path / "a") == folder_digest(tmp_path / "b")
    assert folder_digest(tmp_path / "a") != folder_digest(tmp_path / "c")


def test_rigs_are_identical_for_a_seed():
    a, b, c = (
        creatures.make_rig("quadruped", 2),
        creatures.make_rig("quadruped", 2),
        creatures.make_rig("quadruped", 3),
    )
    assert [x.motion.rotations.tobytes() for x in a] == [x.motion.rotations.tobytes() for x in b]
    assert a[0].skeleton.rest_positions.tobytes() != c[0].skeleton.rest_positions.tobytes()


def test_ingest_folder_without_assets_writes_clips_only(tmp_path):
    kinds = defects.make_dataset(tmp_path / "d", num_clips=14, num_frames=12, with_assets=False)
    assert len(ShardReader(tmp_path / "d", "clips")) == len(kinds) == 14
    assert not (tmp_path / "d" / "assets").exists()

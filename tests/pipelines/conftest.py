"""Generated ingest folders and a finished run, shared by the pipeline tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from mobjaverse.synthetic.defects import make_dataset
from mobjaverse_pipelines import DEFAULT_CONFIG, LocalExecutor, Pipeline


@pytest.fixture(scope="session")
def ingest(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """An ingest folder with every kind of defect (3 clips of each kind), in two shards."""
    root = tmp_path_factory.mktemp("ingest")
    kinds = make_dataset(root, num_clips=42, num_joints=12, num_frames=40, seed=1, clips_per_shard=24)
    return root, kinds


@pytest.fixture(scope="session")
def small_pipeline() -> Pipeline:
    """The default pipeline with small tasks, so that runs have many tasks."""
    p = Pipeline.from_yaml(DEFAULT_CONFIG)
    p.rows_per_task = 8
    return p


@pytest.fixture(scope="session")
def curated(tmp_path_factory, ingest, small_pipeline) -> Path:
    out = tmp_path_factory.mktemp("curated")
    small_pipeline.run(ingest[0], out, LocalExecutor(1), progress=False)
    return out

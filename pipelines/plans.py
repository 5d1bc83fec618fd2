"""The plans of dataset-level stages on disk: ``NN_stage/_plan.json``, written once before a stage's tasks run and
read by every task of the stage (:meth:`mobjaverse_pipelines.base.DatasetStage.setup`)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from mobjaverse.tasks.atomic import read_json
from mobjaverse_schemas.layout import PLAN_FILE, plan_path  # noqa: F401 (PLAN_FILE re-exported)


@lru_cache(maxsize=4)
def _cached_plan(path: str, mtime: float) -> dict[str, Any]:
    return read_json(Path(path))


def load_plan(stage_dir: Path) -> dict[str, Any]:
    """The plan of a dataset-level stage (cached per process: many tasks share one worker)."""
    p = plan_path(stage_dir)
    if not p.exists():
        raise FileNotFoundError(f"{p} is missing: the plan of a dataset stage is made before its tasks run")
    return _cached_plan(str(p), p.stat().st_mtime)

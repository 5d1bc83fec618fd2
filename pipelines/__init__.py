"""The curation pipeline: configured stages over clip shards, run by a local pool or dask, resumable.

See ``docs/pipeline.md``. Entry points: ``python -m mobjaverse_pipelines run|report`` and :class:`Pipeline`.
"""

# This folder installs as the package 'mobjaverse_pipelines'; imported under the folder's own name (from the repo
# root) it would be a second copy of every module.
if __name__ != "mobjaverse_pipelines":
    raise ImportError(f"import mobjaverse_pipelines, not {__name__} (installed by: pip install -e .)")


from .base import DatasetStage, DatasetView, Decision, Drop, Filter, Stage, TaskContext, Transform
from .executors import DaskExecutor, LocalExecutor, make_executor
from .rig import asset_for_clip, remap_skin, source_joints
from .runner import Pipeline

DEFAULT_CONFIG = __import__("pathlib").Path(__file__).parent / "configs" / "default.yaml"

__all__ = [
    "DEFAULT_CONFIG",
    "DaskExecutor",
    "DatasetStage",
    "DatasetView",
    "Decision",
    "Drop",
    "Filter",
    "LocalExecutor",
    "Pipeline",
    "Stage",
    "TaskContext",
    "Transform",
    "asset_for_clip",
    "make_executor",
    "remap_skin",
    "source_joints",
]

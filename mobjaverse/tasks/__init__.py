"""One task framework for ingest and every curation stage.

* :mod:`.plan`: the run's plan, saved once and checked on reruns.
* :mod:`.markers`: completion markers that list each output with its size and checksum, verified on resume.
* :mod:`.atomic`: durable, atomic writes with temporary names unique per attempt.
* :mod:`.stage`: the :class:`TaskStage` contract and :func:`run_task`, the one function executors run.
* :mod:`.executors`: inline, local process pool and dask.distributed, with crash recovery.
* :mod:`.isolate`: one process per item for tasks whose worker died twice.
* :mod:`.worker`: workers die with their parent and own their long-lived resources (Blender).
"""

from .atomic import read_json, write_json_atomic
from .executors import DaskExecutor, Executor, InlineExecutor, LocalExecutor, WorkerLost, make_executor, run_tasks
from .isolate import WorkerCrashed, call_isolated
from .plan import PlanMismatch, check_plan
from .stage import Output, TaskSink, TaskSpec, TaskStage, is_done, run_isolated, run_task

__all__ = [
    "DaskExecutor",
    "Executor",
    "InlineExecutor",
    "LocalExecutor",
    "Output",
    "PlanMismatch",
    "TaskSink",
    "TaskSpec",
    "TaskStage",
    "WorkerCrashed",
    "WorkerLost",
    "call_isolated",
    "check_plan",
    "is_done",
    "make_executor",
    "read_json",
    "run_isolated",
    "run_task",
    "run_tasks",
    "write_json_atomic",
]

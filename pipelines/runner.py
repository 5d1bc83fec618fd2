"""A pipeline: an ordered list of configured stages read from YAML, run stage by stage on an executor.

Output layout (``CURATED``)::

    pipeline.json                 config and input of the run
    01_validate_tree/             one folder per stage, numbered in pipeline order
        _config.json              the stage's options and its input's fingerprint
        _plan.json                dataset-level stages only: the global decision, made once
        clips/task-00000-00000.parquet
        decisions/task-00000-00000.parquet
        _done/task-00000.json     completion marker of each task (counts, files, seconds)
        _stage.json               written last: the stage is complete (summed counts, wall time)
    ...
    clips/                        the curated clip table (hard links to the last stage's shards)
    assets/, failures/            the ingest's tables (hard links), so the folder stands alone
    report/                       report.md, report.json and PNG plots (the stats stage)
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from mobjaverse.shards import shard_files

from .base import DatasetStage, DatasetView, Stage, TaskContext
from .executors import Executor, LocalExecutor
from .tasks import (
    PLAN_FILE,
    STAGE_FILE,
    TaskSpec,
    make_tasks,
    marker_path,
    read_json,
    run_task,
    stage_class,
    write_json_atomic,  # fmt: skip
)

log = logging.getLogger(__name__)


@dataclass
class StageConfig:
    key: str
    params: dict[str, Any]

    def build(self) -> Stage:
        return stage_class(self.key).from_config(self.params)


@dataclass
class Pipeline:
    """Ordered stages plus run options (``rows_per_task``)."""

    stages: list[StageConfig]
    rows_per_task: int = 256

    @classmethod
    def from_dict(cls, cfg: dict[str, Any], source: str = "config") -> Pipeline:
        if not isinstance(cfg, dict) or not isinstance(cfg.get("stages"), list) or not cfg["stages"]:
            raise ValueError(f"{source}: expected a mapping with a non-empty list 'stages'")
        unknown = sorted(set(cfg) - {"stages", "rows_per_task", "description"})
        if unknown:
            raise ValueError(f"{source}: unknown top-level key(s) {unknown}")
        stages = []
        for i, entry in enumerate(cfg["stages"]):
            if isinstance(entry, str):
                entry = {"stage": entry}
            if not isinstance(entry, dict) or "stage" not in entry:
                raise ValueError(f"{source}: stages[{i}] must be a name or a mapping with 'stage'")
            params = {k: v for k, v in entry.items() if k != "stage"}
            sc = StageConfig(str(entry["stage"]), params)
            sc.build()  # fail early on unknown stages or options
            stages.append(sc)
        names = [s.key for s in stages]
        if len(set(names)) != len(names):
            raise ValueError(f"{source}: a stage appears twice in {names}")
        return cls(stages, int(cfg.get("rows_per_task", 256)))

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> Pipeline:
        try:
            import yaml
        except ImportError as e:
            raise ImportError("reading pipeline configs needs pyyaml: pip install 'mobjaverse[pipeline]'") from e
        with open(path) as f:
            return cls.from_dict(yaml.safe_load(f), str(path))

    @property
    def names(self) -> list[str]:
        return [s.key for s in self.stages]

    def stage_dirs(self, output: Path) -> dict[str, Path]:
        return {s.key: output / f"{i + 1:02d}_{s.key}" for i, s in enumerate(self.stages)}

    # -- running ---------------------------------------------------------------------------------
    def run(self, source: str | os.PathLike, output: str | os.PathLike, executor: Executor | None = None,
            only: str | None = None, progress: bool = True) -> dict[str, Any]:  # fmt: skip
        """Run every stage (or ``only`` one) from the ingest folder ``source`` into ``output``.

        Completed stages and tasks are skipped, so calling this again after a crash resumes the run.
        Returns ``stage name -> summary``.
        """
        source, output = Path(source), Path(output)
        if not (source / "clips").is_dir():
            raise ValueError(f"{source} has no clips/ folder: expected the output of `mobjaverse ingest`")
        if only is not None and only not in self.names:
            raise ValueError(f"--only {only!r} is not a stage of this pipeline; stages: {self.names}")
        dirs = self.stage_dirs(output)
        for sc in self.stages:  # refuse before writing anything when the folder was made with other options
            cfg = dirs[sc.key] / "_config.json"
            if cfg.exists():
                old = read_json(cfg)
                if [old["params"], old["rows_per_task"]] != _jsonable([sc.params, self.rows_per_task]):
                    raise RuntimeError(f"{dirs[sc.key]} was made with other options than this run; remove the "
                                       f"folder (and those after it) or choose another --output")  # fmt: skip
        output.mkdir(parents=True, exist_ok=True)
        write_json_atomic(output / "pipeline.json", {"source": str(source), "rows_per_task": self.rows_per_task,
                                                     "stages": [[s.key, s.params] for s in self.stages]})  # fmt: skip
        executor = executor or LocalExecutor(1)
        summaries: dict[str, Any] = {}
        input_dir = source
        last_streaming = max((i for i, s in enumerate(self.stages) if s.build().streams), default=-1)
        for i, sc in enumerate(self.stages):
            sd = dirs[sc.key]
            ctx = TaskContext(source, output, sd, input_dir, dirs)
            if only is None or only == sc.key:
                if only is not None and input_dir != source and not (input_dir / STAGE_FILE).exists():
                    raise RuntimeError(f"stage {sc.key} needs {input_dir.name} complete first: run it before")
                summaries[sc.key] = self._run_stage(sc, ctx, executor, progress)
            stage = sc.build()
            if stage.streams:
                input_dir = sd
                if i == last_streaming and (sd / STAGE_FILE).exists():
                    publish(source, sd, output)
        return summaries

    def _run_stage(self, sc: StageConfig, ctx: TaskContext, executor: Executor, progress: bool) -> dict[str, Any]:
        sd = ctx.stage_dir
        done = sd / STAGE_FILE
        stage = sc.build()
        fingerprint = {"stage": sc.key, "params": sc.params, "input": _fingerprint(ctx.input_dir),
                       "rows_per_task": self.rows_per_task}  # fmt: skip
        cfg_file = sd / "_config.json"
        if getattr(stage, "refresh_on_change", False):  # a stage reading outside state (manual_review)
            fingerprint["external"] = stage.external_state(ctx)
            _refresh_if_changed(cfg_file, fingerprint, ctx)
        if cfg_file.exists():
            old = read_json(cfg_file)
            if old != _jsonable(fingerprint):
                raise RuntimeError(f"{sd} was made with other options or another input than this run; remove the "
                                   f"folder (and those after it) or choose another --output")  # fmt: skip
        else:
            write_json_atomic(cfg_file, fingerprint)
        if done.exists():
            log.info("stage %s: complete, skipped", sc.key)
            return read_json(done)
        for stale in sd.glob(".*.tmp*"):  # stage-level JSON whose atomic write a kill cut short
            if stale.is_file():
                stale.unlink(missing_ok=True)
        t0 = time.perf_counter()
        if not stage.streams:
            stage.setup(ctx)
            result = stage.run_once(ctx)
            summary = {"stage": sc.key, "wall_seconds": round(time.perf_counter() - t0, 3), **(result or {})}
            write_json_atomic(done, summary)
            return summary
        if isinstance(stage, DatasetStage) and not (sd / PLAN_FILE).exists():
            log.info("stage %s: planning over %s", sc.key, ctx.input_dir)
            write_json_atomic(sd / PLAN_FILE, stage.plan(DatasetView(ctx)))
        tasks = make_tasks(ctx.input_dir, self.rows_per_task)
        pending = [t for t in tasks if not marker_path(sd, t).exists()]
        log.info("stage %s: %d tasks, %d to run", sc.key, len(tasks), len(pending))
        specs = [TaskSpec(sc.key, sc.params, t, ctx) for t in pending]
        bar = tqdm(total=len(tasks), initial=len(tasks) - len(pending), desc=sc.key, unit="task",
                   disable=not progress)  # fmt: skip
        for _ in executor.map_unordered(run_task, specs):
            bar.update(1)
        bar.close()
        markers = [read_json(marker_path(sd, t)) for t in tasks]
        counts: Counter[str] = Counter()
        for m in markers:
            counts.update(m["counts"])
        summary = {
            "stage": sc.key,
            "tasks": len(tasks),
            "rows_in": counts.get("in", 0),
            "rows_out": counts.get("kept", 0),
            "counts": dict(sorted(counts.items())),
            "task_seconds": round(sum(m["seconds"] for m in markers), 3),
            "wall_seconds": round(time.perf_counter() - t0, 3),
            "executor": getattr(executor, "name", "?"),
        }
        write_json_atomic(done, summary)
        return summary


def _refresh_if_changed(cfg_file: Path, fingerprint: dict[str, Any], ctx: TaskContext) -> None:
    """Remove this stage's output and every later stage's when only the outside state changed."""
    if not cfg_file.exists():
        return
    old = read_json(cfg_file)
    new = _jsonable(fingerprint)
    if old == new or {k: v for k, v in old.items() if k != "external"} != {k: v for k, v in new.items()
                                                                          if k != "external"}:  # fmt: skip
        return
    names = list(ctx.stage_dirs)
    here = next((n for n, d in ctx.stage_dirs.items() if d == ctx.stage_dir), None)
    later = names[names.index(here) :] if here is not None else [ctx.stage_dir.name]
    log.info("stage %s: its outside state changed; redoing it and %s", ctx.stage_dir.name, later[1:] or "nothing else")
    for name in later:
        shutil.rmtree(ctx.stage_dirs.get(name, ctx.stage_dir), ignore_errors=True)


def _jsonable(obj: Any) -> Any:
    import json

    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def _fingerprint(folder: Path) -> list[list]:
    return [[f.name, f.stat().st_size] for f in shard_files(folder, "clips")]


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def publish(source: Path, final_stage_dir: Path, output: Path) -> None:
    """Expose the curated table as ``output/clips`` plus the ingest's ``assets`` and ``failures``.

    Hard links (copies across filesystems) into a temporary folder renamed into place, so a reader sees
    the old table or the new one, never a mix. Idempotent.
    """
    for table, src_root in (("clips", final_stage_dir), ("assets", source), ("failures", source)):
        files = shard_files(src_root, table) if (src_root / table).is_dir() else []
        dst = output / table
        same = dst.is_dir() and sorted(p.name for p in shard_files(output, table)) == sorted(f.name for f in files)
        # the same files, not only the same names: a redone stage rewrites its shards under the same names
        if same and all(os.path.samefile(f, dst / f.name) for f in files):
            continue
        tmp = output / f".{table}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        for f in files:
            _link_or_copy(f, tmp / f.name)
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)

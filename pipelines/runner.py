"""A pipeline: an ordered list of configured stages read from YAML, run stage by stage on an executor.

Output layout (``CURATED``), once the run is finished (every name is :mod:`mobjaverse_schemas.layout`'s)::

    pipeline.json                 config and input of the run
    clips/                        the curated clip table: the one clip table in the folder
    decisions/                    one row per clip dropped or changed, every stage (``NN_stage-task-*.parquet``)
    assets/, failures/            the ingest's tables (hard links), so the folder stands alone
    report/                       report.md, report.json and PNG plots (the stats stage)
    README.md                     a dataset card naming each table (Hugging Face ``datasets`` configs)
    01_validate_tree/             one folder of bookkeeping per stage, numbered in pipeline order
        _config.json              the stage's options and its input's fingerprint
        _plan.json                dataset-level stages only: the global decision, made once
        _done/task-00000.json     completion marker of each task (counts, files with sizes and checksums)
        _stage.json               written last: the stage is complete (summed counts, outputs, wall time)
    ...

Consecutive per-clip stages run fused (:meth:`Pipeline.segments`): one task takes a clip through all of them
in memory and only the segment's last stage writes clips and task markers; the others get ``_config.json``
and ``_stage.json`` with their own counts.

While a stage runs, its clips go to ``NN_stage/clips/``. Once the next stage has committed its own output
(its ``_stage.json``), that folder is removed (``keep_intermediate: true`` keeps it); the last streaming
stage's shards are moved into ``clips/`` when it completes. A kill at any point resumes: every step is
idempotent and a stage's input fingerprint is read from its predecessor's ``_stage.json``.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from mobjaverse import storage
from mobjaverse.publish.card import write_curated_card
from mobjaverse.shards import shard_files
from mobjaverse.tasks.atomic import fsync_dir, remove_stale_tmp, tmp_name
from mobjaverse.tasks.markers import record_files, unsynced_damage
from mobjaverse.tasks.plan import jsonable
from mobjaverse.tasks.remote import pull_tree, push_tree
from mobjaverse.tasks.stage import run_stage
from mobjaverse_schemas import layout
from mobjaverse_schemas.layout import KEPT_INPUT  # noqa: F401 (re-exported)

from .base import DatasetStage, DatasetView, Stage, TaskContext
from .executors import Executor, LocalExecutor
from .tasks import (
    CurationStage,
    SegmentStage,
    can_follow,
    can_lead,
    make_tasks,
    read_json,
    stage_class,
    stage_spec,
    write_json_atomic,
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
    #: keep every stage's clip table (for debugging) instead of removing it once the next stage has committed
    keep_intermediate: bool = False
    #: run consecutive per-clip stages as one task each (:meth:`segments`); off with ``keep_intermediate``
    fuse: bool = True
    #: stages of the config left out of this pipeline (``stage -> why``), recorded in ``pipeline.json``
    left_out: dict[str, str] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, cfg: dict[str, Any] | None, source: str = "config") -> Pipeline:
        """The pipeline a config describes (:mod:`mobjaverse_pipelines.config`): the registry's stages unless it names
        others, each with its own defaults under what the config sets; unknown stages and options are errors."""
        from .config import resolve

        r = resolve(cfg, source)
        stages = [StageConfig(k, p) for k, p in r["stages"]]
        return cls(stages, r["rows_per_task"], r["keep_intermediate"], r["fuse"])

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> Pipeline:
        from .config import load_yaml

        return cls.from_dict(load_yaml(path), str(path))

    @classmethod
    def default(cls) -> Pipeline:
        """Every registered stage in the registry's order, each with its own defaults (no config file)."""
        return cls.from_dict({}, "the default pipeline")

    @property
    def names(self) -> list[str]:
        return [s.key for s in self.stages]

    def stage_dirs(self, output: Path) -> dict[str, Path]:
        return {s.key: layout.stage_dir(output, i + 1, s.key) for i, s in enumerate(self.stages)}

    def segments(self) -> list[list[int]]:
        """The stages' positions grouped into segments, each run as one set of tasks: consecutive per-clip
        stages fuse (a clip goes from one to the next in memory, and only the segment's last stage writes a
        clip table); a dataset stage (its plan reads its whole input) starts a segment unless its input is known
        before the segment runs (:func:`~mobjaverse_pipelines.tasks.can_follow`: dedupe then split); a stage that
        keeps its input, reads outside state or writes the asset table stands alone; and nothing fuses with
        ``fuse: false`` or ``keep_intermediate: true`` (which asks for every stage's table)."""
        if not self.fuse or self.keep_intermediate:
            return [[i] for i in range(len(self.stages))]
        out: list[list[int]] = []
        for i, sc in enumerate(self.stages):
            before = [stage_class(self.stages[j].key) for j in out[-1]] if out else []
            if before and can_lead(before[-1]) and can_follow(stage_class(sc.key), before):
                out[-1].append(i)
            else:
                out.append([i])
        return out

    def _fused_with(self) -> dict[str, list[str] | None]:
        """``stage -> the stages of its segment`` (None for a stage run alone), as recorded in ``_config.json``."""
        out: dict[str, list[str] | None] = {}
        for seg in self.segments():
            keys = [self.stages[i].key for i in seg]
            for k in keys:
                out[k] = keys if len(keys) > 1 else None
        return out

    # -- running ---------------------------------------------------------------------------------
    def run(
        self,
        source: str | os.PathLike,
        output: str | os.PathLike,
        executor: Executor | None = None,
        only: str | None = None,
        progress: bool = True,
    ) -> dict[str, Any]:
        """Run every stage (or ``only`` one) from the ingest folder ``source`` into ``output``.

        Completed stages and tasks are skipped, so calling this again after a crash resumes the run.
        Returns ``stage name -> summary``.

        ``source`` and ``output`` may be URLs (:mod:`mobjaverse.storage`). A remote source is mirrored into a
        private local cache (only files missing or of another size are fetched); a remote output is built in
        a local staging folder that starts as a copy of what the remote holds and is pushed after every stage
        (tables before bookkeeping), so a resume on any machine redoes at most the stage in flight.
        """
        src, out = storage.normalise(source), storage.normalise(output, write=True)
        if isinstance(src, str):
            local_src = storage.private_cache_dir("mirror", src)
            pull_tree(src, local_src, include=lambda rel: rel.split("/", 1)[0] in layout.INGEST_TABLES)
            src = local_src
        if not isinstance(out, str):
            return self._run(src, out, executor, only, progress, None, str(source))
        staging = storage.private_cache_dir("staging", out)
        r = storage.Remote.of(out)
        if r.fs.isdir(r.path):
            pull_tree(out, staging)
        summaries = self._run(src, staging, executor, only, progress, lambda: push_tree(staging, out), str(source))
        push_tree(staging, out)
        return summaries

    def _run(
        self,
        source: Path,
        output: Path,
        executor: Executor | None,
        only: str | None,
        progress: bool,
        after_stage,
        label: str,
    ) -> dict[str, Any]:
        if not layout.clips_dir(source).is_dir():
            raise ValueError(f"{source} has no clips/ folder: expected the output of `mobjaverse ingest`")
        if only is not None and only not in self.names:
            raise ValueError(f"--only {only!r} is not a stage of this pipeline; stages: {self.names}")
        dirs = self.stage_dirs(output)
        fused = self._fused_with()
        for sc in self.stages:  # refuse before writing anything when the folder was made with other options
            cfg = layout.config_path(dirs[sc.key])
            if cfg.exists():
                old = read_json(cfg)
                if [old["params"], old["rows_per_task"], old.get("fused")] != _jsonable(
                    [sc.params, self.rows_per_task, fused[sc.key]]
                ):
                    raise RuntimeError(
                        f"{dirs[sc.key]} was made with other options than this run; remove the "
                        f"folder (and those after it) or choose another --output"
                    )
        output.mkdir(parents=True, exist_ok=True)
        remove_stale_tmp(output)
        for sc in self.stages:  # side tables outside the stage folders (vlm_filter's verdicts)
            for d in sc.build().outside_dirs(output):
                remove_stale_tmp(d)
        segments = self.segments()
        write_json_atomic(
            layout.pipeline_file(output),
            {
                "source": label,
                "rows_per_task": self.rows_per_task,
                "stages": [[s.key, s.params] for s in self.stages],
                "segments": [[self.stages[i].key for i in seg] for seg in segments],
                **({"left_out": self.left_out} if self.left_out else {}),
            },
        )
        executor = executor or LocalExecutor(1)
        _preload([stage_class(s.key) for s in self.stages if only in (None, s.key)])
        summaries: dict[str, Any] = {}
        input_dir, input_stage = source, None
        streaming = [i for i, s in enumerate(self.stages) if stage_class(s.key).streams]
        last_streaming = max(streaming, default=-1)
        for seg in segments:
            scs = [self.stages[i] for i in seg]
            keys = [sc.key for sc in scs]
            last = seg[-1]
            sd = dirs[keys[-1]]
            keeps = input_stage is not None and getattr(stage_class(keys[0]), "keeps_input", False)
            if keeps and not layout.clips_dir(input_stage).is_dir() and layout.kept_input_dir(input_stage).is_dir():
                # the stage may be redone from it
                os.replace(layout.kept_input_dir(input_stage), layout.clips_dir(input_stage))
            ctxs = [TaskContext(source, output, dirs[k], input_dir, dirs) for k in keys]
            # a table made from the ingest folder (kept) that a later stage replaces needs no fsync: a machine
            # crash costs a check of its tasks and the redoing of those it damaged
            redoable = input_stage is None and last in streaming and last != last_streaming
            unsynced = ("clips",) if redoable and not self.keep_intermediate else ()
            if only is None or only in keys:
                if len(seg) == 1:
                    summaries[keys[0]] = self._run_stage(scs[0], ctxs[0], executor, progress, input_stage, unsynced)
                else:
                    if only is not None:
                        log.info(
                            "stage %s runs fused with %s: running them together", only, [k for k in keys if k != only]
                        )
                    summaries.update(self._run_segment(scs, ctxs, executor, progress, input_stage, unsynced))
                if after_stage is not None:
                    after_stage()
            if last not in streaming:
                continue
            if not layout.stage_file(sd).exists():  # --only a stage: nothing after an incomplete one can run
                if only is not None and only not in summaries:
                    raise RuntimeError(f"stage {only} needs {sd.name} complete first: run it before")
                break
            if input_stage is not None and not self.keep_intermediate:
                if keeps:  # a stage whose outside state may change (manual review) keeps its input, off `clips`
                    if layout.clips_dir(input_stage).is_dir():
                        shutil.rmtree(layout.kept_input_dir(input_stage), ignore_errors=True)
                        os.replace(layout.clips_dir(input_stage), layout.kept_input_dir(input_stage))
                else:
                    # committed downstream: not needed now
                    shutil.rmtree(layout.clips_dir(input_stage), ignore_errors=True)
            if last == last_streaming:
                # a stage that writes the asset table anew (bind_textures) gives the published one
                writers = [dirs[c.key] for c in self.stages if getattr(stage_class(c.key), "writes_assets", False)]
                publish(
                    source, sd, output, move=not self.keep_intermediate, assets_from=writers[-1] if writers else None
                )
                input_dir = output
            else:
                input_dir = sd
            input_stage = sd
        if layout.clips_dir(output).is_dir():
            write_curated_card(output)
        return summaries

    def plan(self, source: str | os.PathLike, output: str | os.PathLike) -> list[dict[str, Any]]:
        """What :meth:`run` would do, writing nothing: per stage, complete or not, and its tasks where known."""
        source, output = storage.normalise(source), storage.normalise(output, write=True)
        if isinstance(source, str) or isinstance(output, str):
            raise ValueError("a dry run reads local folders only; run it where the folders are mirrored")
        if not layout.clips_dir(source).is_dir():
            raise ValueError(f"{source} has no clips/ folder: expected the output of `mobjaverse ingest`")
        rows = []
        first, input_dir = True, source
        dirs = self.stage_dirs(output)
        for seg in self.segments():
            keys = [self.stages[i].key for i in seg]
            last_sd = dirs[keys[-1]]
            streams = stage_class(keys[-1]).streams
            tasks = None
            reached = first  # every stage before this segment is complete: its tasks can be listed
            for k in keys:
                sd = dirs[k]
                row: dict[str, Any] = {"stage": k, "folder": sd.name, "complete": layout.stage_file(sd).exists()}
                if len(keys) > 1:
                    row["fused"] = keys
                if row["complete"]:
                    summary = read_json(layout.stage_file(sd))
                    row.update({f: summary[f] for f in ("tasks", "rows_in", "rows_out") if f in summary})
                elif reached and streams and layout.clips_dir(input_dir).is_dir():
                    tasks = tasks if tasks is not None else make_tasks(input_dir, self.rows_per_task)
                    row.update(
                        tasks=len(tasks),
                        rows_in=sum(t.rows for t in tasks) if k == keys[0] else None,
                        tasks_complete=sum(1 for t in tasks if layout.marker_path(last_sd, t.name).exists()),
                    )
                first = first and row["complete"]
                rows.append(row)
            if streams:
                input_dir = last_sd
        return rows

    def _run_stage(
        self,
        sc: StageConfig,
        ctx: TaskContext,
        executor: Executor,
        progress: bool,
        input_stage: Path | None,
        unsynced: tuple[str, ...] = (),
    ) -> dict[str, Any]:
        sd = ctx.stage_dir
        done = layout.stage_file(sd)
        stage = sc.build()
        fingerprint = {
            "stage": sc.key,
            "params": sc.params,
            "input": _fingerprint(ctx.input_dir, input_stage),
            "rows_per_task": self.rows_per_task,
        }
        cfg_file = layout.config_path(sd)
        if getattr(stage, "refresh_on_change", False):  # a stage reading outside state (manual_review)
            fingerprint["external"] = stage.external_state(ctx)
            _refresh_if_changed(cfg_file, fingerprint, ctx)
        _check_or_record(cfg_file, fingerprint)
        if done.exists() and _intact(ctx.run_dir, [sd]):
            log.info("stage %s: complete, skipped", sc.key)
            return {**read_json(done), "skipped": True}  # its times are an earlier run's
        remove_stale_tmp(sd)  # stage-level JSON whose atomic write a kill cut short
        if stage.streams and not layout.clips_dir(ctx.input_dir).is_dir():
            raise RuntimeError(
                f"stage {sc.key}: its input {ctx.input_dir} has no clips/ (removed as intermediate?); "
                f"rerun from the first incomplete stage or set keep_intermediate: true"
            )
        t0 = time.perf_counter()
        if not stage.streams:
            stage.setup(ctx)
            result = stage.run_once(ctx)
            summary = {"stage": sc.key, "wall_seconds": round(time.perf_counter() - t0, 3), **(result or {})}
            write_json_atomic(done, summary)
            return summary
        if isinstance(stage, DatasetStage) and not layout.plan_path(sd).exists():
            log.info("stage %s: planning over %s", sc.key, ctx.input_dir)
            _write_plan(sd, stage.plan(DatasetView(ctx, executor=executor)))
        tasks = make_tasks(ctx.input_dir, self.rows_per_task)
        task_stage = CurationStage(sc.key, sc.params, ctx, impl=stage_spec(sc.key))
        task_stage.unsynced_tables = unsynced
        bar = tqdm(total=len(tasks), desc=sc.key, unit="task", disable=not progress)
        markers, skipped = run_stage(task_stage, tasks, executor, on_done=lambda t, m: bar.update(1))
        bar.close()
        log.info("stage %s: %d tasks, %d were complete", sc.key, len(tasks), skipped)
        counts: Counter[str] = Counter()
        for m in markers:
            counts.update(m["counts"])
        outputs = sorted(
            (Path(o["path"]).name, o["size"])
            for m in markers
            for o in m["outputs"]
            if o["path"].startswith(f"{sd.name}/{layout.CLIPS}/")
        )
        summary = {
            "stage": sc.key,
            "tasks": len(tasks),
            "rows_in": counts.get("in", 0),
            "rows_out": counts.get("kept", 0),
            "counts": dict(sorted(counts.items())),
            "outputs": [list(o) for o in outputs],
            "task_seconds": round(sum(m["seconds"] for m in markers), 3),
            "wall_seconds": round(time.perf_counter() - t0, 3),
            "executor": getattr(executor, "name", "?"),
            # tasks an earlier, interrupted run completed: the times above are this run's part only
            "tasks_resumed": skipped,
            # the workers' loading or compiling of their kernels, before their first task: not in task_seconds
            "warm_up_seconds": round(sum(m.get("warm_up_seconds", 0) for m in markers), 3),
        }
        write_json_atomic(done, summary)
        return summary

    def _run_segment(
        self,
        scs: list[StageConfig],
        ctxs: list[TaskContext],
        executor: Executor,
        progress: bool,
        input_stage: Path | None,
        unsynced: tuple[str, ...] = (),
    ) -> dict[str, dict[str, Any]]:
        """Run fused stages as one set of tasks (:class:`~mobjaverse_pipelines.tasks.SegmentStage`); every
        member gets its ``_config.json`` and ``_stage.json``, the last one's written last (the segment's
        completion marker)."""
        keys = [sc.key for sc in scs]
        dirs = [c.stage_dir for c in ctxs]
        src = ctxs[0].input_dir
        inputs = _fingerprint(src, input_stage)
        for sc, sd, ctx in zip(scs, dirs, ctxs, strict=True):
            fingerprint = {
                "stage": sc.key,
                "params": sc.params,
                "input": inputs,
                "rows_per_task": self.rows_per_task,
                "fused": keys,
            }
            if getattr(stage_class(sc.key), "refresh_on_change", False):  # only a segment's head (can_follow)
                fingerprint["external"] = sc.build().external_state(ctx)
                _refresh_if_changed(layout.config_path(sd), fingerprint, ctx)  # redoes the segment and those after
            _check_or_record(layout.config_path(sd), fingerprint)
        if layout.stage_file(dirs[-1]).exists() and _intact(ctxs[0].run_dir, dirs):
            log.info("stages %s: complete, skipped", "+".join(keys))
            return {k: {**read_json(layout.stage_file(sd)), "skipped": True} for k, sd in zip(keys, dirs, strict=True)}
        for sd in dirs:
            remove_stale_tmp(sd)
        if not layout.clips_dir(src).is_dir():
            raise RuntimeError(
                f"stage {keys[0]}: its input {src} has no clips/ (removed as intermediate?); rerun "
                f"from the first incomplete stage or set keep_intermediate: true"
            )
        t0 = time.perf_counter()
        self._plan_members(scs, ctxs, executor)
        tasks = make_tasks(src, self.rows_per_task)
        segment = SegmentStage(
            [CurationStage(sc.key, sc.params, ctx, impl=stage_spec(sc.key)) for sc, ctx in zip(scs, ctxs, strict=True)]
        )
        segment.unsynced_tables = unsynced
        bar = tqdm(total=len(tasks), desc=f"{keys[0]}..{keys[-1]}", unit="task", disable=not progress)
        markers, skipped = run_stage(segment, tasks, executor, on_done=lambda t, m: bar.update(1))
        bar.close()
        log.info("stages %s (fused): %d tasks, %d were complete", "+".join(keys), len(tasks), skipped)
        outputs = sorted(
            (Path(o["path"]).name, o["size"])
            for m in markers
            for o in m["outputs"]
            if o["path"].startswith(f"{dirs[-1].name}/{layout.CLIPS}/")
        )
        seconds = round(sum(m["seconds"] for m in markers), 3)
        summaries = {}
        for k, sd in zip(keys, dirs, strict=True):
            counts: Counter[str] = Counter()
            for m in markers:
                counts.update(m["members"][k])
            own = [m.get("member_seconds", {}).get(k) for m in markers]
            summaries[k] = {
                "stage": k,
                "tasks": len(tasks),
                "rows_in": counts.get("in", 0),
                "rows_out": counts.get("kept", 0),
                "counts": dict(sorted(counts.items())),
                "outputs": [list(o) for o in outputs] if sd == dirs[-1] else [],
                "fused": keys,
                # this stage's own time in the fused tasks (isolated tasks do not split it: then the segment's);
                # reading and writing the clips are in the segment's time only
                "task_seconds": round(sum(own), 3) if all(x is not None for x in own) and own else seconds,
                "segment_task_seconds": seconds,
                "wall_seconds": round(time.perf_counter() - t0, 3),
                "executor": getattr(executor, "name", "?"),
                "tasks_resumed": skipped,
                # the segment's, once (on its first member), as a stage's own: not in any task_seconds
                "warm_up_seconds": round(sum(m.get("warm_up_seconds", 0) for m in markers), 3) if k == keys[0] else 0,
            }
            write_json_atomic(layout.stage_file(sd), summaries[k])  # the last member's is written last
        return summaries

    @staticmethod
    def _plan_members(scs: list[StageConfig], ctxs: list[TaskContext], executor: Executor) -> None:
        """Make the plan of each dataset stage of a segment, in order, unless saved: the first over the input,
        each later one over the input less the clips the earlier ones' plans drop (their output, known before
        they run: :func:`~mobjaverse_pipelines.tasks.can_follow`)."""
        dropped: list[str] | None = None
        planned: list[CurationStage] = []  # the members planned so far, to hand the clips a later plan reads through
        for sc, ctx in zip(scs, ctxs, strict=True):
            stage = sc.build()
            if not isinstance(stage, DatasetStage):
                break  # per-clip stages follow; only the segment's head run of dataset stages plans
            if dropped is None and sc is not scs[0]:
                raise RuntimeError(
                    f"stage {sc.key} runs fused after a dataset stage whose plan did not name the "
                    f"clips it drops, so its input is not known before the segment runs"
                )
            plan_file = layout.plan_path(ctx.stage_dir)
            if plan_file.exists():
                plan = read_json(plan_file)
            else:
                log.info(
                    "stage %s: planning over %s%s",
                    sc.key,
                    ctx.input_dir,
                    "" if dropped is None else f" less the {len(dropped)} clips dropped before it",
                )
                looks = stage.plan_clip_columns
                before = [
                    cs
                    for cs in planned
                    if looks is None or (ch := stage_class(cs.key).changes_columns) is None or set(ch) & set(looks)
                ]
                columns = stage.plan_columns if dropped is not None else None
                plan = stage.plan(DatasetView(ctx, dropped, columns, executor, before))
                _write_plan(ctx.stage_dir, plan)
            drops = stage.planned_drops(plan)
            dropped = None if drops is None else sorted(set(dropped or ()) | set(drops))
            planned.append(CurationStage(sc.key, sc.params, ctx, impl=stage_spec(sc.key)))


def _write_plan(stage_dir: Path, plan: dict[str, Any]) -> None:
    """Save a dataset stage's plan; what it warns of (``plan["warnings"]``) also goes to a small file of its own,
    which the report reads without loading plans that list every clip."""
    if plan.get("warnings"):
        write_json_atomic(layout.warnings_path(stage_dir), plan["warnings"])
    else:
        layout.warnings_path(stage_dir).unlink(missing_ok=True)
    write_json_atomic(layout.plan_path(stage_dir), plan)


def _preload(classes: list[type]) -> None:
    """Start the imports of the driver-side stages (:meth:`~mobjaverse_pipelines.base.Stage.preload`) in a daemon
    thread: they overlap the streaming stages; one that fails is only logged (the stage imports again itself)."""
    todo = [c for c in classes if not c.streams]
    if not todo:
        return

    def run():
        for c in todo:
            try:
                c.preload()
            except Exception as e:  # noqa: BLE001 (an optional speed-up: the stage reports its own import errors)
                log.debug("preloading stage %s failed: %s", c.name, e)

    threading.Thread(target=run, name="preload", daemon=True).start()


def _intact(run_dir: Path, dirs: list[Path]) -> bool:
    """Whether a complete stage (or fused segment: ``dirs`` in order, the last holding the tasks' markers) still
    has what its markers vouch for. Only tables written without ``fsync`` in another boot are read (a machine
    crash since); tasks whose files it damaged lose their markers, and the stage its completion, so it runs
    again and redoes just those tasks. Its input is the ingest folder, which is kept, so it always can."""
    if not layout.clips_dir(dirs[-1]).is_dir():
        return True  # consumed by the next stage already (which is durable) or published
    bad = unsynced_damage(layout.done_dir(dirs[-1]), run_dir)
    if not bad:
        return True
    log.warning("stage %s: %d of its tasks lost files in a machine crash; redoing them", dirs[-1].name, len(bad))
    for sd in reversed(dirs):  # the last member's completion first: the segment is incomplete from then on
        layout.stage_file(sd).unlink(missing_ok=True)
    for m in bad:
        m.unlink()
    return False


def _check_or_record(cfg_file: Path, fingerprint: dict[str, Any]) -> None:
    """Record a stage's fingerprint (options and input) in ``_config.json``, or refuse a folder made otherwise."""
    if not cfg_file.exists():
        write_json_atomic(cfg_file, fingerprint)
    elif read_json(cfg_file) != _jsonable(fingerprint):
        raise RuntimeError(
            f"{cfg_file.parent} was made with other options or another input than this run; remove "
            f"the folder (and those after it) or choose another --output"
        )


def _refresh_if_changed(cfg_file: Path, fingerprint: dict[str, Any], ctx: TaskContext) -> None:
    """Remove this stage's output and every later stage's when only the outside state changed."""
    if not cfg_file.exists():
        return
    old = read_json(cfg_file)
    new = _jsonable(fingerprint)
    if old == new or {k: v for k, v in old.items() if k != "external"} != {
        k: v for k, v in new.items() if k != "external"
    }:
        return
    names = list(ctx.stage_dirs)
    here = next((n for n, d in ctx.stage_dirs.items() if d == ctx.stage_dir), None)
    later = names[names.index(here) :] if here is not None else [ctx.stage_dir.name]
    log.info("stage %s: its outside state changed; redoing it and %s", ctx.stage_dir.name, later[1:] or "nothing else")
    for name in later:
        shutil.rmtree(ctx.stage_dirs.get(name, ctx.stage_dir), ignore_errors=True)


def _jsonable(obj: Any) -> Any:
    return jsonable(obj)


def _fingerprint(folder: Path, stage_dir: Path | None) -> list[list]:
    """The clip shards a stage reads, as ``[name, size]``: from its predecessor's summary once that is complete."""
    if stage_dir is not None and layout.stage_file(stage_dir).exists():
        return [list(o) for o in read_json(layout.stage_file(stage_dir)).get("outputs", [])]
    return [[f.name, f.stat().st_size] for f in shard_files(folder, layout.CLIPS)]


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def publish(
    source: Path, final_stage_dir: Path, output: Path, move: bool = True, assets_from: Path | None = None
) -> None:
    """Expose the curated table as ``output/clips`` plus the ingest's ``assets`` and ``failures``.

    ``assets_from``: a stage folder whose ``assets`` table replaces the ingest's (bind_textures writes the
    asset table anew); its files are moved like the clips (linked with ``move=False``).

    The final stage's clip shards are moved (hard-linked with ``move=False``) into ``output/clips``, one
    rename per file, so there is one clip table in the folder; a kill half-way is finished by the rerun.
    ``assets`` and ``failures`` are hard links (copies across filesystems) into a temporary folder renamed
    into place. Idempotent.
    """
    src_clips = layout.clips_dir(final_stage_dir)
    dst = layout.clips_dir(output)
    if src_clips.is_dir():
        dst.mkdir(exist_ok=True)
        for f in shard_files(final_stage_dir, layout.CLIPS):
            target = dst / f.name
            if move:
                os.replace(f, target)
            elif not target.exists():
                _link_or_copy(f, target)
        fsync_dir(dst)
        if move:
            shutil.rmtree(src_clips, ignore_errors=True)
    dst.mkdir(exist_ok=True)
    for table in (layout.ASSETS, layout.FAILURES):
        origin = assets_from if table == layout.ASSETS and assets_from is not None else source
        if (
            origin is not source
            and not layout.table_dir(origin, table).is_dir()
            and layout.table_dir(output, table).is_dir()
        ):
            continue  # published from that stage by an earlier run (which moved its files): keep it
        files = shard_files(origin, table) if layout.table_dir(origin, table).is_dir() else []
        dst = layout.table_dir(output, table)
        same = dst.is_dir() and sorted(p.name for p in shard_files(output, table)) == sorted(f.name for f in files)
        # the same files, not only the same names: a redone stage rewrites its shards under the same names
        if same and all(os.path.samefile(f, dst / f.name) for f in files):
            if not layout.manifest_path(output, table).is_file():
                record_files(output, shard_files(output, table), table)
            continue
        for stale in output.glob(f".{table}.*tmp"):  # left by a killed run
            shutil.rmtree(stale, ignore_errors=True)
        tmp = tmp_name(dst)
        tmp.mkdir(parents=True)
        for f in files:
            _link_or_copy(f, tmp / f.name)
        layout.manifest_path(output, table).unlink(missing_ok=True)  # a kill now: the rerun writes it anew
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
        # the published table is vouched for like a stage's output (`mobjaverse verify`)
        record_files(output, shard_files(output, table) if files else [], table)
        if move and origin is not source:  # the stage's table is now the published one: one copy only
            shutil.rmtree(layout.table_dir(origin, table), ignore_errors=True)

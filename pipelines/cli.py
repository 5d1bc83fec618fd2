"""The curation command line of ``mobjaverse curate`` (a plugin subcommand) and ``python -m mobjaverse_pipelines run``.

``register_curate(subparsers)`` is the ``mobjaverse.commands`` entry point ``curate``; :func:`add_run_arguments`
and :func:`run` are what both spellings use, so they take the same options and behave the same.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from mobjaverse import cliutil, storage
from mobjaverse_schemas import layout

from . import DEFAULT_CONFIG

log = logging.getLogger("mobjaverse_pipelines")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a curation run."""
    p.add_argument("--config", default=str(DEFAULT_CONFIG), help="pipeline YAML (default: %(default)s)")
    p.add_argument("--input", required=True, help="the folder or URL `mobjaverse ingest` wrote (clips/, assets/, ...)")
    p.add_argument("--output", required=True, help="the curated output folder or URL")
    p.add_argument(
        "--scheduler", default=None, help="use dask.distributed: a scheduler address, or 'local' for a LocalCluster"
    )
    p.add_argument(
        "--workers",
        type=cliutil.positive_int,
        default=None,
        help="local pool processes (default: CPU count; 1 runs inline), or LocalCluster workers (2)",
    )
    p.add_argument("--only", default=None, help="run just this stage (its predecessors must be complete)")
    p.add_argument("--dry-run", action="store_true", help="print the stages, their tasks and what is complete")
    p.add_argument("--no-progress", action="store_true", help=argparse.SUPPRESS)  # the old spelling of -q


def run(args: argparse.Namespace) -> int:
    """Run (or with ``--dry-run`` describe) the pipeline the arguments name."""
    from .executors import make_executor
    from .runner import Pipeline

    args.no_progress = args.no_progress or getattr(args, "quiet", False)
    cliutil.dataset_dir(args.input, what="--input folder")
    try:
        storage.normalise(args.output, write=True)
    except ValueError as e:
        raise cliutil.UserError(f"--output {args.output}: {e}") from None
    pipeline = leave_out_unavailable(Pipeline.from_yaml(args.config))
    if args.only is not None and args.only in pipeline.left_out:
        raise cliutil.UserError(f"--only {args.only}: the stage is left out: {pipeline.left_out[args.only]}")
    if args.dry_run:
        for row in pipeline.plan(args.input, args.output):
            sys.stdout.write(json.dumps(row) + "\n")
        return 0
    from .stages.manual_review import ReviewPending

    try:
        with make_executor(args.scheduler, args.workers) as ex:
            summaries = pipeline.run(args.input, args.output, ex, only=args.only, progress=not args.no_progress)
    except ReviewPending as e:  # manual_review's policy hold: clips await reviewers; a report, not a crash
        logging.getLogger("mobjaverse_pipelines").error("%s", e)
        return 3
    for name, s in summaries.items():
        if "rows_in" in s:
            sys.stdout.write(_summary_line(name, s) + "\n")
    return 0


def leave_out_unavailable(pipeline):
    """``pipeline`` less the stages whose optional modules are not installed (:meth:`Stage.needs`), each with one
    warning naming the extra; what was left out is in ``pipeline.left_out`` (and so in ``pipeline.json`` and the
    report)."""
    import importlib.util

    from .tasks import stage_class

    def installed(module: str) -> bool:
        try:
            return importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            return False

    kept = []
    for sc in pipeline.stages:
        needs = stage_class(sc.key).from_config(sc.params).needs()
        missing = sorted(m for m in needs if not installed(m))
        if not missing:
            kept.append(sc)
            continue
        extras = " ".join(f"'mobjaverse[{e}]'" for e in sorted({needs[m] for m in missing}))
        why = f"needs {', '.join(missing)}: pip install {extras}"
        log.warning("stage %s left out: it %s", sc.key, why)
        pipeline.left_out[sc.key] = why
    pipeline.stages = kept
    return pipeline


def _summary_line(name: str, s: dict) -> str:
    """One stage's line: its counts and this run's time; a stage this run did not redo says so, not an old time."""
    counts = f"{name}: {s['rows_in']} in, {s['rows_out']} out"
    if s.get("skipped"):
        return f"{counts}, complete: skipped"
    others = len(s["fused"]) - 1 if s.get("fused") else 0
    fused = f"fused with {others} other{'s' if others != 1 else ''}: the segment's time" if others else ""
    k = s.get("tasks_resumed") or 0
    resumed = f"resumed: {k} of {s.get('tasks', k)} tasks were complete, the time is the rest's" if k else ""
    w = s.get("warm_up_seconds") or 0
    warm = f"{w:.2f} s of it loading the compiled kernels" if w >= 0.01 else ""
    notes = "; ".join(n for n in (fused, resumed, warm) if n)
    return f"{counts}, {s.get('wall_seconds', 0):.2f} s" + (f" ({notes})" if notes else "")


def _curate(args: argparse.Namespace) -> int:
    from .report import write_report

    try:
        code = run(args)
    except (ValueError, RuntimeError) as e:  # a config or folder this run refuses: the message says why
        raise cliutil.UserError(str(e)) from e
    if code == 0 and not args.dry_run and args.only is None:
        out = storage.normalise(args.output, write=True)
        if isinstance(out, str):  # the run wrote its report there with the rest
            sys.stdout.write(f"report: {storage.join(out, layout.REPORT_DIR, layout.REPORT_MD)}\n")
            return code
        md = layout.report_dir(out) / layout.REPORT_MD
        if not md.exists():
            md = write_report(out)
        sys.stdout.write(f"report: {md}\n")
    return code


def register_curate(subparsers) -> argparse.ArgumentParser:
    """Add ``mobjaverse curate`` (the ``mobjaverse.commands`` entry point)."""
    p = subparsers.add_parser("curate", help="run the curation pipeline on an ingest folder (resumes a killed run)")
    add_run_arguments(p)
    p.set_defaults(func=_curate)
    return p

"""Command line: ``python -m pipelines run ...`` and ``python -m pipelines report CURATED``."""

from __future__ import annotations

import argparse
import sys

from mobjaverse import cliutil

from . import DEFAULT_CONFIG
from .executors import make_executor
from .report import write_report
from .runner import Pipeline


def main(argv: list[str] | None = None) -> int:
    ap = cliutil.Parser(prog="python -m pipelines", description=__doc__)
    cliutil.add_version(ap)
    cliutil.add_verbosity(ap, top=True)
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the curation stages (resumes an interrupted run)")
    run.add_argument("--config", default=str(DEFAULT_CONFIG), help="pipeline YAML (default: %(default)s)")
    run.add_argument("--input", required=True, help="the folder `mobjaverse ingest` wrote (clips/, assets/, ...)")
    run.add_argument("--output", required=True, help="the curated output folder")
    run.add_argument(
        "--scheduler", default=None, help="use dask.distributed: a scheduler address, or 'local' for a LocalCluster"
    )
    run.add_argument(
        "--workers",
        type=cliutil.positive_int,
        default=None,
        help="local pool processes (default: CPU count; 1 runs inline), or LocalCluster workers (2)",
    )
    run.add_argument("--only", default=None, help="run just this stage (its predecessors must be complete)")
    run.add_argument("--no-progress", action="store_true", help=argparse.SUPPRESS)  # old spelling of -q
    cliutil.add_verbosity(run)
    rep = sub.add_parser("report", help="print the report of a curated folder (writing it if missing)")
    rep.add_argument("curated")
    rep.add_argument("--regenerate", action="store_true", help="rebuild report/ from the folder first")
    cliutil.add_json(rep)
    cliutil.add_verbosity(rep)
    return cliutil.run("python -m pipelines", ap, argv, _command)


def _command(args: argparse.Namespace) -> int:
    if args.cmd == "run":
        args.no_progress = args.no_progress or args.quiet
        cliutil.dataset_dir(args.input, what="--input folder")
        pipeline = Pipeline.from_yaml(args.config)
        with make_executor(args.scheduler, args.workers) as ex:
            summaries = pipeline.run(args.input, args.output, ex, only=args.only, progress=not args.no_progress)
        for name, s in summaries.items():
            if "rows_in" in s:
                print(f"{name}: {s['rows_in']} in, {s['rows_out']} out, {s.get('wall_seconds', 0):.2f} s")
        return 0
    curated = cliutil.dataset_dir(args.curated, what="curated folder")
    md = curated / "report" / "report.md"
    if args.regenerate or not md.exists():
        md = write_report(curated)
    if args.json:
        sys.stdout.write((md.parent / "report.json").read_text().rstrip() + "\n")
        return 0
    sys.stdout.write(md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

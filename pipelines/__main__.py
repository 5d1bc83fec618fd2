"""Command line: ``python -m pipelines run ...`` and ``python -m pipelines report CURATED``."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from . import DEFAULT_CONFIG
from .executors import make_executor
from .report import write_report
from .runner import Pipeline


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines", description=__doc__)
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
        type=int,
        default=None,
        help="local pool processes (default: CPU count; 1 runs inline), or LocalCluster workers (2)",
    )
    run.add_argument("--only", default=None, help="run just this stage (its predecessors must be complete)")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument("-v", "--verbose", action="store_true")
    rep = sub.add_parser("report", help="print the report of a curated folder (writing it if missing)")
    rep.add_argument("curated")
    rep.add_argument("--regenerate", action="store_true", help="rebuild report/ from the folder first")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    if args.cmd == "run":
        pipeline = Pipeline.from_yaml(args.config)
        from .stages.manual_review import ReviewPending

        try:
            with make_executor(args.scheduler, args.workers) as ex:
                summaries = pipeline.run(args.input, args.output, ex, only=args.only, progress=not args.no_progress)
        except ReviewPending as e:  # policy hold: a report, not a crash
            logging.getLogger("pipelines").error("%s", e)
            return 3
        for name, s in summaries.items():
            if "rows_in" in s:
                print(f"{name}: {s['rows_in']} in, {s['rows_out']} out, {s.get('wall_seconds', 0):.2f} s")
        return 0
    curated = Path(args.curated)
    md = curated / "report" / "report.md"
    if args.regenerate or not md.exists():
        md = write_report(curated)
    sys.stdout.write(md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Command line: ``python -m pipelines run ...`` and ``python -m pipelines report CURATED``."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .cli import add_run_arguments
from .cli import run as run_pipeline
from .report import write_report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the curation stages (resumes an interrupted run)")
    add_run_arguments(run)
    run.add_argument("-v", "--verbose", action="store_true")
    sub.add_parser("stages", help="print the registered stage names (what the make targets are made from)")
    rep = sub.add_parser("report", help="print the report of a curated folder (writing it if missing)")
    rep.add_argument("curated")
    rep.add_argument("--regenerate", action="store_true", help="rebuild report/ from the folder first")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")  # fmt: skip
    if args.cmd == "run":
        return run_pipeline(args)
    if args.cmd == "stages":
        from .stages import REGISTRY

        sys.stdout.write(" ".join(REGISTRY) + "\n")
        return 0
    curated = Path(args.curated)
    md = curated / "report" / "report.md"
    if args.regenerate or not md.exists():
        md = write_report(curated)
    sys.stdout.write(md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

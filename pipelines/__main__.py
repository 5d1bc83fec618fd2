"""Command line: ``python -m mobjaverse_pipelines run ...``, ``report CURATED``, ``stages`` and ``config``."""

from __future__ import annotations

import argparse
import sys

from mobjaverse import cliutil
from mobjaverse_schemas import layout

from .cli import add_run_arguments
from .cli import run as run_pipeline
from .report import write_report


def build_parser() -> argparse.ArgumentParser:
    ap = cliutil.Parser(prog="python -m mobjaverse_pipelines", description=__doc__)
    cliutil.add_version(ap)
    cliutil.add_verbosity(ap, top=True)
    sub = ap.add_subparsers(dest="cmd", required=True)
    run = sub.add_parser("run", help="run the curation stages (resumes an interrupted run)")
    add_run_arguments(run)
    cliutil.add_verbosity(run)
    stages = sub.add_parser("stages", help="print the registered stage names (what the make targets are made from)")
    cliutil.add_verbosity(stages)
    conf = sub.add_parser("config", help="print a pipeline config resolved: every stage with every option")
    conf.add_argument(
        "--config", default=None, help="the config to resolve (default: the registry's stages with their own defaults)"
    )
    cliutil.add_json(conf)
    cliutil.add_verbosity(conf)
    rep = sub.add_parser("report", help="print the report of a curated folder (writing it if missing)")
    rep.add_argument("curated", help="curated folder or URL (a URL is read through a local mirror, never written)")
    rep.add_argument("--regenerate", action="store_true", help="rebuild report/ from the folder first")
    cliutil.add_json(rep)
    cliutil.add_verbosity(rep)
    return ap


def main(argv: list[str] | None = None) -> int:
    return cliutil.run("python -m mobjaverse_pipelines", build_parser(), argv, _command)


def _command(args: argparse.Namespace) -> int:
    if args.cmd == "run":
        try:
            return run_pipeline(args)
        except RuntimeError as e:  # a folder this run refuses (made with other options, ...): the message says why
            raise cliutil.UserError(str(e)) from e
    if args.cmd == "stages":
        from .stages import REGISTRY

        sys.stdout.write(" ".join(REGISTRY) + "\n")
        return 0
    if args.cmd == "config":
        from .config import load_yaml, resolve, to_yaml

        cfg, source = ({}, "the default pipeline") if args.config is None else (load_yaml(args.config), args.config)
        resolved = resolve(cfg, source)
        if args.json:
            cliutil.print_json({**resolved, "stages": [{"stage": k, **p} for k, p in resolved["stages"]]})
        else:
            sys.stdout.write(to_yaml(resolved, (cfg or {}).get("description")))
        return 0
    with cliutil.local_dataset(args.curated, what="curated folder") as curated:
        md = layout.report_dir(curated) / layout.REPORT_MD
        if args.regenerate or not md.exists():
            md = write_report(curated)
        if args.json:
            sys.stdout.write((md.parent / layout.REPORT_JSON).read_text().rstrip() + "\n")
            return 0
        sys.stdout.write(md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

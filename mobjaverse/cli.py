"""``mobjaverse`` command line: ingest assets into shards, and inspect a dataset folder.

    mobjaverse ingest PATH... --out DIR [--fps 30] [--workers N] [--engine auto|native|blender]
    mobjaverse info DIR
    mobjaverse failures DIR
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .readers.base import Limits


def _ingest(args: argparse.Namespace) -> int:
    from .ingest import IngestOptions, ingest, plan_ingest

    limits = Limits(max_file_bytes=int(args.max_file_mb * (1 << 20)))
    opts = IngestOptions(fps=args.fps, engine=args.engine, licence=args.licence, limits=limits,
                         blender_timeout_s=args.timeout, blender_memory_mb=args.memory_mb)  # fmt: skip
    try:
        if not args.paths and args.manifest is None:
            raise ValueError("give files or folders to ingest, or --manifest")
        if args.dry_run:
            plan = plan_ingest(args.paths, args.out, task_size=args.task_size, options=opts, manifest=args.manifest)
            sys.stdout.write("".join(f"{k:<16} {v}\n" for k, v in plan.items()))
            return 0
        summary = ingest(args.paths, args.out, workers=args.workers, task_size=args.task_size, options=opts,
                         progress=not args.quiet, scheduler=args.scheduler, manifest=args.manifest)  # fmt: skip
    except (FileNotFoundError, ValueError) as e:
        logging.getLogger("mobjaverse").error("%s", e)
        return 2
    sys.stdout.write(f"ingested into {args.out}")
    if summary.tasks_skipped:
        sys.stdout.write(f" (resumed: {summary.tasks_skipped} tasks already complete)")
    sys.stdout.write("\n" + summary.table() + "\n")
    return 0


def _info(args: argparse.Namespace) -> int:
    from .ingest import summarise

    try:
        sys.stdout.write(summarise(args.dir).table() + "\n")
    except ValueError as e:  # an unknown URL scheme, an unreadable folder
        logging.getLogger("mobjaverse").error("%s", e)
        return 2
    return 0


def _failures(args: argparse.Namespace) -> int:
    from .ingest import iter_failures

    for row in iter_failures(args.dir):
        sys.stdout.write(f"{row['reason']:<22} {row['source_path']}: {row['message']}\n")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobjaverse", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True)
    ing = sub.add_parser("ingest", help="read files and folders (recursively) into clip, asset and failure shards")
    ing.add_argument("paths", nargs="*", help="files or folders (or URLs: s3://bucket/prefix, file://, ...)")
    ing.add_argument("--manifest", default=None,
                     help="a manifest (from `mobjaverse fetch`): its files, with their licences and sources")
    ing.add_argument("--out", required=True, help="dataset folder to write (resumes when rerun with the same inputs)")
    ing.add_argument("--fps", type=float, default=30.0, help="target frame rate every animation is resampled to")
    ing.add_argument("--workers", type=int, default=1, help="parallel reader processes (and Blender workers)")
    ing.add_argument("--engine", choices=["auto", "native", "blender"], default="auto",
                     help="auto: native glTF/BVH/npz, usd-core for USD, Blender for FBX/DAE/.blend/OBJ; "
                          "blender: also glTF and BVH through Blender")  # fmt: skip
    ing.add_argument("--task-size", type=int, default=32, help="files per resumable task")
    ing.add_argument("--licence", default=None, help="licence to record where the source names none")
    ing.add_argument("--timeout", type=float, default=300.0, help="seconds per asset in a Blender worker")
    ing.add_argument("--memory-mb", type=int, default=4096, help="memory limit of a Blender worker")
    ing.add_argument("--max-file-mb", type=float, default=2048, help="files larger than this fail as too_large")
    ing.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    ing.add_argument("--scheduler", default=None,
                     help="run on dask.distributed: a scheduler address, or 'local' for a LocalCluster of --workers")
    ing.add_argument("--dry-run", action="store_true", help="print the task plan and what is complete; write nothing")
    ing.set_defaults(func=_ingest)
    info = sub.add_parser("info", help="summary of a dataset folder")
    info.add_argument("dir", help="dataset folder or URL")
    info.set_defaults(func=_info)
    fail = sub.add_parser("failures", help="list the files that failed to ingest, with reasons")
    fail.add_argument("dir", help="dataset folder or URL")
    fail.set_defaults(func=_failures)
    _add_source_commands(sub)
    _add_plugin_commands(sub)
    return p


def _sources(args: argparse.Namespace) -> int:
    from .sources import objaverse_xl
    from .sources.manifest import write_manifest

    try:
        table = objaverse_xl.read_annotations(args.annotations)
        formats = args.formats.split(",") if args.formats else objaverse_xl.ANIMATABLE
        sources = args.sources.split(",") if args.sources else None
        rows, why = objaverse_xl.select(table, formats, sources, args.animated_only, args.limit)
        write_manifest(args.out, rows)
    except (FileNotFoundError, ValueError) as e:
        logging.getLogger("mobjaverse").error("%s", e)
        return 2
    left = ", ".join(f"{k}: {v}" for k, v in sorted(why.items())) or "none"
    sys.stdout.write(f"{len(rows)} candidates of {table.num_rows} annotated files into {args.out} "
                     f"(left out: {left})\n")  # fmt: skip
    return 0


def _fetch(args: argparse.Namespace) -> int:
    from .sources.fetch import fetch

    try:
        counts = fetch(args.manifest, args.out, workers=args.workers, via=args.via, progress=not args.quiet)
    except (FileNotFoundError, ValueError) as e:
        logging.getLogger("mobjaverse").error("%s", e)
        return 2
    sys.stdout.write(f"fetched into {args.out}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) +
                     f"\nmanifest: {Path(args.out) / 'manifest.parquet'}\n")  # fmt: skip
    return 0


def _add_source_commands(sub) -> None:
    src = sub.add_parser("sources", help="select candidate files from a source's annotations into a manifest")
    which = src.add_subparsers(dest="source", required=True)
    xl = which.add_parser("objaverse-xl", help="animated candidates from the Objaverse-XL annotation tables")
    xl.add_argument("--annotations", required=True, help="annotation table (Parquet or CSV), a path or a URL")
    xl.add_argument("--out", required=True, help="the manifest to write (Parquet)")
    xl.add_argument("--formats", default=None, help="comma-separated file types (default: every animatable one)")
    xl.add_argument("--sources", default=None, help="comma-separated sources (github,sketchfab,...; default all)")
    xl.add_argument("--animated-only", action="store_true", help="only rows whose metadata says they are animated")
    xl.add_argument("--limit", type=int, default=None, help="at most this many candidates")
    xl.set_defaults(func=_sources)
    fe = sub.add_parser("fetch", help="download a manifest's files with checksums (resumable)")
    fe.add_argument("manifest", help="the manifest (from `mobjaverse sources`)")
    fe.add_argument("--out", required=True, help="folder for the files and the fetched manifest")
    fe.add_argument("--workers", type=int, default=4, help="parallel downloads")
    fe.add_argument("--via", choices=["auto", "objaverse", "fsspec"], default="auto",
                    help="auto: the objaverse package for its sources, fsspec for direct URLs")
    fe.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    fe.set_defaults(func=_fetch)


PLUGIN_GROUP = "mobjaverse.commands"


def _add_plugin_commands(sub) -> None:
    """Subcommands that packages above the library provide (``mobjaverse curate``, ``mobjaverse review``).

    Each entry point of the ``mobjaverse.commands`` group is a callable ``register(subparsers)`` that adds its
    parser with ``set_defaults(func=...)``. The library never imports those packages by name; a plugin that
    cannot be imported (an optional part not installed) is left out with a debug message.
    """
    from importlib.metadata import entry_points

    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        try:
            register = ep.load()
        except ImportError as e:
            logging.getLogger("mobjaverse").debug("command %s unavailable: %s", ep.name, e)
            continue
        register(sub)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())

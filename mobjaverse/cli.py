"""``mobjaverse`` command line: ingest assets into shards, and inspect a dataset folder.

    mobjaverse ingest PATH... --out DIR [--fps 30] [--workers N] [--engine auto|native|blender]
    mobjaverse info DIR
    mobjaverse failures DIR
    mobjaverse render DATASET [--clips IDS] --out DIR [--views 4] [--frames 8] [--size 512] [--backend pyrender]
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .readers.base import Limits


def _ingest(args: argparse.Namespace) -> int:
    from .ingest import IngestOptions, ingest

    limits = Limits(max_file_bytes=int(args.max_file_mb * (1 << 20)))
    opts = IngestOptions(fps=args.fps, engine=args.engine, licence=args.licence, limits=limits,
                         blender_timeout_s=args.timeout, blender_memory_mb=args.memory_mb)  # fmt: skip
    try:
        summary = ingest(args.paths, args.out, workers=args.workers, task_size=args.task_size, options=opts,
                         progress=not args.quiet)  # fmt: skip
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

    sys.stdout.write(summarise(args.dir).table() + "\n")
    return 0


def _failures(args: argparse.Namespace) -> int:
    from .ingest import iter_failures

    for row in iter_failures(args.dir):
        sys.stdout.write(f"{row['reason']:<22} {row['source_path']}: {row['message']}\n")
    return 0


def _render(args: argparse.Namespace) -> int:
    from .render.cli import run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobjaverse", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True)
    ing = sub.add_parser("ingest", help="read files and folders (recursively) into clip, asset and failure shards")
    ing.add_argument("paths", nargs="+", help="files or folders")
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
    ing.set_defaults(func=_ingest)
    info = sub.add_parser("info", help="summary of a dataset folder")
    info.add_argument("dir", type=Path)
    info.set_defaults(func=_info)
    fail = sub.add_parser("failures", help="list the files that failed to ingest, with reasons")
    fail.add_argument("dir", type=Path)
    fail.set_defaults(func=_failures)
    from .render.cli import add_parser as _add_render_parser

    _add_render_parser(sub, _render)
    _add_plugin_commands(sub)
    return p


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

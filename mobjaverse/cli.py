"""``mobjaverse`` command line: ingest assets into shards, and inspect a dataset folder.

    mobjaverse ingest PATH... --out DIR [--fps 30] [--workers N] [--engine auto|native|blender]
    mobjaverse info DIR [--json]
    mobjaverse failures DIR [--json]
    mobjaverse publish CURATED --out DIR [--lists] [--split S ...] [--push REPO]
    mobjaverse export DATASET CLIP_ID --format glb|gltf|bvh --out FILE [--units m|cm]

Every subcommand takes -v/--verbose and -q/--quiet; user errors print one line and exit 2 (docs/cli.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path

from . import cliutil
from .readers.base import Limits


def _ingest(args: argparse.Namespace) -> int:
    from .ingest import IngestOptions, ingest

    _check_inputs(args)

    limits = Limits(max_file_bytes=int(args.max_file_mb * (1 << 20)))
    opts = IngestOptions(fps=args.fps, engine=args.engine, licence=args.licence, limits=limits,
                         blender_timeout_s=args.timeout, blender_memory_mb=args.memory_mb)  # fmt: skip
    try:
        summary = ingest(args.paths, args.out, workers=args.workers, task_size=args.task_size, options=opts,
                         progress=not args.quiet)  # fmt: skip
    except (FileNotFoundError, ValueError) as e:
        return cliutil.error("mobjaverse", str(e))
    sys.stdout.write(f"ingested into {args.out}")
    if summary.tasks_skipped:
        sys.stdout.write(f" (resumed: {summary.tasks_skipped} tasks already complete)")
    sys.stdout.write("\n" + summary.table() + "\n")
    return 0


def _info(args: argparse.Namespace) -> int:
    from .ingest import summarise

    summary = summarise(cliutil.dataset_dir(args.dir, ("clips", "failures")))
    if args.json:
        cliutil.print_json({f.name: getattr(summary, f.name) for f in dataclasses.fields(summary)})
        return 0
    sys.stdout.write(summary.table() + "\n")
    return 0


def _failures(args: argparse.Namespace) -> int:
    from .ingest import iter_failures

    rows = iter_failures(cliutil.dataset_dir(args.dir, ("clips", "failures")))
    if args.json:
        keys = ("source_path", "source_format", "reason", "message", "sha256", "log_path")
        cliutil.print_json([{k: r.get(k) for k in keys} for r in rows])
        return 0
    for row in rows:
        sys.stdout.write(f"{row['reason']:<22} {row['source_path']}: {row['message']}\n")
    return 0


def _check_inputs(args: argparse.Namespace) -> None:
    """Refuse inputs with nothing to read, and inputs needing a Blender environment that is missing
    (``--blender-python`` names one; else ``$MOBJAVERSE_BLENDER_PYTHON``, the config file, ``.venv-blender``)."""
    from .ingest import collect_files, engine_rank
    from .readers.blender.pool import ENV_VAR, INSTALL_HINT, blender_python

    files = collect_files(args.paths, args.engine)
    if not files:
        raise cliutil.UserError(f"no file any reader takes under {' '.join(map(str, args.paths))}")
    if args.blender_python:
        py = Path(args.blender_python)
        if not py.is_file():
            raise cliutil.UserError(f"--blender-python {py}: no such file")
        os.environ[ENV_VAR] = str(py)  # inherited by the pool (and its worker processes)
        return
    need = [f for f in files if engine_rank(f, args.engine) == 1]
    if need and blender_python() is None:
        raise cliutil.UserError(f"{len(need)} input file(s) need Blender (first: {need[0]}) but no Blender "
                                f"environment was found: {INSTALL_HINT}, or pass --blender-python")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    p = cliutil.Parser(prog="mobjaverse", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    cliutil.add_version(p)
    cliutil.add_verbosity(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)
    ing = sub.add_parser("ingest", help="read files and folders (recursively) into clip, asset and failure shards")
    ing.add_argument("paths", nargs="+", help="files or folders")
    ing.add_argument("--out", required=True, help="dataset folder to write (resumes when rerun with the same inputs)")
    ing.add_argument("--fps", type=cliutil.positive_float, default=30.0,
                     help="target frame rate every animation is resampled to")
    ing.add_argument("--workers", type=cliutil.positive_int, default=1,
                     help="parallel reader processes (and Blender workers)")
    ing.add_argument("--engine", choices=["auto", "native", "blender"], default="auto",
                     help="auto: native glTF/BVH/npz, usd-core for USD, Blender for FBX/DAE/.blend/OBJ; "
                          "blender: also glTF and BVH through Blender")  # fmt: skip
    ing.add_argument("--task-size", type=cliutil.positive_int, default=32, help="files per resumable task")
    ing.add_argument("--licence", default=None, help="licence to record where the source names none")
    ing.add_argument("--timeout", type=cliutil.positive_float, default=300.0,
                     help="seconds per asset in a Blender worker")
    ing.add_argument("--memory-mb", type=cliutil.positive_int, default=4096, help="memory limit of a Blender worker")
    ing.add_argument("--max-file-mb", type=cliutil.positive_float, default=2048,
                     help="files larger than this fail as too_large")
    ing.add_argument("--blender-python", default=None,
                     help=f"python of the Blender environment (else ${_BLENDER_ENV}, the config file, .venv-blender)")
    cliutil.add_verbosity(ing)
    ing.set_defaults(func=_ingest)
    info = sub.add_parser("info", help="summary of a dataset folder")
    info.add_argument("dir", type=Path)
    cliutil.add_json(info)
    cliutil.add_verbosity(info)
    info.set_defaults(func=_info)
    fail = sub.add_parser("failures", help="list the files that failed to ingest, with reasons")
    fail.add_argument("dir", type=Path)
    cliutil.add_json(fail)
    cliutil.add_verbosity(fail)
    fail.set_defaults(func=_failures)
    from .publish.cli import register as register_publish
    from .writers.export import register as register_export

    register_publish(sub)
    register_export(sub)
    _add_plugin_commands(sub)
    return p


_BLENDER_ENV = "MOBJAVERSE_BLENDER_PYTHON"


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
        before = set(sub.choices)
        register(sub)
        for name in set(sub.choices) - before:  # one -v/-q spelling on plugin commands too
            cliutil.add_verbosity(sub.choices[name], tolerant=True)


def main(argv: list[str] | None = None) -> int:
    return cliutil.run("mobjaverse", build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())

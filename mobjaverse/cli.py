"""``mobjaverse`` command line: ingest assets into shards, and inspect a dataset folder.

    mobjaverse ingest PATH... --out DIR [--fps 30] [--workers N] [--engine auto|native|blender]
    mobjaverse info DIR [--json]
    mobjaverse failures DIR [--json]
    mobjaverse publish CURATED --out DIR [--lists] [--split S ...] [--push REPO]
    mobjaverse render DATASET [--clips IDS] --out DIR [--views 4] [--frames 8] [--size 512] [--backend pyrender]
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


def _no_less_than_zero(kind):
    """argparse type: a finite ``kind`` (int or float) >= 0 (0 turns a limit off)."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not 0 <= v < float("inf"):
            raise argparse.ArgumentTypeError(f"must be 0 (no limit) or more, got {text}")
        return v

    return parse


def _ingest(args: argparse.Namespace) -> int:
    from .ingest import IngestOptions, ingest, plan_ingest
    from .units import parse_unit_overrides

    _check_inputs(args)

    limits = Limits(max_file_bytes=int(args.max_file_mb * (1 << 20)))
    try:
        units = parse_unit_overrides(args.units)
    except ValueError as e:
        return cliutil.error("mobjaverse", str(e))
    opts = IngestOptions(
        fps=args.fps,
        engine=args.engine,
        licence=args.licence,
        limits=limits,
        blender_timeout_s=args.timeout,
        blender_memory_mb=args.memory_mb,
        units=units,
        native_timeout_s=args.native_timeout,
        native_memory_mb=args.native_memory_mb,
    )
    try:
        if not args.paths and args.manifest is None:
            raise ValueError("give files or folders to ingest, or --manifest")
        if args.dry_run:
            plan = plan_ingest(args.paths, args.out, task_size=args.task_size, options=opts, manifest=args.manifest)
            sys.stdout.write("".join(f"{k:<16} {v}\n" for k, v in plan.items()))
            return 0
        summary = ingest(
            args.paths,
            args.out,
            workers=args.workers,
            task_size=args.task_size,
            options=opts,
            progress=not args.quiet,
            scheduler=args.scheduler,
            manifest=args.manifest,
            append=args.append,
        )
    except (FileNotFoundError, ValueError) as e:
        return cliutil.error("mobjaverse", str(e))
    sys.stdout.write(f"ingested into {args.out}")
    if summary.tasks_skipped:
        sys.stdout.write(f" (resumed: {summary.tasks_skipped} tasks already complete)")
    sys.stdout.write("\n" + summary.table() + "\n")
    if summary.clips == 0 and summary.failures:
        n = sum(summary.failures.values())
        why = ", ".join(f"{k} {v}" for k, v in sorted(summary.failures.items()))
        cliutil.error(
            "mobjaverse", f"every input failed ({n} files: {why}); `mobjaverse failures {args.out}` lists them"
        )
        return 1
    return 0


def _dataset(where: str, tables=("clips",)):
    """A dataset folder or URL, checked for its tables (one line and exit 2 when it is not one)."""
    return cliutil.dataset_dir(where, tables)


def _info(args: argparse.Namespace) -> int:
    from .ingest import summarise

    summary = summarise(_dataset(args.dir, ("clips", "failures")))
    if args.json:
        cliutil.print_json({f.name: getattr(summary, f.name) for f in dataclasses.fields(summary)})
        return 0
    sys.stdout.write(summary.table() + "\n")
    return 0


def _failures(args: argparse.Namespace) -> int:
    from .ingest import iter_failures

    where = _dataset(args.dir, ("clips", "failures"))
    rows = iter_failures(where)
    if args.json:
        keys = ("source_path", "source_format", "reason", "message", "sha256", "log_path")
        cliutil.print_json([{k: r.get(k) for k in keys} for r in rows])
        return 0
    n = 0
    for row in rows:
        sys.stdout.write(f"{row['reason']:<22} {row['source_path']}: {row['message']}\n")
        n += 1
    if n == 0:  # silence would read as "the command did nothing"
        sys.stdout.write(f"no failures in {args.dir}\n")
    return 0


def _verify(args: argparse.Namespace) -> int:
    from .verify import verify_dataset

    with cliutil.local_dataset(args.dir, ("clips", "failures", "assets"), fresh=True) as local:
        report = verify_dataset(local)
    if args.json:
        cliutil.print_json(report.to_dict())
    else:
        sys.stdout.write(f"{report.checked} shards checked, {report.vouched} against the commit-time manifest\n")
        for rel, why in report.damaged:
            sys.stdout.write(f"DAMAGED  {rel}: {why}\n")
        for rel in report.missing:
            sys.stdout.write(f"MISSING  {rel}\n")
        for rel in report.unvouched:
            sys.stdout.write(f"UNLISTED {rel} (readable; no completion marker lists it)\n")
        sys.stdout.write("ok\n" if report.ok else "verification failed\n")
    return 0 if report.ok else 1


def _check_inputs(args: argparse.Namespace) -> None:
    """Refuse inputs with nothing to read, and inputs needing a Blender environment that is missing
    (``--blender-python`` names one; else ``$MOBJAVERSE_BLENDER_PYTHON``, the config file, ``.venv-blender``)."""
    from .ingest import collect_files, engine_rank
    from .readers.blender.pool import ENV_VAR, INSTALL_HINT, blender_python

    if not args.paths:  # a manifest alone: its files are checked as they are read
        return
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
        raise cliutil.UserError(
            f"{len(need)} input file(s) need Blender (first: {need[0]}) but no Blender "
            f"environment was found: {INSTALL_HINT}, or pass --blender-python"
        )


def _render(args: argparse.Namespace) -> int:
    from .render.cli import run

    return run(args)


def build_parser() -> argparse.ArgumentParser:
    p = cliutil.Parser(prog="mobjaverse", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    cliutil.add_version(p)
    cliutil.add_verbosity(p, top=True)
    sub = p.add_subparsers(dest="command", required=True)
    ing = sub.add_parser("ingest", help="read files and folders (recursively) into clip, asset and failure shards")
    ing.add_argument("paths", nargs="*", help="files or folders (or URLs: s3://bucket/prefix, file://, ...)")
    ing.add_argument(
        "--manifest",
        default=None,
        help="a manifest (from `mobjaverse fetch`): its files, with their licences and sources",
    )
    ing.add_argument("--out", required=True, help="dataset folder to write (resumes when rerun with the same inputs)")
    ing.add_argument(
        "--fps", type=cliutil.positive_float, default=30.0, help="target frame rate every animation is resampled to"
    )
    ing.add_argument(
        "--workers", type=cliutil.positive_int, default=1, help="parallel reader processes (and Blender workers)"
    )
    ing.add_argument(
        "--engine",
        choices=["auto", "native", "blender"],
        default="auto",
        help="auto: native glTF/BVH/npz/FBX/Collada, usd-core for USD, Blender for .blend/OBJ; "
        "blender: also glTF, BVH, Collada and FBX through Blender",
    )
    ing.add_argument("--task-size", type=cliutil.positive_int, default=32, help="files per resumable task")
    ing.add_argument("--licence", default=None, help="licence to record where the source names none")
    ing.add_argument(
        "--timeout", type=cliutil.positive_float, default=300.0, help="seconds per asset in a Blender worker"
    )
    ing.add_argument("--memory-mb", type=cliutil.positive_int, default=4096, help="memory limit of a Blender worker")
    ing.add_argument(
        "--native-timeout",
        type=_no_less_than_zero(float),
        default=300.0,
        help="seconds a native reader may spend on one file (0: no limit)",
    )
    ing.add_argument(
        "--native-memory-mb",
        type=_no_less_than_zero(int),
        default=4096,
        help="resident memory a native reader may add while reading one file (0: no limit)",
    )
    ing.add_argument(
        "--max-file-mb", type=cliutil.positive_float, default=2048, help="files larger than this fail as too_large"
    )
    ing.add_argument(
        "--blender-python",
        default=None,
        help=f"python of the Blender environment (else ${_BLENDER_ENV}, the config file, .venv-blender)",
    )
    ing.add_argument(
        "--units",
        action="append",
        default=[],
        metavar="PATTERN=UNIT",
        help="the length unit of BVH files whose path matches PATTERN (m, cm, mm, inch, cmu); "
        "repeatable, first match wins; others are guessed (evidence in clip meta)",
    )
    ing.add_argument(
        "--scheduler",
        default=None,
        help="run on dask.distributed: a scheduler address, or 'local' for a LocalCluster of --workers",
    )
    ing.add_argument("--dry-run", action="store_true", help="print the task plan and what is complete; write nothing")
    ing.add_argument(
        "--append",
        action="store_true",
        help="keep table files already in --out that this run did not write (refused by default)",
    )
    cliutil.add_verbosity(ing)
    ing.set_defaults(func=_ingest)
    info = sub.add_parser("info", help="summary of a dataset folder")
    info.add_argument("dir", help="dataset folder or URL")
    cliutil.add_json(info)
    cliutil.add_verbosity(info)
    info.set_defaults(func=_info)
    fail = sub.add_parser("failures", help="list the files that failed to ingest, with reasons")
    fail.add_argument("dir", help="dataset folder or URL")
    cliutil.add_json(fail)
    cliutil.add_verbosity(fail)
    fail.set_defaults(func=_failures)
    ver = sub.add_parser(
        "verify",
        help="check every shard against the commit-time manifest and its page checksums "
        "(exit 1 when something is damaged)",
    )
    ver.add_argument("dir", help="dataset folder or URL (a URL is downloaded whole into a temporary folder)")
    cliutil.add_json(ver)
    cliutil.add_verbosity(ver)
    ver.set_defaults(func=_verify)
    from .publish.cli import register as register_publish
    from .writers.export import register as register_export

    register_publish(sub)
    register_export(sub)
    from .browse.cli import register as register_browse

    register_browse(sub)
    _add_source_commands(sub)
    from .render.cli import add_parser as _add_render_parser

    _add_render_parser(sub, _render)
    p.unavailable_commands = _add_plugin_commands(sub)
    return p


_BLENDER_ENV = "MOBJAVERSE_BLENDER_PYTHON"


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
        return cliutil.error("mobjaverse", str(e))
    left = ", ".join(f"{k}: {v}" for k, v in sorted(why.items())) or "none"
    sys.stdout.write(
        f"{len(rows)} candidates of {table.num_rows} annotated files into {args.out} (left out: {left})\n"
    )
    return 0


def _fetch(args: argparse.Namespace) -> int:
    from .sources.fetch import fetch

    try:
        counts = fetch(args.manifest, args.out, workers=args.workers, via=args.via, progress=not args.quiet)
    except (FileNotFoundError, ValueError) as e:
        return cliutil.error("mobjaverse", str(e))
    sys.stdout.write(
        f"fetched into {args.out}: "
        + ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        + f"\nmanifest: {Path(args.out) / 'manifest.parquet'}\n"
    )
    return 0


def _add_source_commands(sub) -> None:
    src = sub.add_parser("sources", help="select candidate files from a source's annotations into a manifest")
    cliutil.add_verbosity(src)
    which = src.add_subparsers(dest="source", required=True)
    xl = which.add_parser("objaverse-xl", help="animated candidates from the Objaverse-XL annotation tables")
    xl.add_argument("--annotations", required=True, help="annotation table (Parquet or CSV), a path or a URL")
    xl.add_argument("--out", required=True, help="the manifest to write (Parquet)")
    xl.add_argument("--formats", default=None, help="comma-separated file types (default: every animatable one)")
    xl.add_argument("--sources", default=None, help="comma-separated sources (github,sketchfab,...; default all)")
    xl.add_argument("--animated-only", action="store_true", help="only rows whose metadata says they are animated")
    xl.add_argument("--limit", type=cliutil.positive_int, default=None, help="at most this many candidates")
    cliutil.add_verbosity(xl)
    xl.set_defaults(func=_sources)
    fe = sub.add_parser("fetch", help="download a manifest's files with checksums (resumable)")
    fe.add_argument("manifest", help="the manifest (from `mobjaverse sources`)")
    fe.add_argument("--out", required=True, help="folder for the files and the fetched manifest")
    fe.add_argument("--workers", type=cliutil.positive_int, default=4, help="parallel downloads")
    fe.add_argument(
        "--via",
        choices=["auto", "objaverse", "fsspec"],
        default="auto",
        help="auto: the objaverse package for its sources, fsspec for direct URLs",
    )
    cliutil.add_verbosity(fe)
    fe.set_defaults(func=_fetch)


PLUGIN_GROUP = "mobjaverse.commands"


def _add_plugin_commands(sub) -> dict[str, str]:
    """Subcommands that packages above the library provide (``mobjaverse curate``, ``mobjaverse review``).

    Each entry point of the ``mobjaverse.commands`` group is a callable ``register(subparsers)`` that adds its
    parser with ``set_defaults(func=...)``; registering must not import the command's optional dependencies
    (those are imported when it runs). The library never imports those packages by name. A plugin that still
    cannot be loaded or registered for a missing optional module is listed anyway: running it (``--help``
    included) answers one line naming the extra to install, exit 2; any other import failure leaves it out
    with a debug message. Returns ``name -> the install hint`` of those unavailable commands.
    """
    from importlib.metadata import entry_points

    unavailable: dict[str, str] = {}
    for ep in sorted(entry_points(group=PLUGIN_GROUP), key=lambda e: e.name):
        before = set(sub.choices)
        try:
            ep.load()(sub)
        except ImportError as e:
            hint = cliutil.missing_extra(e)
            logging.getLogger("mobjaverse").debug("command %s unavailable: %s", ep.name, e)
            for name in set(sub.choices) - before:  # a half-made parser is replaced by the stub
                sub.choices.pop(name, None)
                sub._choices_actions[:] = [a for a in sub._choices_actions if a.dest != name]
            if hint is not None and ep.name not in sub.choices:
                _add_unavailable(sub, ep.name, hint)
                unavailable[ep.name] = hint
            continue
        for name in set(sub.choices) - before:  # one -v/-q spelling on plugin commands too
            cliutil.add_verbosity(sub.choices[name], tolerant=True)
    return unavailable


def _add_unavailable(sub, name: str, hint: str) -> None:
    """A subcommand whose optional dependency is missing, listed in ``--help``; :func:`main` answers it with one
    line naming the extra (exit 2) whatever its arguments."""
    p = sub.add_parser(name, help=f"(unavailable: {hint})", add_help=False)
    p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

    def answer(args: argparse.Namespace) -> int:
        return cliutil.error("mobjaverse", f"{name}: {hint}")

    p.set_defaults(func=answer)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith("-")]
    if words and words[0] in parser.unavailable_commands:  # before parsing: its options are unknown here
        return cliutil.error("mobjaverse", f"{words[0]}: {parser.unavailable_commands[words[0]]}")
    return cliutil.run("mobjaverse", parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
